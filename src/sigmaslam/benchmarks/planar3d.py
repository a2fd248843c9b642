"""Benchmark ``planar3d``: planar SLAM time per scan by filter and mode, and end-to-end scans/s.

On a synthetic campus sequence generated into a temporary folder:

1. **filter time per scan** (predict + associate + update + augment; planes extracted once and
   shared) for EKF, UKF, CKF and RSPKF (N_max = 10), in partial mode over the whole sequence and in
   partial and full mode over its first scans, with the ratio to EKF partial;
2. **end to end**: ``run_planar_slam`` streaming the uos folder (read, extract, filter) with RSPKF,
   in scans per second (the target is ≥ 30 scans/s on 2 cores), in one process (``workers=0``)
   and with the default worker processes reading and extracting ahead while the filter runs.
   Read and extract times are measured where they run (in the workers, which share the CPUs with
   the filter, so they are wall times under that load); scans/s is wall clock, end to end, the
   median (and best) of three runs; the stage times are the median run's.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from ..choices import RULE_NAMES
from ..datasets.campus import generate_campus
from ..datasets.uos import UosDataset
from ..pipeline import SlamSettings, run_planar_slam
from ..pipeline.run import extract_all, resolve_workers

FILTERS = RULE_NAMES


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def run(quick: bool = False) -> str:
    """Run the benchmark and return Markdown tables (ratios against EKF partial)."""
    n_scans = 40 if quick else 200
    n_full = 20 if quick else 60
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "campus"
        generate_campus(folder, n_scans=n_scans, seed=0)
        ds = UosDataset(folder)
        truth = ds.ground_truth
        t0 = time.perf_counter()
        sequence = extract_all(ds, workers=0)
        t_extract = (time.perf_counter() - t0) / len(sequence)

        rows = []
        base = None
        runs: dict[tuple[str, str, int], dict] = {}
        for mode, count in (("partial", n_scans), ("partial", n_full), ("full", n_full)):
            for name in FILTERS:
                r = run_planar_slam(sequence[:count], name, settings=SlamSettings(mode=mode),
                                    ground_truth=truth)
                f = r.timings["filter"]
                runs[(name, mode, count)] = {"mean": float(np.mean(f)), "max": float(np.max(f)),
                                             "landmarks": len(r.landmarks),
                                             "pos_max": r.metrics.get("position_error", {}).get("max")}
        for mode, count in (("partial", n_scans), ("partial", n_full), ("full", n_full)):
            base = runs[("ekf", "partial", count)]["mean"]
            for name in FILTERS:
                v = runs[(name, mode, count)]
                pos = "–" if v["pos_max"] is None else f"{v['pos_max']:.3f}"
                rows.append([name, mode, str(count), str(v["landmarks"]), f"{v['mean'] * 1e3:.1f}",
                             f"{v['max'] * 1e3:.1f}", f"{v['mean'] / base:.2f}", pos])
        table1 = _table(["filter", "mode", "scans", "planes at end", "filter ms/scan (mean)", "max ms",
                         "× EKF partial (same scans)", "max pos. err [m]"], rows)

        # end to end, streaming the folder (read + extract + filter), RSPKF N_max = 10; repeated, as
        # a shared 2-core machine makes single runs vary by tens of percent
        e2e = []
        auto = resolve_workers(ds, None)
        repeat = 1 if quick else 3
        for name, workers in (("rspkf", 0), ("rspkf", auto), ("ekf", auto)):
            runs = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                r = run_planar_slam(ds, name, settings=SlamSettings(n_max=10), workers=workers)
                runs.append((len(r.scans) / (time.perf_counter() - t0), r))
            runs.sort(key=lambda v: v[0])
            rate, r = runs[len(runs) // 2]  # the median run's stage times
            tm = r.timings
            e2e.append([name, str(workers), str(len(r.scans)), f"{np.mean(tm['read']) * 1e3:.1f}",
                        f"{np.mean(tm['extract']) * 1e3:.1f}", f"{np.mean(tm['filter']) * 1e3:.1f}",
                        f"{rate:.1f}", f"{runs[-1][0]:.1f}", " ".join(f"{v:.1f}" for v, _ in runs)])
        table2 = _table(["filter", "workers", "scans", "read ms/scan", "extract ms/scan", "filter ms/scan",
                         "scans/s end to end (median)", "best", f"all {repeat} runs"], e2e)
        table3 = _formulations(ds, sequence, truth, repeat, auto)
    return (f"### planar3d: planar SLAM on the synthetic campus ({n_scans} scans, seed 0)\n\n"
            f"Filter time per scan (planes extracted once, {t_extract * 1e3:.1f} ms/scan; full mode "
            f"compared on the first {n_full} scans):\n\n{table1}\n\n"
            f"End to end (`run_planar_slam` streaming the uos folder; target ≥ 30 scans/s with "
            f"RSPKF; workers 0 = all in one process, else that many processes read and extract "
            f"ahead, and their read/extract times are wall times while sharing the CPUs):\n\n{table2}\n\n"
            f"Formulations side by side (`--motion`; the runs of each row alternate with those of the "
            f"`se3` row, {repeat} each, medians; ratios to `se3` of the same filter):\n\n{table3}\n")


def _formulations(ds, sequence, truth, repeat: int, workers: int) -> str:
    """Filter time per scan and end-to-end scans/s of every formulation against ``se3`` (the vector
    state of before the manifold one), the runs of the formulations alternating."""
    from ..choices import MOTIONS

    rows = []
    for name in ("ekf", "rspkf"):
        filt: dict[str, list[float]] = {m: [] for m in MOTIONS}
        e2e: dict[str, list[float]] = {m: [] for m in MOTIONS}
        pos: dict[str, float] = {}
        for _ in range(repeat):
            for motion in MOTIONS:
                r = run_planar_slam(sequence, name, settings=SlamSettings(motion=motion), ground_truth=truth)
                filt[motion].append(float(np.mean(r.timings["filter"])))
                pos[motion] = r.metrics.get("position_error", {}).get("max", float("nan"))
                t0 = time.perf_counter()
                r = run_planar_slam(ds, name, settings=SlamSettings(motion=motion), workers=workers)
                e2e[motion].append(len(r.scans) / (time.perf_counter() - t0))
        f0, e0 = float(np.median(filt["se3"])), float(np.median(e2e["se3"]))
        for motion in MOTIONS:
            f, e = float(np.median(filt[motion])), float(np.median(e2e[motion]))
            rows.append([name, motion, f"{f * 1e3:.2f}", f"{f / f0:.2f}", f"{e:.1f}", f"{e / e0:.2f}",
                         f"{pos[motion]:.3f}"])
    return _table(["filter", "motion", "filter ms/scan", "× se3", f"scans/s end to end (workers {workers})",
                   "× se3", "max pos. err [m]"], rows)
