"""CPU seconds of plane extraction per stage, two source trees side by side, scan by scan.

    python bench/extraction_cpu.py OLD/src NEW/src REPEATS [--every K] DATASET...

Two worker processes (one per source tree, ``PYTHONPATH`` set to it) load the scans (every K-th;
by default every 10th, all of a dataset with at most 20), then extract them in lockstep: scan k in
one, then in the other, alternating which goes first. Each stage's ``time.process_time`` is
recorded per scan, and per scan the repeat with the least total CPU is kept (on a shared machine
the least is the least disturbed). Prints the sums over the scans as a Markdown table.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections import defaultdict

STAGES = ("range_noise", "widen_dense_windows", "narrow_at_edges", "wrapping_axes", "planar_points",
          "grid_coplanar_edges", "coplanar_edges", "adjacency", "grow_regions", "_split", "attach_neighbours",
          "_merge", "_trim", "segment_features", "knn_neighbourhoods", "local_planes")


def _every(paths: list[str]) -> tuple[int | None, list[str]]:
    """The ``--every K`` option (None when absent) and the datasets."""
    if paths[:1] == ["--every"]:
        return int(paths[1]), paths[2:]
    return None, paths


def _worker(args: list[str]) -> None:
    """Extract the scan whose number arrives on stdin; answer its per-stage CPU as one JSON line."""
    import sigmaslam.features.extract as X
    import sigmaslam.features.neighbourhoods as NB
    from sigmaslam.datasets.registry import open_dataset

    acc: dict[str, float] = defaultdict(float)
    depth = [0]

    def timed(name, f):
        def w(*a, **k):
            if depth[0]:  # a stage inside a stage counts for the outer one
                return f(*a, **k)
            depth[0] += 1
            t = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[name] += time.process_time() - t
                depth[0] -= 1
        return w

    for name in STAGES:
        setattr(X, name, timed(name, getattr(X, name)))
    NB.GridMoments.__init__ = timed("grid_moments", NB.GridMoments.__init__)
    NB.GridMoments.planes = timed("local_planes", NB.GridMoments.planes)
    every, paths = _every(args)
    scans = []
    for path in paths:
        ds = open_dataset(path)
        step = every if every is not None else (10 if len(ds) > 20 else 1)
        scans += [ds.load(i) for i in range(0, len(ds), step)]
    extract = X.PlaneExtractor().extract
    extract(scans[0])
    print(len(scans), flush=True)
    for line in sys.stdin:
        acc.clear()
        t = time.process_time()
        extract(scans[int(line)])
        acc["total"] = time.process_time() - t
        acc["other"] = acc["total"] - sum(v for n, v in acc.items() if n != "total")
        print(json.dumps(acc), flush=True)


def main(old: str, new: str, repeats: int, args: list[str]) -> None:
    procs = {name: subprocess.Popen([sys.executable, __file__, "--worker", *args], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=src))
             for name, src in (("old", old), ("new", new))}
    n = {name: int(p.stdout.readline()) for name, p in procs.items()}
    assert n["old"] == n["new"], "the two trees read different numbers of scans"
    best: dict[str, list] = {name: [None] * n["old"] for name in procs}
    for r in range(repeats):
        for i in range(n["old"]):
            for name in (("old", "new") if (i + r) % 2 == 0 else ("new", "old")):
                p = procs[name]
                p.stdin.write(f"{i}\n")
                p.stdin.flush()
                d = json.loads(p.stdout.readline())
                if best[name][i] is None or d["total"] < best[name][i]["total"]:
                    best[name][i] = d
    for p in procs.values():
        p.stdin.close()
        p.wait()
    sums = {name: defaultdict(float) for name in procs}
    for name in procs:
        for d in best[name]:
            for stage, v in d.items():
                sums[name][stage] += v
    o, w = sums["old"], sums["new"]
    print(f"{n['old']} scans, least of {repeats} repeats per scan\n")
    print("| stage | old CPU [s] | new CPU [s] | change |\n|---|---|---|---|")
    for stage in sorted(o, key=lambda s: -o[s]):
        a, b = o[stage], w.get(stage, 0.0)
        print(f"| {stage} | {a:.3f} | {b:.3f} | {b / a - 1:+.1%} |")


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--worker":
        _worker(sys.argv[2:])
    elif len(sys.argv) >= 5:
        main(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:])
    else:
        sys.exit(__doc__)
