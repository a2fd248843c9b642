"""The report of any sigmaslam result folder: which kind it is, and the pages of ``slam2d`` and ``sim2d``.

:func:`folder_kind` tells the four kinds apart by the files each writer leaves:

* ``comparison`` — ``comparison.json`` (``sigmaslam run --filters``, :mod:`.planar`);
* ``run`` — ``run.json`` (one ``sigmaslam run``, :mod:`.planar`);
* ``slam2d`` — ``settings.json`` and ``health.json`` (``sigmaslam slam2d``,
  :func:`sigmaslam.pipeline.slam2d_outputs.write_slam2d_outputs`);
* ``sim2d`` — ``summary.json`` with ``paired`` differences (``sigmaslam sim2d``,
  :func:`sigmaslam.sim.study.write_study`);
* ``study3d`` — ``results.json`` whose ``benchmark`` is ``study3d`` (``sigmaslam study3d``,
  :mod:`sigmaslam.benchmarks.study3d`).

:func:`folder_report` builds the :class:`~.html.Report` of any of them. The Monte Carlo page shows
per filter the run-averaged errors and NEES, then every paired difference d̄ = mean_i(ē_i(a) − ē_i(b))
of the time-averaged position error with its Student-t confidence interval (runs paired by their
common random numbers), and the summary's verdict on the paper's claim. The planar study's page
shows the same per regime: the paired differences RSPKF − each filter with their intervals, the
verdicts, the per-filter errors, NEES and repairs, and its figures.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import InputError
from .html import Figure, Report, TableRow, TextTable
from .planar import planar_report

__all__ = ["FOLDER_KINDS", "folder_kind", "folder_report", "sim2d_report", "slam2d_report", "study3d_report"]

FOLDER_KINDS = ("comparison", "run", "slam2d", "sim2d", "study3d")


def _load(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "missing (not a sigmaslam result folder?)") from None
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON: {exc.msg}", line=exc.lineno) from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a JSON object")
    return data


def _f(v) -> float:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else float("nan")


def folder_kind(folder: str | Path) -> str:
    """``"comparison"``, ``"run"``, ``"slam2d"``, ``"sim2d"`` or ``"study3d"`` (module docstring); raises
    :class:`~sigmaslam.errors.InputError` naming what is missing for any other folder."""
    folder = Path(folder)
    if (folder / "comparison.json").exists():
        return "comparison"
    if (folder / "run.json").exists():
        return "run"
    if (folder / "summary.json").exists():
        return "sim2d"
    if (folder / "settings.json").exists() and (folder / "trajectory.tum").exists():
        return "slam2d"
    if (folder / "results.json").exists() and _load(folder / "results.json").get("benchmark") == "study3d":
        return "study3d"
    raise InputError(folder, "not a sigmaslam result folder: no comparison.json (run --filters), run.json "
                             "(run), summary.json (sim2d), settings.json (slam2d) or a study3d results.json "
                             "in it")


def folder_report(folder: str | Path, title: str | None = None) -> Report:
    """The report of the result folder ``folder`` of any kind (:func:`folder_kind`)."""
    folder = Path(folder)
    kind = folder_kind(folder)
    if kind in ("comparison", "run"):
        return planar_report(folder, title=title)
    if kind == "sim2d":
        return sim2d_report(folder, title=title)
    if kind == "study3d":
        return study3d_report(folder, title=title)
    return slam2d_report(folder, title=title)


def _figures(folder: Path, names: list[tuple[str, str]]) -> list[Figure]:
    return [Figure(caption, (folder / name).read_bytes()) for name, caption in names
            if (folder / name).is_file()]


# --------------------------------------------------------------------------- slam2d

_SLAM2D_FIGURES = [
    ("figures/map.png", "Map and path: estimated landmarks with 2σ ellipses, the estimated path and the "
                        "truth when the log has it."),
    ("figures/position_error.png", "Position error norm over time against the log's TRUTH poses."),
    ("figures/heading_error.png", "Heading error over time."),
    ("figures/nees.png", "Vehicle pose NEES (3 dof) with its 95% χ² band."),
]


def slam2d_report(folder: str | Path, title: str | None = None) -> Report:
    """The page of a ``sigmaslam slam2d`` folder: errors against the truth (ATE, final, max, NEES),
    the run's health (covariance repairs, the NIS divergence check), figures and settings."""
    folder = Path(folder)
    settings = _load(folder / "settings.json")
    name = str(settings.get("filter", "filter"))
    metrics = _load(folder / "metrics.json") if (folder / "metrics.json").exists() else None
    health = _load(folder / "health.json") if (folder / "health.json").exists() else {}
    log = str(settings.get("log", "")) or folder.name
    report = Report(title=title or f"sigmaslam: 2D SLAM with {name.upper()}", subtitle=f"Log: {log}")
    if metrics is not None:
        pe, he = metrics.get("position_error", {}), metrics.get("heading_error", {})
        nees = metrics.get("nees", {})
        band = [*(nees.get("band") or []), math.nan, math.nan]
        report.rows.append(TableRow(
            name=name.upper(), mean_position=_f(pe.get("mean")), max_position=_f(pe.get("max")),
            rmse_position=_f(metrics.get("ate_rmse")), mean_rotation_deg=math.degrees(_f(he.get("mean"))),
            max_rotation_deg=math.degrees(_f(he.get("max"))),
            runtime_ms=1e3 * _f(settings.get("runtime_s")) / max(1, int(_f(settings.get("n_steps")) or 1)),
            nees=_f(nees.get("time_average"))))
        report.columns = {"rmse_position": "ATE RMSE [m]", "mean_rotation": "mean heading error [°]",
                          "max_rotation": "max heading error [°]", "runtime_ms": "filter time per step [ms]",
                          "nees": "NEES (3 dof)"}
        report.paragraphs.append(
            f"Position error ‖p̂ − p‖ and heading error |φ̂ − φ| at the log's TRUTH time stamps; RMSE is the "
            f"absolute trajectory error. NEES: time average of the 3-dof vehicle NEES, "
            f"{100 * _f(nees.get('fraction_inside')):.0f}% of the steps inside its 95% band "
            f"[{_f(band[0]):.2f}, {_f(band[1]):.2f}]."
            f" Final position error {_f(metrics.get('final_position_error')):.3f} m.")
    else:
        report.paragraphs.append("The log has no TRUTH records: no errors to show (see the map).")
    cons, cov = health.get("consistency", {}), health.get("covariance_health", {})
    if cons:
        frac = cons.get("fraction_outside")
        line = (f"NIS above its 95% bound at {'–' if frac is None else f'{100 * _f(frac):.0f}%'} of the "
                f"{cons.get('n_steps_with_update', '?')} time stamps with updates")
        steps = cons.get("diverged_steps") or []
        diverged = cons.get("diverged") and steps
        line += (f"; DIVERGING (NIS persistently too large) from t = {_f(steps[0]):g} s" if diverged
                 else "; no divergence flagged")
        report.verdicts.append(line + f"; {cov.get('repairs', 0)} covariance repairs in "
                                      f"{cov.get('checks', 0)} checks.")
    report.figures += _figures(folder, _SLAM2D_FIGURES)
    report.settings = {k: v for k, v in settings.items() if k != "software"}
    return report


# --------------------------------------------------------------------------- sim2d

_SIM2D_FIGURES = [
    ("fig1_position_error.png", "Average position error norm over the Monte Carlo runs (band: 10-90% of "
                                "the runs; the PCRB when computed) — the paper's Fig. 1."),
    ("fig4_paired_difference.png", "Per-step paired difference of the position error to the reference "
                                   "filter, averaged over the runs, with its ≈95% confidence band: a band "
                                   "that contains 0 is no evidence of a difference."),
    ("fig2_map_paths.png", "Feature map and estimated paths of run 0 — the paper's Fig. 2."),
    ("fig3_nees.png", "Vehicle NEES averaged over the runs with its 95% χ² band."),
]


def _ci_words(lo: float, hi: float) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "too few runs for an interval"
    if hi < 0:
        return "lower (the interval excludes 0)"
    if lo > 0:
        return "higher (the interval excludes 0)"
    return "no significant difference (the interval contains 0)"


def sim2d_report(folder: str | Path, title: str | None = None) -> Report:
    """The page of a ``sigmaslam sim2d`` folder: per filter the run-averaged errors, NEES and time;
    the paired differences with their confidence intervals; the verdict; figures and settings."""
    folder = Path(folder)
    summary = _load(folder / "summary.json")
    filters = summary.get("filters")
    if not isinstance(filters, dict) or not filters:
        raise InputError(folder / "summary.json", "has no 'filters' entry (not a sim2d summary?)")
    st = summary.get("settings", {})
    runs = st.get("runs", "?")
    map_name = st.get("map", {}).get("name", "?")
    report = Report(title=title or "sigmaslam: 2D SLAM Monte Carlo study (the paper's §4.1)",
                    subtitle=f"{runs} runs, seed {st.get('seed', '?')}, {st.get('mode', '?')} mode, "
                             f"{st.get('association', '?')} association, map {map_name}")
    for name, e in filters.items():
        pe, he, ne = e.get("position_error", {}), e.get("heading_error_deg", {}), e.get("nees", {})
        report.rows.append(TableRow(
            name=name.upper(), mean_position=_f(pe.get("curve_mean")), max_position=_f(pe.get("curve_max")),
            mean_rotation_deg=_f(he.get("curve_mean")), max_rotation_deg=_f(he.get("curve_max")),
            runtime_ms=1e3 * _f(e.get("seconds_per_run_step")), nees=_f(ne.get("time_average")),
            note=f"{100 * _f(ne.get('fraction_inside_95')):.0f}% of steps in the NEES band"))
    report.columns = {"mean_position": "mean of ē(k) [m]", "max_position": "max of ē(k) [m]",
                      "rmse_position": "", "mean_rotation": "mean heading error [°]",
                      "max_rotation": "max heading error [°]", "runtime_ms": "time per run step [ms]",
                      "nees": "NEES (3 dof)"}
    report.paragraphs.append(
        f"Errors are of the run-averaged curve ē(k) = mean over the {runs} runs of the error at step k: "
        "its mean and maximum over time (the paper's Fig. 1). Every filter saw the same simulated noise in "
        "run i (common random numbers), so the paired differences below have much tighter intervals than "
        "the separate means.")
    rows = []
    confidence = _f(summary.get("confidence"))
    pct = f"{100 * confidence:.0f}%" if math.isfinite(confidence) else "95%"
    for p in summary.get("paired", []):
        lo, hi = (_f(v) for v in (p.get("ci") or [math.nan, math.nan])[:2])
        a, b = str(p.get("name_a", "?")).upper(), str(p.get("name_b", "?")).upper()
        rows.append([f"{a} − {b}", f"{_f(p.get('mean')):+.4g}", f"{lo:+.4g} … {hi:+.4g}",
                     f"{_f(p.get('std')):.3g}", str(p.get("n", "?")),
                     f"{100 * _f(p.get('a_better_fraction')):.0f}%", f"{a} {_ci_words(lo, hi)}"])
    if rows:
        report.tables.append(TextTable(
            title="Paired differences (Monte Carlo, common random numbers)",
            header=["pair a − b", "mean difference [m]", f"{pct} CI [m]", "std of the differences [m]",
                    "runs", "runs where a is lower", "verdict on a"],
            rows=rows,
            caption="d_i = ē_i(a) − ē_i(b), the difference of the time-averaged position error norm of "
                    "run i; the interval is the Student-t interval of the mean of the d_i over the runs."))
    if summary.get("verdict"):
        report.verdicts.append(str(summary["verdict"]))
    if "crlb" in summary:
        b = summary["crlb"].get("position_rmse_bound", {})
        ratios = ", ".join(f"{n.upper()} {_f(e.get('crlb', {}).get('ratio_rms')):.2f}"
                           for n, e in filters.items())
        report.verdicts.append(f"PCRB: position RMSE bound {_f(b.get('time_rms')):.3f} m (time-RMS); "
                               f"filter RMSE / bound: {ratios}.")
    report.figures += _figures(folder, _SIM2D_FIGURES)
    report.settings = {k: v for k, v in st.items() if k not in ("map", "filters")}
    m = st.get("map", {})
    report.settings["map"] = {"name": m.get("name"), "landmarks": len(m.get("landmarks", [])),
                              "waypoints": len(m.get("waypoints", []))}
    report.settings["filters"] = ", ".join(filters)
    report.settings["steps"] = summary.get("steps")
    return report


# --------------------------------------------------------------------------- study3d


def _interval(p: dict) -> str:
    lo, hi = (_f(v) for v in (p.get("ci") or [math.nan, math.nan])[:2])
    return f"{_f(p.get('mean')):+.3g} [{lo:+.3g} … {hi:+.3g}]" if math.isfinite(lo) else \
        f"{_f(p.get('mean')):+.3g} (no interval)"


def study3d_report(folder: str | Path, title: str | None = None) -> Report:
    """The page of a ``sigmaslam study3d`` folder: per regime the paired differences RSPKF − each
    other filter (time-averaged and max position and rotation error) with their intervals and
    verdicts, the per-filter errors, NEES and covariance repairs, the finding and the figures."""
    folder = Path(folder)
    results = _load(folder / "results.json")
    summary = results.get("summary")
    if not isinstance(summary, list):
        raise InputError(folder / "results.json", "has no 'summary' list (not a study3d folder?)")
    grid = results.get("grid", {})
    seeds, worlds = grid.get("seeds") or [], grid.get("worlds") or []
    scans = grid.get("n_scans") or "all"
    report = Report(title=title or "sigmaslam: planar SLAM study of RSPKF against the other filters",
                    subtitle=f"{', '.join(worlds)} × {len(seeds)} seeds, {scans} scans, "
                             f"{len(summary)} regimes")
    report.paragraphs.append(
        "For one world × seed every filter and regime saw the same scans and extracted planes; a regime "
        "transforms the odometry, the planes or the settings. Each difference d̄ = mean over the world × "
        "seed pairs of (RSPKF − filter) comes with its 95% Student-t interval: an interval that contains 0 "
        "is no evidence of a difference.")
    metrics = [("position_error_mean", "time-avg pos. [m]"), ("position_error_max", "max pos. [m]"),
               ("rotation_error_mean_deg", "time-avg rot. [°]"), ("rotation_error_max_deg", "max rot. [°]")]
    rows, per = [], []
    for s in summary:
        paired = s.get("paired", {})
        first = paired.get(metrics[0][0], [])
        for i, p in enumerate(first):
            cells = [_interval((paired.get(k) or [{}] * len(first))[i]) for k, _ in metrics]
            rows.append([str(s.get("regime")), f"RSPKF − {str(p.get('name_b', '?')).upper()}", *cells,
                         str(p.get("n", "?"))])
        for name, e in (s.get("filters") or {}).items():
            per.append([str(s.get("regime")), name.upper(), str(e.get("runs", "?")),
                        *(f"{_f(e.get(k, {}).get('mean')):.3f}" for k in ("position_error_mean",
                                                                           "position_error_max")),
                        f"{_f(e.get('rotation_error_max_deg', {}).get('mean')):.2f}",
                        f"{_f(e.get('nees_time_average', {}).get('mean')):.2f}",
                        f"{100 * _f(e.get('nees_fraction_inside', {}).get('mean')):.0f}%",
                        f"{_f(e.get('covariance_repairs', {}).get('mean')):.1f}"])
        report.verdicts.append(f"{s.get('regime')}: {s.get('verdict', '')}")
    report.tables.append(TextTable(
        title="Paired differences per regime (d̄ and 95% interval)",
        header=["regime", "pair", *(label for _, label in metrics), "pairs"], rows=rows,
        caption="< 0: RSPKF lower. Per-run time averages and maxima over the scans, paired by world and "
                "seed."))
    report.tables.append(TextTable(
        title="Per filter (means over the runs)",
        header=["regime", "filter", "runs", "time-avg pos. [m]", "max pos. [m]", "max rot. [°]", "NEES avg",
                "NEES in band", "cov. repairs"], rows=per,
        caption="NEES: time average of the 6-dof vehicle NEES and the share of scans in its one-run 95% "
                "band."))
    by_world = results.get("by_world") if isinstance(results.get("by_world"), dict) else {}
    cells = []
    for world, entries in by_world.items():
        for s in entries if isinstance(entries, list) else []:
            paired = s.get("paired", {})
            ukf = [next((p for p in paired.get(k) or [] if p.get("name_b") == "ukf"), {})
                   for k in ("position_error_mean", "position_error_max")]
            if ukf[0].get("n"):
                cells.append([str(world), str(s.get("regime")), str(ukf[0]["n"]),
                              *(_interval(p) for p in ukf), "yes" if s.get("rspkf_better") else "no"])
    if cells:
        report.tables.append(TextTable(
            title="Per world: RSPKF − UKF (d̄ and 95% interval)",
            header=["world", "regime", "pairs", "time-avg pos. [m]", "max pos. [m]",
                    "RSPKF below UKF and CKF"],
            rows=cells, caption="Each world's seeds paired on their own: pooling over worlds can hide an "
                                "effect of one world."))
    if results.get("finding"):
        report.verdicts.insert(0, str(results["finding"]))
    figures = [("figures/paired_rspkf_ukf.png", "RSPKF − UKF per regime with its 95% paired interval; "
                "bottom row: the same in % of UKF's mean error, pooled and per world.")]
    figures += [(f"figures/bands_{s.get('regime')}.png",
                 f"{s.get('regime')}: position and rotation error against the scan, median over the seeds "
                 "and 5-95% band per filter (the paper's Figs 6-7).") for s in summary]
    report.figures += _figures(folder, figures)
    report.settings = {"worlds": ", ".join(worlds), "seeds": len(seeds), "scans": scans,
                       "filters": ", ".join(grid.get("filters") or []),
                       **{f"regime.{k}": v.get("description", "") if isinstance(v, dict) else v
                          for k, v in (results.get("regimes") or {}).items()}}
    return report
