"""The figures of ``sigmaslam study3d``: the paired difference RSPKF − UKF over the regime grid, and
the paper's Figs 6-7 (position and rotation error against the scan) as bands over the seeds.

Written into ``OUT/figures``: ``paired_rspkf_ukf.png`` (per regime d̄ with its 95 % interval, of the
time-averaged and of the max position error and of the time-averaged rotation error; pooled in the
metric's unit, and pooled and per world in % of UKF's mean error) and
``bands_REGIME.png`` (one row per world: per filter the median over the seeds of the error at scan
k and its 5-95 % band; the per-scan errors are read from each run's ``metrics.json``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

if TYPE_CHECKING:  # the study calls this module: no import of it at run time
    from .study3d import StudyGrid

COLORS = {"ekf": "tab:gray", "ukf": "tab:blue", "ckf": "tab:green", "rspkf": "tab:red"}
PANELS = (("position_error_mean", "time-averaged position error [m]"),
          ("position_error_max", "max position error [m]"),
          ("rotation_error_mean_deg", "time-averaged rotation error [deg]"))


WORLD_MARKERS = ("s", "^", "D", "v", "P", "X")


def _paired(summary: Sequence[dict], key: str, other: str, relative: bool) -> tuple[list, list, list, list]:
    """Per regime of ``summary``: x, d̄ and the two half-widths of its interval (in % of ``other``'s
    mean error when ``relative``)."""
    x, mean, lo, hi = [], [], [], []
    for i, s in enumerate(summary):
        p = next((p for p in s["paired"][key] if p["name_b"] == other), None)
        if p is None or p["ci"][0] is None or not np.isfinite(p["ci"][0]):
            continue
        scale = 1.0
        if relative:
            rel = p.get("relative")
            if rel is None or not np.isfinite(rel) or rel == 0.0 or p["mean"] == 0.0:
                continue
            scale = 100.0 * rel / p["mean"]  # 100 / (the other filter's mean error)
        x.append(i)
        mean.append(scale * p["mean"])
        lo.append(scale * (p["mean"] - p["ci"][0]))
        hi.append(scale * (p["ci"][1] - p["mean"]))
    return x, mean, lo, hi


def paired_figure(summary: Sequence[dict], path: Path, other: str = "ukf",
                  by_world: Mapping[str, Sequence[dict]] | None = None) -> Path | None:
    """``path``: RSPKF − ``other`` per regime with its 95 % interval, one panel per metric of
    :data:`PANELS`: the top row in the metric's unit, pooled over the worlds; the bottom row in %
    of ``other``'s mean error, pooled (circles) and per world of ``by_world`` (other markers), so
    that a difference of a few per cent stays visible beside one of metres."""
    names = [s["regime"] for s in summary]
    worlds = list(by_world or {})
    fig = Figure(figsize=(4.2 * len(PANELS), 6.8))
    axes = fig.subplots(2, len(PANELS), squeeze=False)
    drawn = False
    for col, (key, label) in enumerate(PANELS):
        top, bottom = axes[0][col], axes[1][col]
        x, mean, lo, hi = _paired(summary, key, other, relative=False)
        if x:
            drawn = True
            top.errorbar(x, mean, yerr=[lo, hi], fmt="o", color=COLORS["rspkf"], capsize=3)
        series = [("pooled", summary, "o", COLORS["rspkf"])]
        series += [(w, by_world[w], WORLD_MARKERS[k % len(WORLD_MARKERS)], f"C{k}")
                   for k, w in enumerate(worlds)]
        width = 0.6 / max(1, len(series))
        for k, (name, rows, marker, color) in enumerate(series):
            x, mean, lo, hi = _paired(rows, key, other, relative=True)
            if x:
                shift = (k - (len(series) - 1) / 2) * width
                bottom.errorbar(np.asarray(x) + shift, mean, yerr=[lo, hi], fmt=marker, color=color,
                                capsize=2, ms=4, label=name)
        for ax in (top, bottom):
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
        top.set_title(f"RSPKF − {other.upper()}: {label}", fontsize=9)
        bottom.set_title(f"the same, in % of {other.upper()}'s mean", fontsize=9)
        if col == 0 and len(series) > 1:
            bottom.legend(fontsize=7, loc="lower right")
    if not drawn:
        return None
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _curves(out: Path, rows: Sequence[dict], regime: str, world: str,
            filter_name: str) -> tuple[np.ndarray, np.ndarray]:
    runs = [r for r in rows if (r["regime"], r["world"], r["filter"]) == (regime, world, filter_name)]
    pos, rot = [], []
    for r in runs:
        metrics = json.loads((out / r["folder"] / "metrics.json").read_text(encoding="utf-8"))
        pos.append(metrics["position_error"]["per_scan"])
        rot.append(np.degrees(metrics["rotation_error"]["per_scan"]))
    n = min((len(p) for p in pos), default=0)
    return (np.array([p[:n] for p in pos], dtype=float), np.array([q[:n] for q in rot], dtype=float))


def bands_figure(out: Path, grid: StudyGrid, rows: Sequence[dict], regime: str, path: Path) -> Path | None:
    """``path``: the paper's Figs 6-7 for ``regime``: per world (rows) position and rotation error
    against the scan, per filter the median over the seeds and the 5-95 % band."""
    fig = Figure(figsize=(10, 3.2 * len(grid.worlds)))
    axes = fig.subplots(len(grid.worlds), 2, squeeze=False)
    drawn = False
    for row, world in zip(axes, grid.worlds):
        for f in grid.filters:
            pos, rot = _curves(out, rows, regime, world, f)
            for ax, curves in zip(row, (pos, rot)):
                if curves.size == 0:
                    continue
                drawn = True
                k = np.arange(curves.shape[1])
                lo, med, hi = np.percentile(curves, [5, 50, 95], axis=0)
                ax.plot(k, med, color=COLORS.get(f), lw=1.2, label=f.upper())
                ax.fill_between(k, lo, hi, color=COLORS.get(f), alpha=0.15, lw=0)
        row[0].set_ylabel(f"{world}\nposition error [m]")
        row[1].set_ylabel("rotation error [deg]")
        for ax in row:
            ax.set_xlabel("scan")
            ax.grid(alpha=0.3)
        row[0].legend(fontsize=8)
    if not drawn:
        return None
    fig.suptitle(f"{regime}: median over {len(grid.seeds)} seeds and 5-95 % band (paper Figs 6-7)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def draw_figures(out: Path, grid: StudyGrid, rows: Sequence[dict], summary: Sequence[dict],
                 by_world: Mapping[str, Sequence[dict]] | None = None) -> list[Path]:
    """All figures of the study into ``out/figures``; the paths written."""
    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    written = ([paired_figure(summary, folder / "paired_rspkf_ukf.png", by_world=by_world)]
               if "ukf" in grid.filters else [])
    written += [bands_figure(out, grid, rows, r, folder / f"bands_{r}.png") for r in grid.regimes]
    return [p for p in written if p is not None]
