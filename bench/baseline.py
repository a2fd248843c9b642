"""Speed against an earlier commit, side by side: ``python bench/baseline.py REV [--quick] [--no-sim2d]``.

The source of ``REV`` (``git archive``) is unpacked once into ``$TMPDIR/sigmaslam-baseline-<REV>``
and kept for the next run (its compiled kernels are cached there too). Then, in alternation, the
working tree ("new") and ``REV`` ("old"):

* the filter benchmark's predict + update step (``sigmaslam bench filters``: the same model, the
  same problem), both imported into this process (``REV`` as the package ``sigmaslam_baseline``),
  CPU time per step in rounds of many steps;
* ``sigmaslam sim2d --runs R --seed 0 --workers 1 --filters ukf,rspkf`` as whole processes, CPU
  time of each process (user + system), after one warm-up run of each.

Each line gives the median ratio new / old of CPU time with its range over the pairs; the order
within a pair alternates. Other jobs on the machine inflate both sides alike but widen the range:
note the load average printed with the table.
"""

from __future__ import annotations

import importlib
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sigmaslam.benchmarks.filters import _problem, observation, process
from sigmaslam.benchmarks.machine import describe_machine

ROOT = Path(__file__).resolve().parents[1]
ALIAS = "sigmaslam_baseline"


def unpack(rev: str) -> Path:
    """The ``src`` folder of ``rev`` (unpacked once, then reused) with the alias package beside it."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short=12", rev], check=True,
                         capture_output=True, text=True).stdout.strip()
    base = Path(tempfile.gettempdir()) / f"sigmaslam-baseline-{sha}"
    src = base / "src"
    if not (src / "sigmaslam").is_dir():
        base.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha, "src/sigmaslam"], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
    alias = base / "alias"
    alias.mkdir(exist_ok=True)
    if not (alias / ALIAS).exists():
        (alias / ALIAS).symlink_to(src / "sigmaslam", target_is_directory=True)
    return base


def _step(package: str, rule_name: str, n: int):
    flt = importlib.import_module(f"{package}.filter")
    gaussian = importlib.import_module(f"{package}.gaussian")
    if not (flt.compiled.__name__.startswith(package) and gaussian.base.__name__.startswith(package)):
        raise SystemExit(f"{package}: the filter imports another tree's modules (absolute imports)")
    rule = gaussian.make_rule(rule_name, rng=np.random.default_rng(0))
    m0, P0 = _problem(n)
    Q, R = 0.01 * np.eye(n), np.diag([0.1, 0.01, 0.1, 0.1])
    z = observation(m0) + 0.01

    def step() -> None:
        x, P = m0.copy(), P0.copy()
        flt.predict(rule, x, P, process, additive_noise=Q)
        flt.update(rule, x, P, observation, z, R)

    return step


def _cpu_per_call(fn, number: int) -> float:
    c0 = time.process_time()
    for _ in range(number):
        fn()
    return (time.process_time() - c0) / number


def _ratios(new: list[float], old: list[float]) -> str:
    r = np.array(new) / np.array(old)
    return f"{np.median(r):.3f} ({r.min():.3f}-{r.max():.3f})"


def filter_rows(base: Path, pairs: int, number: int) -> list[str]:
    sys.path.insert(0, str(base / "alias"))
    rows = []
    for rule_name, n in (("ukf", 3), ("ukf", 10), ("rspkf", 3)):
        steps = {"new": _step("sigmaslam", rule_name, n), "old": _step(ALIAS, rule_name, n)}
        for fn in steps.values():  # warm-up: compiled kernels loaded, caches filled
            _cpu_per_call(fn, max(1, number // 5))
        t: dict[str, list[float]] = {"new": [], "old": []}
        for i in range(pairs):
            for side in (("new", "old") if i % 2 == 0 else ("old", "new")):
                t[side].append(_cpu_per_call(steps[side], number))
        rows.append(f"| filter step, {rule_name} n = {n} | {1e6 * np.median(t['new']):.1f} µs | "
                    f"{1e6 * np.median(t['old']):.1f} µs | {_ratios(t['new'], t['old'])} |")
    return rows


def _process_cpu(src: Path, cache: Path, args: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(src), "NUMBA_CACHE_DIR": str(cache), "OMP_NUM_THREADS": "1"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as out:
        subprocess.run([sys.executable, "-m", "sigmaslam.cli.main", *args, "--out", f"{out}/study"],
                       env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def sim2d_row(base: Path, pairs: int, runs: int) -> str:
    args = ["sim2d", "--runs", str(runs), "--seed", "0", "--workers", "1", "--filters", "ukf,rspkf"]
    trees = {"new": (ROOT / "src", base / "numba-new"), "old": (base / "src", base / "numba-old")}
    for src, cache in trees.values():
        _process_cpu(src, cache, args)  # warm-up: compiles into the tree's own cache once
    t: dict[str, list[float]] = {"new": [], "old": []}
    for i in range(pairs):
        for side in (("new", "old") if i % 2 == 0 else ("old", "new")):
            t[side].append(_process_cpu(*trees[side], args))
    return (f"| `sigmaslam {' '.join(args)}` | {np.median(t['new']):.2f} s | {np.median(t['old']):.2f} s | "
            f"{_ratios(t['new'], t['old'])} |")


def main(argv: list[str]) -> None:
    flags = [a for a in argv if a.startswith("--")]
    revs = [a for a in argv if not a.startswith("--")]
    if len(revs) != 1:
        raise SystemExit("usage: python bench/baseline.py REV [--quick] [--no-sim2d]")
    quick = "--quick" in flags
    base = unpack(revs[0])
    pairs = 3 if quick else 6
    print(f"Machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.1f}\n")
    print(f"new: the working tree; old: {revs[0]}. CPU time, {pairs} pairs in alternation, "
          "median ratio (range).\n")
    print("| what | new | old | new / old |")
    print("|---|---|---|---|")
    for row in filter_rows(base, pairs, 300 if quick else 2000):
        print(row, flush=True)
    if "--no-sim2d" not in flags:
        print(sim2d_row(base, pairs if not quick else 2, 10 if quick else 20), flush=True)
    print(f"\nload average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main(sys.argv[1:])
