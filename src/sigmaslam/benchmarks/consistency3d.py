"""Benchmark ``consistency3d``: vehicle NEES, accuracy and speed of planar 3D SLAM, motion by motion.

The acceptance harness of issue 13 (the pose on a manifold). For every world × seed of the grid the
world is synthesized once (:func:`~sigmaslam.datasets.worlds.generate_world`, as ``sigmaslam
synth`` writes it) and its planes are extracted once (:func:`~sigmaslam.pipeline.run.extract_all`,
the extractor ``sigmaslam run`` uses by default); every filter × motion then runs on those same
planes (common random numbers) through :func:`~sigmaslam.pipeline.run_planar_slam` with the default
:class:`~sigmaslam.pipeline.SlamSettings` and only ``motion`` changed, and its result folder is
written by :func:`~sigmaslam.pipeline.outputs.write_run_files` (no figures) under
``OUT/runs/WORLD-seedS-Nscans/FILTER-MOTION``. The numbers of a run are read back from the folder
it wrote (``metrics.json``, ``run.json``), so they are whatever the pipeline's metrics compute.

Per run (:func:`run_row`):

* the fraction of the scans k ≥ 1 (scan 0 is the given first pose, :data:`FIRST_SCAN`) whose
  vehicle NEES ε_k (6 dof, ``metrics.json`` ``nees.per_scan``) lies inside the two-sided 95 % band
  of one run, [χ²₆⁻¹(0.025), χ²₆⁻¹(0.975)] = [1.24, 14.45] (:func:`nees_band`; a scan whose NEES
  is undefined counts as outside), and the time average of ε_k (E ε = 6 for a consistent filter);
* mean and max position error, max rotation error (deg), the covariance repairs of ``run.json``;
* speed: scans per CPU second of the filter on the extracted planes (``time.process_time`` of the
  worker process around the run), and end to end with the world's extraction CPU time added.

Over seeds (:func:`summarize`): per world × filter × motion the mean and range of each number and
how many runs pass the issue's lines (fraction ≥ :data:`FRACTION_GOAL`, time average in
:data:`AVERAGE_GOAL`); per world × filter and pair of motions (A before B in the list) the paired
difference A − B of the max position error, seed by seed, with its 95 % Student-t interval
(:func:`~sigmaslam.eval.metrics.paired_difference`).

``OUT/results.json`` and ``OUT/table.md`` are rewritten atomically after every world × seed; a run
whose folder is already complete in ``OUT`` with the same settings is read, not run again (resume:
:func:`reusable`; the code that made it is not compared, so after changing the filter use a new
``OUT``).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..choices import MOTIONS, RULE_NAMES
from ..datasets.worlds import WORLDS
from ..eval.metrics import paired_difference
from ..jobs import run_jobs
from ..outputs import atomic_write_text, json_safe
from ..pipeline import SlamSettings
from . import world_runs
from .machine import describe_machine
from .world_runs import (
    CONFIDENCE,
    FIRST_SCAN,
    NEES_DOF,
    RUN_FILES,
    WorldSeedGrid,
    check_names,
    earlier_sessions,
    nees_band,
    nees_numbers,
    now,
    parse_list,
    parse_seeds,
    read_run,
    reusable,
    run_and_write,
    synthesize_and_extract,
)
from .world_runs import fmt as _f
from .world_runs import stats as _stats
from .world_runs import table as _table

__all__ = ["CONFIDENCE", "FIRST_SCAN", "NEES_DOF", "RUN_FILES", "Grid", "nees_band", "nees_numbers",
           "parse_list", "parse_seeds", "reusable", "run_grid", "run_world", "summarize"]

#: the benchmark's name in ``results.json`` (how a resumable ``--out`` folder is recognised)
NAME = "consistency3d"
#: the issue's lines: NEES inside its band in at least this fraction of the scans, time average in
FRACTION_GOAL = 0.90
AVERAGE_GOAL = (2.0, 12.0)
#: the default grid (``--scans``: None is every world's whole route)
DEFAULT_WORLDS = tuple(WORLDS)
DEFAULT_SEEDS = (0, 1, 2, 3, 4)
DEFAULT_FILTERS = ("rspkf", "ekf")
#: ``--quick``: the first scans of two seeds (when ``--scans`` / ``--seeds`` are not given)
QUICK_SCANS = 30
QUICK_SEEDS = (0, 1)
@dataclass(frozen=True)
class Grid(WorldSeedGrid):
    """The runs of the benchmark: every world × seed × filter × motion; ``n_scans`` None is each
    world's whole route (:func:`~sigmaslam.datasets.worlds.default_scans`)."""

    worlds: tuple[str, ...] = DEFAULT_WORLDS
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    filters: tuple[str, ...] = DEFAULT_FILTERS
    motions: tuple[str, ...] = tuple(MOTIONS)
    n_scans: int | None = None
    #: ``(world, settings)`` pairs: the settings a world's runs start from instead of the defaults
    #: (e.g. the noise ``sigmaslam calibrate`` estimated on another seed of that world)
    bases: tuple[tuple[str, SlamSettings], ...] = ()

    def __post_init__(self) -> None:
        self.check_worlds_seeds_scans()
        check_names("--filters", self.filters, RULE_NAMES)
        check_names("--motions", self.motions, MOTIONS)
        if self.bases:
            check_names("--config", tuple(w for w, _ in self.bases), self.worlds)

    def base(self, world: str) -> SlamSettings | None:
        """The settings ``world``'s runs start from (None: the defaults of ``sigmaslam run``)."""
        return dict(self.bases).get(world)


def run_folder(out: Path, world: str, seed: int, n_scans: int, filter_name: str, motion: str) -> Path:
    """``OUT/runs/WORLD-seedS-Nscans/FILTER-MOTION``: where one run's result folder goes."""
    return out / "runs" / f"{world}-seed{seed}-{n_scans}scans" / f"{filter_name}-{motion}"


def run_settings(filter_name: str, motion: str, base: SlamSettings | None = None) -> SlamSettings:
    """The settings of one run: ``base`` (default: the defaults of ``sigmaslam run``) with ``filter``
    and ``motion`` set."""
    return replace(base if base is not None else SlamSettings(), filter=filter_name, motion=motion)


def run_row(folder: Path, band: tuple[float, float] | None = None) -> dict:
    """The table row of one finished run folder (``metrics.json``, ``run.json`` and the benchmark's
    ``bench.json``: world, seed, filter, motion, CPU seconds)."""
    band = nees_band() if band is None else band
    metrics, info, bench = read_run(folder)
    per_scan = metrics["nees"]["per_scan"]
    nees = nees_numbers(per_scan, band)
    health = info.get("covariance_health") or {}
    n = int(metrics["n_scans"])
    cpu, extract = bench["filter_cpu_seconds"], bench["extract_cpu_seconds"]
    return {
        "world": bench["world"], "seed": bench["seed"], "filter": bench["filter"], "motion": bench["motion"],
        "n_scans": n, "nees_scans": nees["n_scans"], "nees_fraction_inside": nees["fraction_inside"],
        "nees_fraction_below": nees["fraction_below"], "nees_fraction_above": nees["fraction_above"],
        "nees_time_average": nees["time_average"], "nees_undefined": nees["undefined"],
        "position_error_mean": metrics["position_error"]["mean"],
        "position_error_max": metrics["position_error"]["max"],
        "rotation_error_max_deg": metrics["rotation_error"]["max_deg"],
        "covariance_repairs": health.get("repairs"), "covariance_checks": health.get("checks"),
        "filter_cpu_seconds": cpu, "extract_cpu_seconds": extract,
        "scans_per_cpu_second": n / cpu if cpu > 0 else float("nan"),
        "scans_per_cpu_second_end_to_end": n / (cpu + extract) if cpu + extract > 0 else float("nan"),
        "passes": bool(nees["fraction_inside"] >= FRACTION_GOAL
                       and AVERAGE_GOAL[0] <= nees["time_average"] <= AVERAGE_GOAL[1]),
        "finished": bench.get("finished"), "load_average": bench.get("load_average"),
        "nees_per_scan": per_scan,
    }


def run_world(out: Path, world: str, seed: int, n_scans: int, filters: Sequence[str],
              motions: Sequence[str], base: SlamSettings | None = None) -> list[dict]:
    """All runs of one world × seed: synthesize it and extract its planes once (only when a run is
    missing from ``out``), run each filter × motion on them (from ``base``, default the defaults),
    write each run's folder; the rows of every run of the pair, the finished ones read back from
    ``out``."""
    band = nees_band()
    todo = [(f, m) for f in filters for m in motions
            if not reusable(run_folder(out, world, seed, n_scans, f, m), run_settings(f, m, base))]
    if todo:
        sequence, truth, extract_cpu = synthesize_and_extract(world, seed, n_scans, NAME)
        for filter_name, motion in todo:
            bench = {"benchmark": NAME, "world": world, "seed": seed, "n_scans": n_scans,
                     "filter": filter_name, "motion": motion, "extract_cpu_seconds": extract_cpu}
            run_and_write(run_folder(out, world, seed, n_scans, filter_name, motion), sequence, truth,
                          run_settings(filter_name, motion, base), f"{world} seed {seed}", bench)
    rows = []
    for f in filters:
        for m in motions:
            folder = run_folder(out, world, seed, n_scans, f, m)
            rows.append({**run_row(folder, band), "folder": folder.relative_to(out).as_posix()})
    return rows


# --------------------------------------------------------------------------- summaries


#: the numbers summarized over seeds
SUMMARY_KEYS = ("nees_fraction_inside", "nees_fraction_below", "nees_fraction_above",
                "nees_time_average", "position_error_mean", "position_error_max",
                "rotation_error_max_deg", "covariance_repairs", "scans_per_cpu_second")


def summarize(rows: Sequence[dict], grid: Grid,
              confidence: float = CONFIDENCE) -> tuple[list[dict], list[dict]]:
    """Per world × filter × motion over seeds (mean, min, max of :data:`SUMMARY_KEYS`, passing runs),
    and per world × filter and motion pair (A, B), A listed before B, the paired difference A − B of
    the max position error over the seeds both ran (mean, Student-t ``confidence`` interval)."""
    index = {(r["world"], r["filter"], r["motion"], r["seed"]): r for r in rows}
    summary, paired = [], []
    for w in grid.worlds:
        for f in grid.filters:
            for m in grid.motions:
                runs = [index[(w, f, m, s)] for s in grid.seeds if (w, f, m, s) in index]
                if not runs:
                    continue
                entry = {"world": w, "filter": f, "motion": m, "n_seeds": len(runs),
                         "passing": sum(r["passes"] for r in runs)}
                entry.update({k: _stats(r[k] for r in runs) for k in SUMMARY_KEYS})
                summary.append(entry)
            for i, a in enumerate(grid.motions):
                for b in grid.motions[i + 1:]:
                    seeds = [s for s in grid.seeds if (w, f, a, s) in index and (w, f, b, s) in index]
                    if not seeds:
                        continue
                    d = paired_difference([index[(w, f, a, s)]["position_error_max"] for s in seeds],
                                          [index[(w, f, b, s)]["position_error_max"] for s in seeds],
                                          confidence, (a, b))
                    paired.append({"world": w, "filter": f, "a": a, "b": b, "metric": "position_error_max",
                                   "seeds": seeds, **d.to_dict()})
    return summary, paired


# --------------------------------------------------------------------------- tables


def _range(s: dict, fmt: str, scale: float = 1.0) -> str:
    if not s["n"]:
        return "–"
    mean, lo, hi = (format(s[k] * scale, fmt) for k in ("mean", "min", "max"))
    return mean if s["n"] < 2 else f"{mean} ({lo} – {hi})"


def markdown(rows: Sequence[dict], summary: Sequence[dict], paired: Sequence[dict], grid: Grid,
             band: tuple[float, float]) -> str:
    """The three tables: one row per run, the summary over seeds, the paired differences."""
    order = {(w, s, f, m): i for i, (w, s, f, m) in enumerate(
        (w, s, f, m) for w in grid.worlds for s in grid.seeds for f in grid.filters for m in grid.motions)}
    runs = sorted(rows, key=lambda r: order.get((r["world"], r["seed"], r["filter"], r["motion"]),
                                                len(order)))
    lo, hi = band
    body = [[r["world"], str(r["seed"]), r["filter"], r["motion"], str(r["n_scans"]),
             _f(100 * r["nees_fraction_inside"], ".0f") + ("" if not r["nees_undefined"]
                                                            else f" ({r['nees_undefined']} undef.)"),
             f"{_f(100 * r['nees_fraction_below'], '.0f')} / {_f(100 * r['nees_fraction_above'], '.0f')}",
             _f(r["nees_time_average"], ".2f"), _f(r["position_error_mean"], ".3f"),
             _f(r["position_error_max"], ".3f"), _f(r["rotation_error_max_deg"], ".2f"),
             "–" if r["covariance_repairs"] is None else str(r["covariance_repairs"]),
             _f(r["scans_per_cpu_second"], ".1f"), _f(r["scans_per_cpu_second_end_to_end"], ".1f"),
             "yes" if r["passes"] else "no"] for r in runs]
    per_run = _table(["world", "seed", "filter", "motion", "scans", "NEES in band [%]",
                      "below / above band [%]", "NEES avg",
                      "mean pos. err [m]", "max pos. err [m]", "max rot. err [deg]", "cov. repairs",
                      "filter scans/s (CPU)", "end to end scans/s (CPU)", "passes"], body)
    summ = _table(["world", "filter", "motion", "seeds", "passing", "NEES in band [%]",
                   "below / above band [%] (mean)", "NEES avg",
                   "mean pos. err [m]", "max pos. err [m]", "max rot. err [deg]", "cov. repairs",
                   "filter scans/s (CPU)"],
                  [[s["world"], s["filter"], s["motion"], str(s["n_seeds"]), f"{s['passing']}/{s['n_seeds']}",
                    _range(s["nees_fraction_inside"], ".0f", 100),
                    f"{_f(100 * s['nees_fraction_below']['mean'], '.0f')} / "
                    f"{_f(100 * s['nees_fraction_above']['mean'], '.0f')}",
                    _range(s["nees_time_average"], ".2f"),
                    _range(s["position_error_mean"], ".3f"), _range(s["position_error_max"], ".3f"),
                    _range(s["rotation_error_max_deg"], ".2f"), _range(s["covariance_repairs"], ".0f"),
                    _range(s["scans_per_cpu_second"], ".1f")] for s in summary])
    pct = round(100 * CONFIDENCE)
    pairs = _table(["world", "filter", "A − B", "seeds", "mean [m]", f"{pct} % t interval [m]", "verdict"],
                   [[p["world"], p["filter"], f"{p['a']} − {p['b']}", str(p["n"]), _f(p["mean"], "+.3g"),
                     "–" if not np.isfinite(p["ci"][0]) else f"{p['ci'][0]:+.3g} … {p['ci'][1]:+.3g}",
                     p["verdict"]] for p in paired]) if paired else "(one motion: no pairs)"
    scans = "each world's whole route" if grid.n_scans is None else f"the first {grid.n_scans} scans"
    based = ("".join(f"{w}'s runs start from the settings of its --config (noise: "
                     f"odometry σ {', '.join(f'{v:.3g}' for v in b.noise.odometry_sigma)}, measurement "
                     f"inflation {b.noise.measurement_inflation:.3g}); " for w, b in grid.bases)
             + "every other world's from the defaults of `sigmaslam run`.\n\n") if grid.bases else ""
    return (f"### consistency3d: vehicle NEES, accuracy and speed by motion ({scans})\n\n{based}"
            f"NEES band of one run (two-sided {pct} %, χ²₆): [{lo:.3f}, {hi:.3f}], counted from scan "
            f"{FIRST_SCAN} (scan 0 is the given first pose); a run passes when its "
            f"NEES is inside in ≥ {100 * FRACTION_GOAL:.0f} % of the scans and its time average is in "
            f"[{AVERAGE_GOAL[0]:g}, {AVERAGE_GOAL[1]:g}]. Speed: scans per CPU second of the filter on "
            f"the extracted planes; end to end adds the world's extraction CPU time.\n\n"
            f"Per run:\n\n{per_run}\n\nOver seeds (mean, and range min – max):\n\n{summ}\n\n"
            f"Paired differences of the max position error, seed by seed (A − B < 0: A lower):\n\n{pairs}\n")


# --------------------------------------------------------------------------- driver


def check_out(out: Path) -> None:
    """Raise unless ``out`` is absent, an empty folder, or an earlier ``consistency3d`` folder (it has
    the benchmark's ``results.json``): nothing else is ever written into."""
    world_runs.check_out(out, NAME)


def _write(out: Path, grid: Grid, rows: list[dict], sessions: list[dict]) -> None:
    band = nees_band()
    summary, paired = summarize(rows, grid)
    text = markdown(rows, summary, paired, grid, band)
    sessions[-1].update(finished=now(), load_average_end=list(os.getloadavg()))
    done = {"benchmark": NAME, "machine": describe_machine(), "grid": asdict(grid), "band": list(band),
            "first_scan": FIRST_SCAN, "fraction_goal": FRACTION_GOAL, "average_goal": list(AVERAGE_GOAL),
            "sessions": sessions, "rows": rows, "summary": summary, "paired": paired}
    atomic_write_text(out / "results.json", json.dumps(json_safe(done), indent=1) + "\n")
    atomic_write_text(out / "table.md", f"Machine: {describe_machine()}\n\n{text}")


def run_grid(grid: Grid, out: str | os.PathLike[str], workers: int | None = None,
             progress: Callable[[str, int, int, float], None] | None = None) -> str:
    """Run (or resume) ``grid`` into ``out`` and return its Markdown (also ``out/table.md``).

    ``workers`` processes run the world × seed pairs (None: one per CPU, at most one per pair; 1 runs
    them in this process). ``progress(label, done, total, seconds)`` is called after each pair.
    """
    out = Path(out)
    check_out(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = grid.jobs()
    n_workers = min(len(jobs), os.cpu_count() or 1) if workers is None else max(1, int(workers))
    # every invocation on this folder (a resumed grid has several), with the load when it ran
    sessions = [*earlier_sessions(out), {"started": now(), "workers": n_workers,
                                          "load_average_start": list(os.getloadavg())}]
    rows: list[dict] = []
    _write(out, grid, rows, sessions)
    started = time.perf_counter()

    def finished(job: tuple[str, int], new: list[dict]) -> None:
        rows.extend(new)
        _write(out, grid, rows, sessions)
        if progress is not None:
            progress(f"{job[0]} seed {job[1]}", len(rows) // (len(grid.filters) * len(grid.motions)),
                     len(jobs), time.perf_counter() - started)

    args = [(out, w, s, grid.scans(w), grid.filters, grid.motions, grid.base(w)) for w, s in jobs]
    run_jobs(run_world, args, lambda i, new: finished(jobs[i], new), n_workers)
    return (out / "table.md").read_text(encoding="utf-8")
