"""The Monte Carlo study as a resumable job: schedule chunks, checkpoint them, write the results.

:func:`run_study` runs every (filter, chunk) :class:`~.montecarlo.ChunkTask` in-process, on a local
process pool, or on a Dask cluster, and saves each finished chunk at once to a checkpoint folder
(one ``.npz`` per chunk, written atomically). A rerun with the same settings loads the finished
chunks and runs only the rest; because chunks and their random streams depend on the settings
alone, the result equals an uninterrupted run. Checkpoints live under a folder named by a
fingerprint of the settings, so a study with other settings never mixes with them.

:func:`write_study` writes ``summary.json``, the per-run results (``runs.csv`` and
``runs/<filter>.npz``: per-step errors and NEES, estimated paths, final maps) and the figures
(``fig1_position_error.png``, ``fig2_map_paths.png``, ``fig3_nees.png``,
``fig4_paired_difference.png``) into a folder (the CLI passes the temporary folder of
:func:`~sigmaslam.outputs.atomic_output_dir`). Nothing here prints: progress goes to a callback.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..eval.crlb import rmse_to_bound
from ..jobs import run_jobs
from ..outputs import json_safe
from ..slam.association import ASSOCIATIONS
from ..slam.engine import MODES
from .chunks import ChunkResult, ChunkTask, merge_chunks, plan_chunks
from .config import SimSettings
from .crlb import crlb_for_simulation
from .maps import SimMap
from .runs import run_chunk
from .simulator import TruePath, simulate_path

__all__ = ["StudySettings", "add_crlb", "load_checkpoints", "run_study", "write_study"]

#: at most about this many time steps per line in the figures
_PLOT_POINTS = 1500

#: relative cost of one run step per filter (for scheduling the longest chunks first)
_COST = {"rspkf": 4.0, "ukf": 1.2, "ckf": 1.2, "ekf": 1.0}


@dataclass
class StudySettings:
    """What defines a study (and its results): filters, runs, seed, mode, association, sim, map."""

    filters: Sequence[str]
    runs: int
    seed: int
    config: SimSettings
    sim_map: SimMap
    mode: str = "partial"
    association: str = "known"
    chunk_size: int = 50

    def __post_init__(self) -> None:
        self.filters = [f.lower() for f in self.filters]
        if not self.filters or len(set(self.filters)) != len(self.filters):
            raise ParameterError("give one or more distinct filters")
        if self.mode not in MODES:
            raise ParameterError(f"unknown mode {self.mode!r}: choose {' or '.join(MODES)}")
        if self.association not in ASSOCIATIONS:
            raise ParameterError(f"unknown association {self.association!r}: choose one of "
                                 f"{', '.join(ASSOCIATIONS)}")
        if self.runs < 1 or self.chunk_size < 1:
            raise ParameterError("runs and chunk size must be at least 1")
        if len(self.sim_map.landmarks) == 0:
            raise ParameterError("the map has no landmarks: nothing to do SLAM with")

    def describe(self) -> dict:
        """A JSON-ready description (what the fingerprint covers)."""
        return {
            "filters": list(self.filters), "runs": self.runs, "seed": self.seed, "mode": self.mode,
            "association": self.association, "chunk_size": self.chunk_size, "sim": self.config.to_dict(),
            "map": {"name": self.sim_map.name, "start": self.sim_map.start.tolist(),
                    "waypoints": self.sim_map.waypoints.tolist(),
                    "landmarks": self.sim_map.landmarks.tolist()},
        }

    def fingerprint(self, filter_name: str) -> str:
        """Hash of everything a filter's results depend on (shared by the other filters' settings)."""
        d = self.describe()
        d["filters"] = [filter_name]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def tasks(self, path: TruePath) -> list[ChunkTask]:
        """All (filter, chunk) tasks of the study."""
        size = self.chunk_size if self.association == "known" else 1  # data-driven: one run per task
        return [ChunkTask(f, chunk, self.seed, self.config, self.sim_map, path, self.mode, self.association)
                for f in self.filters for chunk in plan_chunks(self.runs, size)]


def _checkpoint(folder: Path, settings: StudySettings, task: ChunkTask) -> Path:
    return folder / settings.fingerprint(task.filter) / f"{task.key}.npz"


def _save(path: Path, result: ChunkResult) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".chunk-", suffix=".npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez(tmp, **result.to_arrays())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load(path: Path) -> ChunkResult | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            return ChunkResult.from_arrays({k: data[k] for k in data.files})
    except (OSError, ValueError, KeyError):
        return None  # unreadable or from an older layout: run the chunk again


def load_checkpoints(
    folder: Path, settings: StudySettings, tasks: Sequence[ChunkTask]
) -> dict[str, ChunkResult]:
    """Finished chunks found in ``folder`` for these settings, by task key."""
    found = {}
    for t in tasks:
        p = _checkpoint(folder, settings, t)
        if p.exists():
            r = _load(p)
            if r is not None and list(r.runs) == t.runs:
                found[t.key] = r
    return found


ProgressCallback = Callable[[ChunkResult, bool], None]


def run_study(
    settings: StudySettings,
    checkpoints: Path | None = None,
    workers: int = 1,
    dask: str | None = None,
    on_chunk: ProgressCallback | None = None,
) -> tuple[TruePath, dict[str, ChunkResult]]:
    """Run (or resume) the study; return the true path and the merged results per filter.

    Args:
        checkpoints: folder for finished chunks (``None``: no checkpointing).
        workers: processes of the local pool (1: run in this process). With ``dask="local"``, the
            number of workers of the LocalCluster started on the loopback interface.
        dask: ``None``, ``"local"`` or the address of a running ``dask.distributed`` scheduler.
        on_chunk: called with each chunk result and whether it came from a checkpoint.
    """
    path = simulate_path(settings.sim_map, settings.config)
    tasks = settings.tasks(path)
    done = load_checkpoints(checkpoints, settings, tasks) if checkpoints is not None else {}
    results: list[ChunkResult] = []
    for t in tasks:
        if t.key in done:
            results.append(done[t.key])
            if on_chunk:
                on_chunk(done[t.key], True)
    todo = sorted((t for t in tasks if t.key not in done),
                  key=lambda t: -_COST.get(t.filter, 1.0) * len(t.runs))

    def finished(task: ChunkTask, result: ChunkResult) -> None:
        if checkpoints is not None:
            _save(_checkpoint(checkpoints, settings, task), result)
        results.append(result)
        if on_chunk:
            on_chunk(result, False)

    run_jobs(run_chunk, [(t,) for t in todo], lambda i, result: finished(todo[i], result), workers=workers,
             dask=dask, keys=[f"sigmaslam-{t.key}" for t in todo],
             purpose="running the Monte Carlo study on Dask")
    merged = merge_chunks(results)
    return path, {f: merged[f] for f in settings.filters}


# --------------------------------------------------------------------------- outputs


def _per_run_rows(results: dict[str, ChunkResult]) -> list[dict]:
    rows = []
    for name, r in results.items():
        pe, he, ne = (np.nanmean(a, axis=1) for a in (r.position_error, r.heading_error, r.nees))
        for b, run in enumerate(r.runs):
            rows.append({"filter": name, "run": int(run), "position_error_mean": float(pe[b]),
                         "position_error_final": float(r.position_error[b, -1]),
                         "heading_error_mean_deg": float(np.degrees(he[b])), "nees_mean": float(ne[b]),
                         "map_error": float(r.map_error[b])})
    return rows


def add_crlb(settings: StudySettings, path: TruePath, results: dict[str, ChunkResult], summary: dict):
    """Compute the posterior Cramér-Rao bound of the study (:mod:`sigmaslam.sim.crlb`) and add it
    to ``summary``: per filter ``crlb`` (RMSE-to-bound ratios) and a top-level ``crlb`` entry.
    Returns the :class:`~sigmaslam.eval.crlb.CrlbResult` (for Fig. 1 and ``crlb.csv``)."""
    bound = crlb_for_simulation(settings.config, settings.sim_map, path=path)
    for name, r in results.items():
        summary["filters"][name]["crlb"] = rmse_to_bound(r.position_error, bound,
                                                         heading_error=r.heading_error)
    b, hb = bound.position_rmse_bound[1:], np.degrees(bound.heading_bound[1:])
    summary["crlb"] = {
        "position_rmse_bound": {"time_rms": float(np.sqrt(np.mean(b**2))), "max": float(np.max(b)),
                                "final": float(b[-1])},
        "heading_bound_deg": {"time_rms": float(np.sqrt(np.mean(hb**2))), "max": float(np.max(hb)),
                              "final": float(hb[-1])},
        "method": bound.method,
    }
    return bound


def write_study(
    folder: Path, settings: StudySettings, path: TruePath, results: dict[str, ChunkResult], summary: dict,
    figures: bool = True, bound=None,
) -> list[Path]:
    """Write ``summary.json``, ``runs.csv``, ``runs/<filter>.npz`` and the figures; return the files.

    With ``bound`` (from :func:`add_crlb`) also ``crlb.csv`` and the bound in Fig. 1.
    """
    folder = Path(folder)
    written = []
    if bound is not None:
        p = folder / "crlb.csv"
        t = np.arange(path.n_steps + 1) * settings.config.dt
        rows = [f"{a:.4f},{b:.6g},{np.degrees(c):.6g}"
                for a, b, c in zip(t, bound.position_rmse_bound, bound.heading_bound)]
        p.write_text("t,position_rmse_bound_m,heading_bound_deg\n" + "\n".join(rows) + "\n", encoding="utf-8")
        written.append(p)
    doc = {"settings": settings.describe(), "steps": path.n_steps,
           "observations": len(path.observation_steps), "route_completed": path.completed, **summary}
    p = folder / "summary.json"
    p.write_text(json.dumps(json_safe(doc), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    written.append(p)
    rows = _per_run_rows(results)
    p = folder / "runs.csv"
    keys = list(rows[0])
    p.write_text("\n".join([",".join(keys)] + [",".join(str(r[k]) for k in keys) for r in rows]) + "\n",
                 encoding="utf-8")
    written.append(p)
    (folder / "runs").mkdir(exist_ok=True)
    for name, r in results.items():
        p = folder / "runs" / f"{name}.npz"
        arrays = r.to_arrays()
        for key in ("position_error", "heading_error", "nees"):  # per-step curves: float32 is plenty
            arrays[key] = arrays[key].astype(np.float32)
        np.savez(p, **arrays, true_path=path.poses)  # float data hardly compresses: keep it fast
        written.append(p)
    if figures:
        written += _figures(folder, settings, path, results, summary, bound)
    return written


def _figures(folder: Path, settings: StudySettings, path: TruePath, results: dict[str, ChunkResult],
             summary: dict, bound=None) -> list[Path]:
    # lazy: matplotlib (0.8-0.9 s measured here) only when figures are drawn (sim2d --no-figures)
    from ..eval.plots import plot_error_over_time, plot_nees, plot_planar_map, save_figure

    T = path.n_steps + 1
    keep = np.unique(np.r_[np.arange(0, T, max(1, T // _PLOT_POINTS)), T - 1])  # plotted steps
    t = keep * settings.config.dt
    written = []
    curves = {n: np.nanmean(r.position_error[:, keep], axis=0) for n, r in results.items()}
    spread = {n: (np.nanpercentile(r.position_error[:, keep], 10, axis=0),
                  np.nanpercentile(r.position_error[:, keep], 90, axis=0)) for n, r in results.items()}
    M = settings.runs
    fig = plot_error_over_time(curves, t, spread=spread, xlabel="time [s]",
                               ylabel="average position error norm [m]",
                               title=f"Average position error norm over {M} runs (band: 10-90% of runs)")
    if bound is not None:  # an RMSE bound: the mean error norm may lie below it (E‖e‖ ≤ √E‖e‖²)
        fig.axes[0].plot(t, bound.position_rmse_bound[keep], "--", color="black", lw=1.1,
                         label="PCRB (bound on the RMSE)")
        fig.axes[0].legend(loc="best", fontsize="small")
    p = folder / "fig1_position_error.png"
    save_figure(fig, p)
    written.append(p)

    paths = {"truth": path.poses[keep, :2]}
    est_lm, est_cov = {}, {}
    for n, r in results.items():
        paths[n] = r.path[0, keep, :2]
        mapped = np.isfinite(r.landmarks[0, :, 0])
        est_lm[n] = r.landmarks[0, mapped]
        est_cov[n] = r.landmark_cov[0, mapped]
    fig = plot_planar_map(paths, true_landmarks=settings.sim_map.landmarks, estimated_landmarks=est_lm,
                          landmark_covariances=est_cov, waypoints=settings.sim_map.waypoints,
                          title="Feature map and estimated paths (run 0)")
    p = folder / "fig2_map_paths.png"
    save_figure(fig, p)
    written.append(p)

    ref = "rspkf" if "rspkf" in results else next(iter(results))
    diffs, bands = {}, {}
    for n, r in results.items():
        if n == ref or M < 2:
            continue
        d = results[ref].position_error[:, keep] - r.position_error[:, keep]  # paired by run (CRN)
        mean = np.nanmean(d, axis=0)
        half = 1.96 * np.nanstd(d, axis=0, ddof=1) / np.sqrt(M)
        diffs[f"{ref} − {n}"] = mean
        bands[f"{ref} − {n}"] = (mean - half, mean + half)
    if diffs:
        fig = plot_error_over_time(diffs, t, spread=bands, xlabel="time [s]",
                                   ylabel="paired difference of position error [m]",
                                   title=f"Per-step paired difference over {M} runs "
                                         "(band: ≈95% CI of the mean)")
        fig.axes[0].axhline(0.0, color="#555555", lw=0.8)
        p = folder / "fig4_paired_difference.png"
        save_figure(fig, p)
        written.append(p)

    nees = {n: np.nanmean(r.nees[:, keep], axis=0) for n, r in results.items()}
    band = tuple(next(iter(summary["filters"].values()))["nees"]["band"])
    fig = plot_nees(nees, band, 3, t, xlabel="time [s]",
                    title=f"Vehicle NEES averaged over {M} runs, 95% χ² band")
    p = folder / "fig3_nees.png"
    save_figure(fig, p)
    written.append(p)
    return written
