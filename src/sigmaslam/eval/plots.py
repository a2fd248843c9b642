"""Shared figures: error norms over time, NEES with its χ² band, planar maps with paths.

Every function builds and returns a :class:`matplotlib.figure.Figure` without touching pyplot's
global state (safe in worker processes and without a display); the caller saves it with
:func:`save_figure` or embeds it with :func:`figure_to_png`. One colour per filter across all
figures (:data:`FILTER_COLORS`), so a reader can follow a filter from figure to figure.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from matplotlib.figure import Figure

# matplotlib is imported inside the functions that draw (about 0.65 s of CPU): the pipeline and the
# report import this module for its colours, and a run without figures never needs it

__all__ = [
    "FILTER_COLORS",
    "color_for",
    "figure_to_png",
    "line_style_for",
    "plot_error_over_time",
    "plot_nees",
    "plot_planar_map",
    "save_figure",
]

#: fixed colours: filters, the odometry-only baseline and the ground truth
FILTER_COLORS: dict[str, str] = {
    "ekf": "#1f77b4",
    "ukf": "#ff7f0e",
    "ckf": "#2ca02c",
    "rspkf": "#d62728",
    "odometry": "#7f7f7f",
    "truth": "#000000",
}
_EXTRA = ["#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf"]


def color_for(name: str, index: int = 0) -> str:
    """The colour of filter (or series) ``name``; unknown names cycle through spare colours."""
    return FILTER_COLORS.get(name.lower(), _EXTRA[index % len(_EXTRA)])


#: a dash pattern per filter, so lines that lie on top of each other (filters agreeing to
#: millimetres) stay distinguishable where the colours hide each other
LINE_STYLES: dict[str, object] = {
    "ekf": "-",
    "ukf": (0, (6, 2)),
    "ckf": (0, (2, 1.5)),
    "rspkf": (0, (7, 2, 1.5, 2)),
    "odometry": "--",
    "truth": "-",
}
_EXTRA_STYLES = [(0, (1, 1)), (0, (4, 1, 1, 1, 1, 1)), (0, (9, 3))]


def line_style_for(name: str, index: int = 0) -> object:
    """The matplotlib line style of filter (or series) ``name`` (see :data:`LINE_STYLES`)."""
    return LINE_STYLES.get(name.lower(), _EXTRA_STYLES[index % len(_EXTRA_STYLES)])


def new_figure(width: float, height: float, margins: tuple[float, float, float, float] | None = None,
               **subplots) -> Figure:
    """A :class:`~matplotlib.figure.Figure` of ``width`` × ``height`` inches with fixed margins.

    ``margins`` are ``(left, right, bottom, top)`` in inches (default: room for tick labels, axis
    labels and a title). Fixed margins replace matplotlib's layout engines, which draw every
    figure twice to measure its text (about 40 % of the figure time, measured in
    docs/benchmarks.md, "Fixed cost of a run"). ``subplots`` are passed to
    ``Figure.subplots_adjust`` (``wspace``, ``hspace``).
    """
    from matplotlib.figure import Figure

    left, right, bottom, top = margins or (0.75, 0.2, 0.5, 0.4)
    fig = Figure(figsize=(width, height))
    fig.subplots_adjust(left=left / width, right=1 - right / width, bottom=bottom / height,
                        top=1 - top / height, **subplots)
    return fig


def _figure(width: float = 7.0, height: float = 4.0) -> tuple[Figure, object]:
    fig = new_figure(width, height)
    return fig, fig.add_subplot(1, 1, 1)


def plot_error_over_time(
    series: Mapping[str, ArrayLike],
    x: ArrayLike | None = None,
    *,
    spread: Mapping[str, tuple[ArrayLike, ArrayLike]] | None = None,
    xlabel: str = "step",
    ylabel: str = "position error norm [m]",
    title: str = "",
    logy: bool = False,
) -> Figure:
    """One line per series (e.g. e_p(k) of each filter, the paper's Figs 1, 6, 7).

    ``series`` maps a name to a ``(T,)`` array, plotted over ``x`` (default 0..T−1); ``spread``
    optionally maps names to ``(lower, upper)`` arrays drawn as a translucent band (e.g. the 5-95%
    quantiles over Monte Carlo runs).
    """
    fig, ax = _figure()
    for i, (name, y) in enumerate(series.items()):
        y = np.asarray(y, dtype=float)
        xs = np.arange(y.size) if x is None else np.asarray(x, dtype=float)
        c = color_for(name, i)
        ax.plot(xs, y, ls=line_style_for(name, i), color=c, lw=1.4, label=name)
        if spread and name in spread:
            lo, hi = (np.asarray(a, dtype=float) for a in spread[name])
            ax.fill_between(xs, lo, hi, color=c, alpha=0.15, lw=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if logy:
        ax.set_yscale("log")
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend(loc="best", fontsize="small")
    return fig


def plot_nees(
    series: Mapping[str, ArrayLike],
    band: tuple[float, float],
    dof: int,
    x: ArrayLike | None = None,
    *,
    xlabel: str = "step",
    title: str = "",
) -> Figure:
    """NEES ε̄_k of each series with the two-sided χ² band [r₁, r₂] and the expected value dof."""
    fig, ax = _figure()
    for i, (name, y) in enumerate(series.items()):
        y = np.asarray(y, dtype=float)
        xs = np.arange(y.size) if x is None else np.asarray(x, dtype=float)
        ax.plot(xs, y, ls=line_style_for(name, i), color=color_for(name, i), lw=1.2, label=name)
    ax.axhspan(band[0], band[1], color="#999999", alpha=0.2, lw=0, label="95% χ² band")
    ax.axhline(dof, color="#555555", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"NEES (dof {dof})")
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="best", fontsize="small")
    return fig


def plot_planar_map(
    paths: Mapping[str, ArrayLike],
    *,
    true_landmarks: ArrayLike | None = None,
    estimated_landmarks: Mapping[str, ArrayLike] | None = None,
    landmark_covariances: Mapping[str, ArrayLike] | None = None,
    waypoints: ArrayLike | None = None,
    title: str = "",
) -> Figure:
    """Top view: paths ``(T, ≥2)`` (x, y used), true landmarks, estimated landmarks (the paper's Fig. 2).

    ``landmark_covariances`` maps a path name to ``(L, 2, 2)`` covariances of its estimated
    landmarks, drawn as 2σ ellipses.
    """
    fig, ax = _figure(7.0, 6.0)
    if waypoints is not None:
        w = np.asarray(waypoints, dtype=float)
        ax.plot(w[:, 0], w[:, 1], "o", ms=4, mfc="none", color="#bbbbbb", label="waypoints")
    if true_landmarks is not None:
        lm = np.asarray(true_landmarks, dtype=float).reshape(-1, 2)
        ax.plot(lm[:, 0], lm[:, 1], "*", ms=8, color="#444444", label="true landmarks")
    for i, (name, p) in enumerate(paths.items()):
        p = np.asarray(p, dtype=float)
        c = color_for(name, i)
        style = "--" if name.lower() in ("odometry", "truth") else "-"
        ax.plot(p[:, 0], p[:, 1], style, color=c, lw=1.3, label=name)
        if estimated_landmarks and name in estimated_landmarks:
            e = np.asarray(estimated_landmarks[name], dtype=float).reshape(-1, 2)
            ax.plot(e[:, 0], e[:, 1], "+", ms=7, color=c)
            if landmark_covariances and name in landmark_covariances:
                _ellipses(ax, e, np.asarray(landmark_covariances[name], dtype=float), c)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig


def _ellipses(ax, centres: np.ndarray, covs: np.ndarray, color: str, k: float = 2.0) -> None:
    """Draw k-σ ellipses of 2×2 covariances as one line collection (vectorized)."""
    from matplotlib.collections import LineCollection

    th = np.linspace(0.0, 2 * np.pi, 33)
    circle = np.stack([np.cos(th), np.sin(th)], axis=0)  # (2, 33)
    vals, vecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, -1, -2)))
    axes = vecs * (k * np.sqrt(np.clip(vals, 0.0, None)))[:, None, :]
    pts = centres[:, :, None] + axes @ circle  # (L, 2, 33)
    ax.add_collection(LineCollection(np.swapaxes(pts, 1, 2), colors=color, linewidths=0.6, alpha=0.6))


def figure_to_png(fig: Figure, dpi: int = 110) -> bytes:
    """PNG bytes of ``fig`` (for embedding in the HTML report)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> None:
    """Write ``fig`` to ``path`` (format from the suffix: .png, .pdf, .svg)."""
    fig.savefig(os.fspath(path), dpi=dpi)
