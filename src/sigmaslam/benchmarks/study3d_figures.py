"""The figures of ``sigmaslam study3d``: the paired difference RSPKF − UKF over the regime grid, and
the paper's Figs 6-7 (position and rotation error against the scan) as bands over the seeds.

Written into ``OUT/figures``: ``paired_rspkf_ukf.png`` (per regime d̄ with its 95 % interval, of the
time-averaged and of the max position error and of the time-averaged rotation error) and
``bands_REGIME.png`` (one row per world: per filter the median over the seeds of the error at scan
k and its 5-95 % band; the per-scan errors are read from each run's ``metrics.json``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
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


def paired_figure(summary: Sequence[dict], path: Path, other: str = "ukf") -> Path | None:
    """``path``: RSPKF − ``other`` per regime with its 95 % interval, one panel per metric of
    :data:`PANELS`."""
    names = [s["regime"] for s in summary]
    fig = Figure(figsize=(4.2 * len(PANELS), 3.6))
    axes = fig.subplots(1, len(PANELS), squeeze=False)
    drawn = False
    for ax, (key, label) in zip(axes[0], PANELS):
        x, mean, lo, hi = [], [], [], []
        for i, s in enumerate(summary):
            p = next((p for p in s["paired"][key] if p["name_b"] == other), None)
            if p is None or p["ci"][0] is None or not np.isfinite(p["ci"][0]):
                continue
            x.append(i)
            mean.append(p["mean"])
            lo.append(p["mean"] - p["ci"][0])
            hi.append(p["ci"][1] - p["mean"])
        if x:
            drawn = True
            ax.errorbar(x, mean, yerr=[lo, hi], fmt="o", color=COLORS["rspkf"], capsize=3)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=8)
        ax.set_title(f"RSPKF − {other.upper()}: {label}", fontsize=9)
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


def draw_figures(out: Path, grid: StudyGrid, rows: Sequence[dict], summary: Sequence[dict]) -> list[Path]:
    """All figures of the study into ``out/figures``; the paths written."""
    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    written = [paired_figure(summary, folder / "paired_rspkf_ukf.png")] if "ukf" in grid.filters else []
    written += [bands_figure(out, grid, rows, r, folder / f"bands_{r}.png") for r in grid.regimes]
    return [p for p in written if p is not None]
