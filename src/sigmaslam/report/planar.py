"""The planar SLAM report: a ``sigmaslam run`` folder (one filter, or ``--filters`` several) → one page.

:func:`planar_report` reads a single run folder (``run.json`` and the files of
:func:`sigmaslam.pipeline.write_run` in the folder itself) or the comparison folder written by
:func:`sigmaslam.pipeline.write_comparison`::

    DIR/comparison.json                        rows (one per filter) and the paper's numbers
    DIR/<filter>/run.json, metrics.json        settings, summary, per-scan errors
    DIR/<filter>/map.json                      planes with hulls (world frame)
    DIR/<filter>/trajectory.tum, groundtruth.tum, odometry.tum
    DIR/fig*.png, DIR/<filter>/fig5_map.png    figures

and builds a :class:`~sigmaslam.report.html.Report`: the comparison table (mean and max position
error, RMSE, rotation error, filter time per scan, NEES) with the odometry-only baseline and the
paper's maxima on the real Hannover data beside it, the figures, the settings and the 3D scene
(the map of one filter, RSPKF by default, with every estimated path, the odometry and the truth).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..choices import RULE_NAMES
from ..datasets.trajectory import read_tum
from ..errors import InputError
from ..eval.plots import color_for
from .html import Figure, Report, TableRow, TextTable, _num

__all__ = ["PAPER_MAX_POSITION_M", "is_single_run", "planar_report", "reference_table", "run_folders",
           "scene_from_folder"]

#: the paper's maximum position error norm on the real Hannover set (§4.2, read off its text)
PAPER_MAX_POSITION_M = {"ukf": 6.5, "ckf": 6.5, "rspkf": 4.0}

FILTER_ORDER = RULE_NAMES

_FIGURES = [
    ("fig6_position_error.png", "Position error norm over scans, one line per filter, with the odometry-only "
                                "baseline (the paper's Fig. 6)."),
    ("fig7_rotation_error.png", "Rotation error norm over scans (the paper's Fig. 7)."),
    ("fig3_odometry_error.png", "Odometry error per scan against ground truth, translation and rotation, "
                                "with histograms: its bias and non-Gaussian spread (the paper's Fig. 3)."),
]


def _load_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "missing (not a sigmaslam run folder?)") from None
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON: {exc.msg}", line=exc.lineno) from None


def _positions(path: Path) -> list[list[float]] | None:
    if not path.exists():
        return None
    _, poses = read_tum(path)
    return np.round(poses[:, :3, 3], 3).tolist()


def _f(v) -> float:
    return float(v) if isinstance(v, int | float) and v is not None else float("nan")


#: dash patterns of the 3D viewer's paths (canvas setLineDash), so that paths of filters that agree
#: to millimetres, drawn on top of each other, stay visible; the odometry keeps its own dashes
_VIEWER_DASH = {"ekf": [], "ukf": [9, 4], "ckf": [3, 3], "rspkf": [12, 3, 3, 3]}


def is_single_run(folder: Path) -> bool:
    """Whether ``folder`` is one run's folder (``run.json`` in it, no ``comparison.json``)."""
    return (folder / "run.json").is_file() and not (folder / "comparison.json").exists()


def run_folders(folder: Path) -> dict[str, Path]:
    """Filter name → its run folder: the folder itself for a single run, else ``folder/<filter>``
    for each filter of ``comparison.json``, in the order EKF, UKF, CKF, RSPKF."""
    if is_single_run(folder):
        return {str(_load_json(folder / "run.json").get("filter", "filter")): folder}
    return {name: folder / name for name in _filters(folder)}


def scene_from_folder(folder: Path, map_filter: str | None = None, max_planes: int = 2000) -> dict:
    """The 3D viewer's scene: planes of ``map_filter``'s map and every path of the run folder(s)."""
    runs = run_folders(folder)
    filters = list(runs)
    if map_filter is None:
        map_filter = "rspkf" if "rspkf" in filters else filters[0]
    planes = []
    mp = runs[map_filter] / "map.json"
    if mp.exists():
        for row in _load_json(mp).get("planes", [])[:max_planes]:
            hull = row.get("hull")
            if hull and len(hull) >= 3:
                planes.append({"id": str(row.get("id", "")), "normal": np.round(row["normal"], 4).tolist(),
                               "polygon": np.round(np.asarray(hull, dtype=float), 3).tolist()})
    trajectories = []
    first = runs[filters[0]]
    truth = _positions(first / "groundtruth.tum")
    if truth is not None:
        trajectories.append({"name": "ground truth", "color": color_for("truth"), "points": truth,
                             "dashed": False})
    odo = _positions(first / "odometry.tum")
    if odo is not None:
        trajectories.append({"name": "odometry only", "color": color_for("odometry"), "points": odo,
                             "dashed": True})
    for i, name in enumerate(filters):
        pts = _positions(runs[name] / "trajectory.tum")
        if pts is not None:
            trajectories.append({"name": name.upper(), "color": color_for(name, i), "points": pts,
                                 "dashed": False, "dash": _VIEWER_DASH.get(name, [2 + i, 2])})
    return {"planes": planes, "trajectories": trajectories, "map_filter": map_filter}


def _filters(folder: Path) -> list[str]:
    comp = _load_json(folder / "comparison.json")
    names = [str(r["filter"]) for r in comp.get("rows", []) if (folder / str(r["filter"])).is_dir()]
    if not names:
        raise InputError(folder / "comparison.json", "lists no filter with a run folder")
    return sorted(names, key=lambda n: (FILTER_ORDER.index(n) if n in FILTER_ORDER else 99, n))


def _comparison_rows(folder: Path) -> tuple[dict[str, dict], str]:
    """Summary row per filter (``comparison.json``, or a single run's ``run.json`` summary) and the
    dataset's name."""
    if is_single_run(folder):
        run = _load_json(folder / "run.json")
        name = str(run.get("filter", "filter"))
        return {name: run.get("summary", {}) | {"filter": name}}, str(run.get("dataset", "")) or folder.name
    comp = _load_json(folder / "comparison.json")
    return ({str(r["filter"]): r for r in comp.get("rows", [])},
            str(comp.get("dataset", "")) or folder.name)


def planar_report(folder: str | Path, *, title: str | None = None,
                  extra_settings: dict | None = None, notes: list[str] | None = None) -> Report:
    """Build the report of a run or comparison folder (see the module docstring)."""
    folder = Path(folder)
    single = is_single_run(folder)
    rows_by_name, dataset = _comparison_rows(folder)
    runs = run_folders(folder)
    filters = list(runs)
    if title is None:
        title = (f"sigmaslam: planar SLAM with {filters[0].upper()}" if single
                 else "sigmaslam: planar SLAM with four Gaussian filters")
    table: list[TableRow] = []
    for name in filters:
        r = rows_by_name[name]
        table.append(TableRow(
            name=name.upper(),
            mean_position=_f(r.get("position_mean_m")),
            max_position=_f(r.get("position_max_m")),
            rmse_position=_f(r.get("position_rmse_m")),
            mean_rotation_deg=_f(r.get("rotation_mean_deg")),
            max_rotation_deg=_f(r.get("rotation_max_deg")),
            runtime_ms=_f(r.get("filter_ms_per_scan")),
            nees=_f(r.get("nees_mean")),
            paper_max_position=PAPER_MAX_POSITION_M.get(name),
        ))
    first = rows_by_name[filters[0]]
    baseline = None
    if "odometry_position_max_m" in first:
        odo_rot = _odometry_rotation(runs[filters[0]] / "metrics.json")
        table.append(TableRow(name="odometry only", mean_position=_f(first.get("odometry_position_mean_m")),
                              max_position=_f(first.get("odometry_position_max_m")),
                              rmse_position=odo_rot.get("rmse_position", float("nan")),
                              mean_rotation_deg=odo_rot.get("mean_deg", float("nan")),
                              max_rotation_deg=odo_rot.get("max_deg", float("nan")),
                              note="baseline"))
        baseline = "odometry only"
    per_filter = {name.upper(): _load_json(runs[name] / "run.json").get("settings", {}) for name in filters}
    settings: dict = {"dataset": dataset, "filters": ", ".join(filters), "scans": first.get("n_scans"),
                      **(extra_settings or {})}
    report = Report(title=title, subtitle=f"Dataset: {dataset}", rows=table, settings=settings,
                    baseline=baseline, settings_by_filter=per_filter)
    report.paragraphs.append(
        "Errors are the position error norm ‖p̂ − p‖ and the rotation error norm ∠(R̂ᵀR) per scan against "
        "ground truth, without alignment (the estimate starts at the first pose and stays in the "
        "dataset's world frame). Filter time per scan excludes plane extraction. NEES is the time "
        "average of the 6-DoF pose NEES (6 for a consistent filter). The paper's column is its maximum "
        "position error on the real Hannover campus data (468 scans), not on this dataset.")
    report.verdicts += _verdicts(rows_by_name, filters)
    report.verdicts += _ties(table[:len(filters)])
    report.paragraphs += list(notes or [])
    for name, caption in _FIGURES:
        p = folder / name
        if p.exists():
            if not single and name != "fig3_odometry_error.png":
                caption += (" Lower panel: each filter's error minus the baseline filter's, in millimetres "
                            "(millidegrees), so filters that agree to millimetres can be told apart.")
            report.figures.append(Figure(caption, p.read_bytes()))
    map_filter = "rspkf" if "rspkf" in filters else filters[0]
    fig5 = runs[map_filter] / "fig5_map.png"
    if fig5.exists():
        caption = (f"Planar map and paths of {map_filter.upper()}: estimated path with 2σ position "
                   "ellipses, ground truth and odometry (the paper's Fig. 5).")
        report.figures.insert(0, Figure(caption, fig5.read_bytes()))
    report.scene = scene_from_folder(folder, map_filter)
    table_ref = reference_table(runs)
    if table_ref is not None:
        report.tables.append(table_ref)
    return report


def _ties(rows: list[TableRow]) -> list[str]:
    """Ties stated as ties: the filters whose errors agree to the table's three significant digits
    (the table then highlights none of them as best)."""
    out = []
    if len(rows) < 2:
        return out
    for attr, label, unit in (("max_position", "maximum position error", "m"),
                              ("mean_position", "mean position error", "m")):
        shown = [_num(getattr(r, attr)) for r in rows]
        if shown[0] != "–" and len(set(shown)) == 1:
            names = ", ".join(r.name for r in rows)
            out.append(f"Tie: {names} have the same {label} to three significant digits ({shown[0]} {unit}); "
                       "the figures' lower panels show the differences to the baseline filter.")
    return out


def _pair(stats: dict | None, scale: float = 1.0) -> str:
    if not stats:
        return "–"
    return f"{scale * _f(stats.get('mean')):.3f} / {scale * _f(stats.get('max')):.3f}"


def reference_table(runs: dict[str, Path] | Path, filters: list[str] | None = None) -> TextTable | None:
    """Each filter next to the batch smoothing reference (``sigmaslam reference``) of its own run
    (``runs``: filter → run folder, or a comparison folder with the ``filters`` in it): errors, the
    ratio filter / reference and the time per step; ``None`` when no run has one."""
    if not isinstance(runs, dict):
        runs = {name: Path(runs) / name for name in filters or []}
    rows = []
    for name, run_dir in runs.items():
        metrics = run_dir / "metrics.json"
        ref = _load_json(metrics).get("reference") if metrics.exists() else None
        if not ref:
            continue
        own = ref.get("filter_association", {})
        batch = own.get("batch", {})
        ratio = own.get("ratio_filter_to_batch", {})
        true = ref.get("true_association", {}).get("batch", {})
        isam = own.get("isam2", {})
        fe = ref.get("filter_errors", {})
        rows.append([
            name.upper(),
            _pair(fe.get("position_error")),
            _pair(batch.get("position_error")),
            f"{_f(ratio.get('position_mean')):.2f} / {_f(ratio.get('position_max')):.2f}",
            _pair(true.get("position_error")),
            f"{_f(fe.get('rotation_error', {}).get('mean_deg')):.2f} / "
            f"{_f(batch.get('rotation_error', {}).get('mean_deg')):.2f}",
            f"{_f(ref.get('filter_ms_per_scan')):.1f}",
            f"{_f(batch.get('ms_per_step')):.2f}",
            f"{_f(isam.get('ms_per_step')):.2f}" if isam else "–",
        ])
    if not rows:
        return None
    return TextTable(
        title="How close to the optimum: the batch smoothing reference (GTSAM)",
        header=["filter", "filter mean / max position error [m]",
                "reference (filter's association) mean / max [m]", "ratio filter / reference (mean / max)",
                "reference (true association) mean / max [m]", "mean rotation error filter / reference [°]",
                "filter ms/scan", "batch LM ms/scan", "iSAM2 ms/scan"],
        rows=rows,
        caption="The reference solves the same problem (same odometry, plane measurements and noise models) "
                "as one nonlinear least-squares smoothing problem with Levenberg-Marquardt, started from the "
                "filter's estimate; with the filter's own association decisions, and with the true "
                "association from the synthetic world (telling association mistakes from filter "
                "approximation). A smoother uses future data: ratios near 1 mean the filter is close to what "
                "the data allows. See docs/reference.md.",
    )


def _odometry_rotation(metrics_path: Path) -> dict:
    if not metrics_path.exists():
        return {}
    m = _load_json(metrics_path)
    rot = m.get("odometry_rotation_error", {})
    pos = m.get("odometry_position_error", {})
    out = {"rmse_position": _f(pos.get("rmse"))}
    if "mean" in rot:
        out["mean_deg"] = math.degrees(_f(rot["mean"]))
        out["max_deg"] = math.degrees(_f(rot["max"]))
    return out


def _verdicts(rows: dict[str, dict], filters: list[str]) -> list[str]:
    """Plain statements: does RSPKF have a lower max / mean position error than UKF and CKF here?"""
    out = []
    if "rspkf" not in rows:
        return out
    r = rows["rspkf"]
    for other in ("ukf", "ckf"):
        if other not in rows or "position_max_m" not in r or "position_max_m" not in rows[other]:
            continue
        o = rows[other]
        for key, label in (("position_max_m", "maximum"), ("position_mean_m", "mean")):
            a, b = _f(r.get(key)), _f(o.get(key))
            if not (math.isfinite(a) and math.isfinite(b)):
                continue
            rel = (a - b) / b if b else float("nan")
            word = "about equal" if abs(rel) < 0.005 else ("lower" if a < b else "higher")
            pct = f"{100 * rel:+.1f}%" if abs(rel) >= 0.0005 else "±0.0%"
            out.append(f"RSPKF {label} position error {a:.3f} m vs {other.upper()} {b:.3f} m: {word} "
                       f"({pct}) on this run (one dataset, one seed).")
    return out
