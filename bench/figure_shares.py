"""Wall time of a run's figure batch: the figures split round robin against by their known cost.

    python bench/figure_shares.py DATASET [SCANS] [REPEATS]

Runs RSPKF on the first SCANS scans of DATASET (default 5) in this process, then draws the run's
figures (:func:`sigmaslam.pipeline.figures.run_figure_jobs`) with the figure pool's own batch
function (``figure_pool._run_batch``: forked children, two here) REPEATS times (default 8) with each
split, alternating: round robin (``jobs[i::2]``, the split before ``balanced_shares``) and
``figure_pool.balanced_shares``. Prints the median and the least wall time of each.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from sigmaslam.datasets import open_dataset
from sigmaslam.pipeline import figure_pool, run_planar_slam
from sigmaslam.pipeline.figures import RunFigureData, run_figure_jobs


def round_robin(jobs: list, processes: int) -> list[list]:
    return [jobs[i::processes] for i in range(min(processes, len(jobs)))]


def main(dataset: str, n_scans: int = 5, repeats: int = 8) -> None:
    result = run_planar_slam(open_dataset(dataset), "rspkf", workers=0, max_scans=n_scans)
    data = RunFigureData.of(result)
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [(fn, args, Path(tmp) / name) for fn, args, name in run_figure_jobs(data)]
        splits = {"round robin": round_robin, "balanced": figure_pool.balanced_shares}
        balanced = figure_pool.balanced_shares
        times: dict[str, list[float]] = {name: [] for name in splits}
        try:
            figure_pool._run_batch(jobs, 2)  # warm: files in the page cache, fonts loaded
            for _ in range(repeats):
                for name, split in splits.items():
                    figure_pool.balanced_shares = split
                    t0 = time.perf_counter()
                    errors = figure_pool._run_batch(jobs, 2)
                    times[name].append(time.perf_counter() - t0)
                    if errors:
                        raise SystemExit(errors[0])
        finally:
            figure_pool.balanced_shares = balanced
    print(f"{len(jobs)} figures of a {n_scans}-scan run, 2 drawing children, {repeats} repeats each")
    for name, t in times.items():
        print(f"{name}: median {statistics.median(t):.3f} s, least {min(t):.3f} s")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:4]))
