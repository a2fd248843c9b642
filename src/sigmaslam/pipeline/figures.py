"""Figures of planar SLAM runs: the paper's Fig. 3 (odometry error), Fig. 5 (map), Figs 6-7 (errors).

Each function returns a :class:`matplotlib.figure.Figure` (no pyplot state); colours per filter come
from :mod:`sigmaslam.eval.plots`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..eval.plots import color_for, line_style_for, new_figure, plot_error_over_time
from .metrics import error_norms, odometry_errors

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# matplotlib itself is imported by the functions that draw (eval.plots.new_figure and the
# collections below): importing this module for write_run costs nothing when no figure is drawn

Array = NDArray[np.float64]


def figure_odometry_error(odometry: Array, truth: Array, scans: Array | None = None) -> Figure:
    """Fig. 3: the per-scan odometry error ``u_odometry − u_true`` against ground truth.

    Left: translation errors (cm) and rotation errors (rad) per scan, with their means (the bias).
    Right: histograms of the same errors with a Gaussian of equal mean and variance, which shows
    the spread is not Gaussian (heavy tails, skew).
    """
    e = odometry_errors(odometry, truth)
    k = np.arange(1, len(e) + 1) if scans is None else np.asarray(scans)[1:]
    fig = new_figure(11, 6, (1.0, 0.2, 0.55, 0.4), wspace=0.3, hspace=0.35)
    axes = fig.subplots(2, 2, width_ratios=[2.2, 1])
    groups = [(e[:, :3] * 100.0, ["δx", "δy", "δz"], "translation error [cm]"),
              (e[:, 3:], ["δα", "δβ", "δγ"], "rotation error [rad]")]
    colours = ["#1f77b4", "#2ca02c", "#d62728"]
    for row, (vals, names, label) in enumerate(groups):
        ax, hx = axes[row]
        for j in range(3):
            mean = vals[:, j].mean()
            ax.plot(k, vals[:, j], lw=0.9, color=colours[j], label=f"{names[j]} (mean {mean:+.3g})")
            ax.axhline(vals[:, j].mean(), color=colours[j], lw=0.8, ls="--")
            hx.hist(vals[:, j], bins=40, density=True, histtype="step", color=colours[j])
            mu, sd = vals[:, j].mean(), vals[:, j].std() + 1e-12
            grid = np.linspace(vals[:, j].min(), vals[:, j].max(), 200)
            hx.plot(grid, np.exp(-0.5 * ((grid - mu) / sd) ** 2) / (sd * np.sqrt(2 * np.pi)),
                    color=colours[j], lw=0.7, ls=":")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", loc="upper right")
        hx.set_xlabel(label)
        hx.set_ylabel("density (dotted: Gaussian fit)")
        hx.grid(True, alpha=0.3)
    axes[1][0].set_xlabel("scan")
    axes[0][0].set_title("Odometry error per scan (relative motion) against ground truth")
    return fig


#: Fig. 3's four panels, histograms and legends cost about three times another figure (0.39 s of
#: CPU against 0.13-0.16 s, measured on a 5-scan campus run): the figure processes balance on it
figure_odometry_error.relative_cost = 3.0  # type: ignore[attr-defined]


@dataclass
class RunFigureData:
    """What the figures of one run need, picklable (a :class:`~sigmaslam.pipeline.run.RunResult`
    holds its association log in a temporary file): sent to the processes of a
    :class:`~sigmaslam.pipeline.figure_pool.FigurePool`. ``polygons`` are the landmarks' hulls
    (:func:`landmark_polygons`), computed once by the caller."""

    filter: str
    scans: Array
    poses: Array
    P_vehicle: Array
    odometry: Array
    ground_truth: Array | None
    landmarks: dict
    polygons: dict

    @classmethod
    def of(cls, result) -> RunFigureData:
        """The figure data of a run result."""
        if isinstance(result, cls):
            return result
        return cls(result.filter, np.asarray(result.scans), result.poses, result.P_vehicle, result.odometry,
                   result.ground_truth, dict(result.landmarks),
                   landmark_polygons(result.plane_map, result.landmarks))


FigureJob = tuple[Callable, tuple, str]


def run_figure_jobs(result) -> list[FigureJob]:
    """The figures of one run folder as ``(function, args, file name)``: Fig. 5 always, Figs 6, 7
    and 3 when the run has ground truth (Fig. 3 from three scans on)."""
    d = RunFigureData.of(result)
    jobs: list[FigureJob] = [(figure_map, (d, d.ground_truth, d.odometry), "fig5_map.png")]
    if d.ground_truth is not None:
        jobs += [(figure_errors, ([d], "position"), "fig6_position_error.png"),
                 (figure_errors, ([d], "rotation"), "fig7_rotation_error.png")]
        if len(d.scans) > 2:
            jobs.append((figure_odometry_error, (d.odometry, d.ground_truth, d.scans),
                         "fig3_odometry_error.png"))
    return jobs


def comparison_figure_jobs(results: list) -> list[FigureJob]:
    """The joint figures of a comparison folder (Figs 6, 7 with one line per filter and the
    difference panel, Fig. 3 of the shared odometry); none without ground truth."""
    if not results or results[0].ground_truth is None:
        return []
    ds = [RunFigureData(r.filter, np.asarray(r.scans), r.poses, r.P_vehicle, r.odometry, r.ground_truth,
                        {}, {}) for r in results]
    jobs: list[FigureJob] = [(figure_errors, (ds, "position"), "fig6_position_error.png"),
                             (figure_errors, (ds, "rotation"), "fig7_rotation_error.png")]
    if len(ds[0].scans) > 2:
        jobs.append((figure_odometry_error, (ds[0].odometry, ds[0].ground_truth, ds[0].scans),
                     "fig3_odometry_error.png"))
    return jobs


class PendingFigures:
    """Figures being drawn into a folder: by a pool's processes (started at once) or, without a
    pool, here when :meth:`wait` is called. :meth:`wait` returns when every file is written and
    raises the first drawing error."""

    def __init__(self, jobs: list[FigureJob], folder: Path, pool=None):
        self._jobs, self._folder, self._pool = jobs, Path(folder), pool
        self._batch = (pool.start([(fn, args, self._folder / name) for fn, args, name in jobs])
                       if pool is not None and jobs else None)

    def wait(self) -> None:
        if self._batch is not None:
            self._batch.wait()
            return
        from ..eval.plots import save_figure

        for fn, args, name in self._jobs:
            save_figure(fn(*args), self._folder / name)


def landmark_polygons(plane_map, landmarks: Mapping[int, tuple[Array, Array]]) -> dict[int, Array]:
    """Each landmark's hull as a polygon on its current plane, by id."""
    polys = {}
    for lid, (plane, _) in landmarks.items():
        if lid in plane_map.extents:
            poly = plane_map.polygon(lid, plane)
            if len(poly) >= 2:
                polys[lid] = poly
    return polys


def figure_map(
    result,
    truth: Array | None = None,
    odometry: Array | None = None,
    every: int = 10,
    k: float = 2.0,
) -> Figure:
    """Fig. 5: top view of the planar map (landmark hulls), estimated path with ``k``-σ position
    ellipses every ``every`` scans, the true path and the odometry-only path (``result``: a run
    result or its :class:`RunFigureData`).

    Roughly horizontal planes (ground) are filled lightly; vertical ones (walls) are drawn as their
    footprint outline.
    """
    from matplotlib.collections import LineCollection, PolyCollection

    fig = new_figure(8, 7, (0.8, 0.2, 0.55, 0.4))
    ax = fig.add_subplot(1, 1, 1)
    polys = (result.polygons if isinstance(result, RunFigureData)
             else landmark_polygons(result.plane_map, result.landmarks))
    vertical = {lid: abs(result.landmarks[lid][0][2]) for lid in polys}
    flat = [p[:, :2] for lid, p in polys.items() if vertical[lid] > 0.7]
    walls = [p[:, :2] for lid, p in polys.items() if vertical[lid] <= 0.7]
    if flat:
        ax.add_collection(PolyCollection(flat, facecolors="#dddddd", edgecolors="#bbbbbb", alpha=0.4,
                                         linewidths=0.5))
    if walls:
        ax.add_collection(LineCollection([np.vstack([w, w[:1]]) for w in walls], colors="#555555",
                                         linewidths=1.0))
    if odometry is not None:
        ax.plot(odometry[:, 0, 3], odometry[:, 1, 3], "--", color=color_for("odometry"), lw=1.0,
                label="odometry only")
    c = color_for(result.filter)
    p = result.poses[:, :3, 3]
    ax.plot(p[:, 0], p[:, 1], color=c, lw=1.8, label=f"{result.filter.upper()} estimate")
    if truth is not None:  # drawn over the estimate, thinner, so both stay visible where they agree
        ax.plot(truth[:, 0, 3], truth[:, 1, 3], color="#ff8c00", lw=0.9, label="ground truth", zorder=3)
    sel = np.arange(0, len(p), max(1, every))
    covs = result.P_vehicle[sel][:, :2, :2]
    th = np.linspace(0, 2 * np.pi, 33)
    circle = np.stack([np.cos(th), np.sin(th)])
    vals, vecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, -1, -2)))
    axes = vecs * (k * np.sqrt(np.clip(vals, 0, None)))[:, None, :]
    pts = p[sel, :2, None] + axes @ circle
    ax.add_collection(LineCollection(np.swapaxes(pts, 1, 2), colors=c, linewidths=0.7, alpha=0.8))
    ax.plot([], [], color=c, lw=0.7, label=f"{k:g}σ position ellipses")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Planar map ({len(result.landmarks)} planes) and paths")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="best")
    return fig


def baseline_filter(names: list[str]) -> str:
    """The filter the others are compared with in the difference panels: EKF (the linearization
    every sigma-point filter is meant to improve on) when it ran, else the first one."""
    return "ekf" if "ekf" in names else names[0]


def figure_errors(results: list, which: str = "position") -> Figure:
    """Figs 6-7: position (m) or rotation (deg) error norm over scans, one line per filter (each its
    colour and dash pattern), with the odometry-only baseline.

    With several filters a second panel shows each filter's error minus that of the baseline
    filter (:func:`baseline_filter`) in millimetres (millidegrees), so filters whose errors differ
    by millimetres — lines on top of each other in the first panel — can be told apart; a filter
    whose difference is zero at every scan is labelled "identical to …".
    """
    series: dict[str, Array] = {}
    truth = results[0].ground_truth
    for r in results:
        ep, er = error_norms(r.poses, r.ground_truth)
        series[r.filter] = ep if which == "position" else np.degrees(er)
    op, orot = error_norms(results[0].odometry, truth)
    label = "position error norm [m]" if which == "position" else "rotation error norm [deg]"
    title = f"{which.capitalize()} error norm over scans"
    x = np.asarray(results[0].scans, dtype=float)
    if len(results) < 2:
        series["odometry"] = op if which == "position" else np.degrees(orot)
        return plot_error_over_time(series, x=x, xlabel="scan", ylabel=label, title=title)
    fig = new_figure(7.0, 6.0, (0.8, 0.2, 0.5, 0.4), hspace=0.3)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=[1.4, 1])
    names = list(series)
    for i, (name, y) in enumerate(series.items()):
        top.plot(x, y, ls=line_style_for(name, i), color=color_for(name, i), lw=1.4, label=name.upper())
    top.plot(x, op if which == "position" else np.degrees(orot), ls=line_style_for("odometry"),
             color=color_for("odometry"), lw=1.0, label="odometry only")
    top.set_ylabel(label)
    top.set_title(title)
    top.grid(True, alpha=0.3)
    top.legend(loc="upper left", fontsize="small")
    base = baseline_filter(names)
    unit = "mm" if which == "position" else "mdeg"
    for i, name in enumerate(names):
        if name == base:
            continue
        d = 1e3 * (series[name] - series[base])
        tie = not np.any(np.abs(d) > 0)
        text = f"{name.upper()} (identical to {base.upper()})" if tie else (
            f"{name.upper()} (|Δ| ≤ {np.nanmax(np.abs(d)):.3g} {unit})")
        bottom.plot(x, d, ls=line_style_for(name, i), color=color_for(name, i), lw=1.2, label=text)
    bottom.axhline(0.0, color=color_for(base), lw=0.9, ls=line_style_for(base))
    bottom.set_ylabel(f"minus {base.upper()} [{unit}]")
    bottom.set_xlabel("scan")
    bottom.grid(True, alpha=0.3)
    bottom.legend(loc="upper left", fontsize="small")
    return fig
