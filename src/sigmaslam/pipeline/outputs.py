"""Run folders of planar SLAM: trajectories, map, metrics, association log, figures, comparison.

One run (``write_run``)::

    DIR/trajectory.tum, trajectory.kitti     estimated poses (evo reads both)
    DIR/odometry.tum                         the odometry-only baseline
    DIR/groundtruth.tum, groundtruth.kitti   the truth (if any)
    DIR/map.json                             planes [n, d], 4×4 covariances, hulls, centroids, scatter
    DIR/map.ply                              the hulls as polygons coloured by id, with id, n, d
    DIR/registered_scans.ply                 on request: the scans moved by the estimated poses,
                                             voxel-averaged (:mod:`sigmaslam.pipeline.ply`)
    DIR/states.npz                           scans, x_vehicle (T, 6), P_vehicle (T, 6, 6)
    DIR/metrics.json                         errors per scan and summaries (only with ground truth)
    DIR/associations.jsonl                   one JSON line per measured plane and scan
    DIR/run.json                             filter, settings, dataset, summary, timings, and per
                                             scan the pose directions its planes constrain
    DIR/fig3_odometry_error.png, fig5_map.png, fig6_position_error.png, fig7_rotation_error.png
    DIR/config.toml                          the resolved configuration (``sigmaslam run``)

Several filters (``write_comparison``): one such folder per filter under ``DIR/<filter>/`` plus
``DIR/comparison.json``, ``DIR/comparison.md`` and the figures with one line per filter.
Every folder is written through :func:`sigmaslam.outputs.atomic_output_dir`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..datasets.trajectory import write_kitti, write_tum
from ..outputs import atomic_output_dir, software_versions
from .constraints import constraint_summary
from .figures import PendingFigures, comparison_figure_jobs, landmark_polygons, run_figure_jobs
from .ply import RegisteredScans, registered_cloud, write_cloud_ply, write_map_ply

#: the paper's §4.2 figures on the real Hannover data (read off its text)
PAPER_NUMBERS = {
    "ukf": {"max_position_error_m": 6.5},
    "ckf": {"max_position_error_m": 6.5},
    "rspkf": {"max_position_error_m": 4.0},
}


def _json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=1, allow_nan=True) + "\n", encoding="utf-8")


def map_json(result) -> dict:
    """The planar map: every landmark's plane, covariance and world-frame extent."""
    polys = landmark_polygons(result.plane_map, result.landmarks)
    planes = []
    for lid, (plane, cov) in sorted(result.landmarks.items()):
        ext = result.plane_map.extents.get(lid)
        row = {"id": int(lid), "normal": plane[:3].tolist(), "d": float(plane[3]), "covariance": cov.tolist()}
        if ext is not None:
            row.update(ext.to_dict())
            row["hull"] = polys.get(lid, ext.hull).tolist()
        planes.append(row)
    return {"frame": "dataset world frame, metres; planes n·x + d = 0", "planes": planes}


def summary(result) -> dict:
    """The headline numbers of a run (also a row of the comparison table)."""
    t = result.timings
    row = {
        "filter": result.filter,
        "mode": result.settings.get("mode"),
        "motion": result.settings.get("motion"),
        "n_scans": len(result.scans),
        "n_landmarks": len(result.landmarks),
        "filter_ms_per_scan": float(np.nanmean(t["filter"]) * 1e3),
        "extract_ms_per_scan": float(np.nanmean(t.get("extract", np.array([np.nan]))) * 1e3),
        "scans_per_second": float(len(result.scans) / result.wall_seconds) if result.wall_seconds else None,
    }
    m = result.metrics
    if m:
        row.update({
            "position_mean_m": m["position_error"]["mean"],
            "position_max_m": m["position_error"]["max"],
            "position_rmse_m": m["position_error"]["rmse"],
            "position_final_m": m["position_error"]["final"],
            "rotation_mean_deg": m["rotation_error"]["mean_deg"],
            "rotation_max_deg": m["rotation_error"]["max_deg"],
            "odometry_position_max_m": m["odometry_position_error"]["max"],
            "odometry_position_mean_m": m["odometry_position_error"]["mean"],
            "nees_mean": m["nees"]["time_average"],
        })
    if result.consistency:
        row.update(diverged=result.consistency["diverged"],
                   diverged_scans=result.consistency["diverged_steps"],
                   nis_fraction_outside=result.consistency["fraction_outside"])
    if result.covariance_health:
        row["covariance_repairs"] = result.covariance_health["repairs"]
    if result.constraints:
        c = constraint_summary(result.constraints)
        row.update(n_underconstrained=c["n_underconstrained"],
                   underconstrained_scans=c["underconstrained_scans"])
    return row


def write_run_files(result, folder: Path, figures: bool = True,
                    registered: RegisteredScans | None = None, pool=None) -> None:
    """Write one run's files into an existing ``folder`` (see the module docstring); with
    ``registered``, its scans are read again for ``registered_scans.ply``; the figures by the
    processes of ``pool`` (a :class:`~sigmaslam.pipeline.figure_pool.FigurePool`) while the other
    files are written, when one is given."""
    pending = PendingFigures(run_figure_jobs(result), folder, pool) if figures else None
    write_tum(folder / "trajectory.tum", result.poses, result.timestamps)
    write_kitti(folder / "trajectory.kitti", result.poses)
    write_tum(folder / "odometry.tum", result.odometry, result.timestamps)
    if result.ground_truth is not None:
        write_tum(folder / "groundtruth.tum", result.ground_truth, result.timestamps)
        write_kitti(folder / "groundtruth.kitti", result.ground_truth)
    _json(folder / "map.json", map_json(result))
    write_map_ply(folder / "map.ply", result.landmarks, result.plane_map)
    if registered is not None:
        points, counts = registered_cloud(registered.dataset, result.poses, result.scans,
                                          registered.voxel_size)
        write_cloud_ply(folder / "registered_scans.ply", points, counts, registered.voxel_size)
    ranks = {}
    if result.constraints and len(result.constraints) == len(result.scans):
        ranks = {"translation_rank": np.array([c.translation_rank for c in result.constraints]),
                 "rotation_rank": np.array([c.rotation_rank for c in result.constraints])}
    np.savez_compressed(folder / "states.npz", scans=result.scans, x_vehicle=result.x_vehicle,
                        P_vehicle=result.P_vehicle, timestamps=result.timestamps, **ranks)
    with open(folder / "associations.jsonl", "w", encoding="utf-8") as fh:
        for d in result.decisions:
            fh.write(json.dumps(d) + "\n")
    _json(folder / "run.json", {"filter": result.filter, "dataset": result.dataset,
                                "settings": result.settings, "summary": summary(result),
                                "wall_seconds": result.wall_seconds,
                                "constraints_summary": constraint_summary(result.constraints),
                                "landmark_merges": result.merges,
                                "consistency": result.consistency,
                                "covariance_health": result.covariance_health,
                                "constraints": [c.to_dict() for c in result.constraints],
                                "software": software_versions()})
    if result.metrics:
        _json(folder / "metrics.json", result.metrics)
    if pending is not None:
        pending.wait()


def write_config(folder: Path, config_toml: str | None) -> None:
    """``folder/config.toml``: the resolved configuration of the command that wrote the folder."""
    if config_toml is not None:
        (folder / "config.toml").write_text(config_toml, encoding="utf-8")


def write_run(result, out_dir: str | os.PathLike[str], figures: bool = True,
              config_toml: str | None = None, registered: RegisteredScans | None = None,
              pool=None) -> Path:
    """Write one run folder atomically (with ``config.toml`` when ``config_toml`` is given, and
    ``registered_scans.ply`` with ``registered``; the figures drawn by ``pool``'s processes when
    given); returns its path."""
    with atomic_output_dir(out_dir) as tmp:
        write_run_files(result, tmp, figures, registered, pool)
        write_config(tmp, config_toml)
    return Path(out_dir)


def comparison_markdown(rows: list[dict]) -> str:
    """The comparison table of several filters on one dataset, with the paper's numbers beside."""
    has_truth = any("position_max_m" in r for r in rows)
    head = ["filter", "mode", "scans", "planes"]
    if has_truth:
        head += ["mean pos. err [m]", "max pos. err [m]", "RMSE [m]", "mean rot. err [deg]",
                 "max rot. err [deg]", "paper max pos. err [m] (Hannover)"]
    head += ["filter ms/scan", "scans/s (end to end)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def f(v, fmt="{:.3f}"):
        return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)

    for r in rows:
        cells = [r["filter"], str(r["mode"]), str(r["n_scans"]), str(r["n_landmarks"])]
        if has_truth:
            paper = PAPER_NUMBERS.get(r["filter"], {}).get("max_position_error_m")
            cells += [f(r.get("position_mean_m")), f(r.get("position_max_m")), f(r.get("position_rmse_m")),
                      f(r.get("rotation_mean_deg"), "{:.2f}"), f(r.get("rotation_max_deg"), "{:.2f}"),
                      f(paper, "≈{:.1f}")]
        cells += [f(r["filter_ms_per_scan"], "{:.1f}"), f(r.get("scans_per_second"), "{:.1f}")]
        lines.append("| " + " | ".join(cells) + " |")
    if has_truth and rows:
        r = rows[0]
        cells = ["odometry only", "–", str(r["n_scans"]), "–", f(r.get("odometry_position_mean_m")),
                 f(r.get("odometry_position_max_m"))]
        lines.append("| " + " | ".join(cells + ["–"] * (len(head) - len(cells))) + " |")
    return "\n".join(lines) + "\n"


def write_comparison(results: list, out_dir: str | os.PathLike[str], figures: bool = True,
                     config_toml: str | None = None, registered: RegisteredScans | None = None,
                     pool=None) -> Path:
    """Write ``DIR/<filter>/`` run folders, ``comparison.json``, ``comparison.md``, joint figures
    (by ``pool``'s processes when given) and ``DIR/config.toml`` when ``config_toml`` is given
    (``registered``: each filter's ``registered_scans.ply``)."""
    with atomic_output_dir(out_dir) as tmp:
        write_config(tmp, config_toml)
        joint = PendingFigures(comparison_figure_jobs(results), tmp, pool) if figures else None
        for r in results:
            sub = tmp / r.filter
            sub.mkdir()
            write_run_files(r, sub, figures, registered, pool)
        rows = [summary(r) for r in results]
        _json(tmp / "comparison.json", {"dataset": results[0].dataset if results else "",
                                        "rows": rows, "paper": PAPER_NUMBERS})
        (tmp / "comparison.md").write_text(comparison_markdown(rows), encoding="utf-8")
        if joint is not None:
            joint.wait()
    return Path(out_dir)
