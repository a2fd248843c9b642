"""Benchmark ``fixedcost``: what a ``sigmaslam run`` costs beyond its scans, and its end-to-end rate.

On a synthetic campus of 120 scans generated into a temporary folder, side by side (the runs
alternate, so a change in the machine's load hits all of them alike):

1. **scans only**: ``run_planar_slam`` over the folder inside this (already warm) process, with
   the default workers, in scans per second — the rate the scans alone allow;
2. **a 5-scan run** ``python -m sigmaslam run DATA --max-scans 5 --out …`` as a new process, wall
   time from process start to exit, and the same with ``--no-figures``. Its **fixed cost** is that
   wall time minus the 5 scans' time at the scans-only rate: imports, compiled-kernel loading,
   opening the dataset, writing the folder, the figures;
3. **end to end**: ``python -m sigmaslam run DATA --out …`` over all 120 scans, in scans per
   second (wall clock, process start to exit), against the scans-only rate.

Wall times are medians over the repeats; the CPU seconds (user + system of the process and its
workers) are given beside them because on a shared machine they vary less. The import cost alone
is a fresh process importing what ``run`` imports before its first scan (the pipeline's run and
output functions and the configuration classes; CPU seconds).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..datasets.campus import generate_campus
from ..datasets.uos import UosDataset
from ..pipeline import SlamSettings, run_planar_slam

N_SCANS = 120
N_SHORT = 5


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _process(args: list[str]) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of ``python -m sigmaslam ARGS`` as a fresh process."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    c0, t0 = _children_cpu(), time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "sigmaslam", *args], capture_output=True, text=True,
                          env=env, check=False)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if done.returncode != 0:
        raise RuntimeError(f"sigmaslam {' '.join(args)} failed: {done.stderr.strip()[-500:]}")
    return wall, cpu


def _scans_only(folder: Path) -> tuple[float, float]:
    """(scans/s wall, CPU seconds) of the whole folder in this process, default workers."""
    c0, t0 = time.process_time() + _children_cpu(), time.perf_counter()
    r = run_planar_slam(UosDataset(folder), "rspkf", settings=SlamSettings())
    return len(r.scans) / (time.perf_counter() - t0), time.process_time() + _children_cpu() - c0


def run(quick: bool = False) -> str:
    """Run the benchmark and return its Markdown table."""
    repeat = 1 if quick else 3
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "campus"
        generate_campus(folder, n_scans=N_SCANS, seed=0)
        _scans_only(folder)  # warm: compiled kernels loaded, files in the page cache
        imports, rates, short, short_nofig, full = [], [], [], [], []
        for i in range(repeat):
            imports.append(_process_import())
            rates.append(_scans_only(folder))
            out = Path(tmp) / f"r{i}"
            short.append(_process(["run", str(folder), "--max-scans", str(N_SHORT), "--out", str(out / "5")]))
            short_nofig.append(_process(["run", str(folder), "--max-scans", str(N_SHORT), "--no-figures",
                                         "--out", str(out / "5n")]))
            full.append(_process(["run", str(folder), "--out", str(out / "all")]))
    rate = float(np.median([r for r, _ in rates]))
    scans_time = N_SHORT / rate

    def med(rows, k):
        return float(np.median([r[k] for r in rows]))

    lines = [
        "| quantity | wall [s] (median) | CPU [s] (median) | all wall [s] |",
        "|---|---|---|---|",
        f"| import the pipeline `run` uses (fresh process) | – | {float(np.median(imports)):.2f} | – |",
        f"| scans only, {N_SCANS} scans in-process ({rate:.1f} scans/s) | {N_SCANS / rate:.2f} | "
        f"{med(rates, 1):.2f} | {' '.join(f'{N_SCANS / r:.2f}' for r, _ in rates)} |",
        f"| `run --max-scans {N_SHORT}` (process start to exit) | {med(short, 0):.2f} | "
        f"{med(short, 1):.2f} | "
        f"{' '.join(f'{w:.2f}' for w, _ in short)} |",
        f"| `run --max-scans {N_SHORT} --no-figures` | {med(short_nofig, 0):.2f} | "
        f"{med(short_nofig, 1):.2f} | "
        f"{' '.join(f'{w:.2f}' for w, _ in short_nofig)} |",
        f"| **fixed cost** = 5-scan run − {N_SHORT} scans at the scans-only rate ({scans_time:.2f} s) | "
        f"**{med(short, 0) - scans_time:.2f}** | – | – |",
        f"| fixed cost without figures | {med(short_nofig, 0) - scans_time:.2f} | – | – |",
        f"| `run` on all {N_SCANS} scans, end to end | {med(full, 0):.2f} | {med(full, 1):.2f} | "
        f"{' '.join(f'{w:.2f}' for w, _ in full)} |",
    ]
    e2e = N_SCANS / med(full, 0)
    return (f"### fixedcost: a run's cost beyond its scans (synthetic campus, {N_SCANS} scans, RSPKF, "
            f"{repeat} alternating repeats)\n\n" + "\n".join(lines) + "\n\n"
            f"End to end {e2e:.1f} scans/s against {rate:.1f} scans/s for the scans alone "
            f"(ratio {e2e / rate:.2f}); targets: fixed cost ≤ 1 s, end to end ≥ 20 scans/s on 2 cores.\n")


def _process_import() -> float:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    c0 = _children_cpu()
    # what `run` imports before its first scan (the package itself loads its parts on first use)
    code = ("from sigmaslam.pipeline import run_filters, run_planar_slam, write_comparison, write_run; "
            "import sigmaslam.cli.configs")
    subprocess.run([sys.executable, "-c", code], env=env, check=True)
    return _children_cpu() - c0
