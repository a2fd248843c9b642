"""``sigmaslam planes SCAN_OR_DATASET --out DIR``: extract the planes of one scan, as JSON and a figure.

For tuning the extractor on your own data: it writes ``planes.json`` (the planes in the sensor
frame, the parameters used, timing) and ``planes.png`` (the scan coloured by plane: a top view, a
side view and, for organized scans, the range image's grid).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import click
import numpy as np

from ..errors import InputError, ParameterError
from ..outputs import atomic_output_dir


def parse_params(pairs: tuple[str, ...]):
    """``ExtractionSettings`` from ``KEY=VALUE`` strings (values typed like the defaults; ``none``
    allowed)."""
    from ..features.extract import ExtractionSettings

    fields = {f.name: f for f in dataclasses.fields(ExtractionSettings)}
    defaults = ExtractionSettings()
    values: dict = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or key not in fields:
            raise ParameterError(f"--param {pair!r}: expected KEY=VALUE with KEY one of {', '.join(fields)}")
        default = getattr(defaults, key)
        try:
            if raw.strip().lower() == "none":
                values[key] = None
            elif isinstance(default, bool):
                values[key] = raw.strip().lower() in ("1", "true", "yes")
            elif isinstance(default, int):
                values[key] = int(raw)
            else:
                values[key] = float(raw)
        except ValueError as exc:
            raise ParameterError(f"--param {pair!r}: {raw!r} is not a number") from exc
    return ExtractionSettings(**values)


def plane_labels(n_points: int, planes) -> np.ndarray:
    """Per-point plane index (−1 for points in no plane)."""
    labels = np.full(n_points, -1, dtype=np.int64)
    for k, p in enumerate(planes):
        labels[p.point_indices] = k
    return labels


def draw_planes(scan, planes, path: Path, title: str) -> None:
    """The scan coloured by plane (grey: no plane): top view, side view, and the grid if organized."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = scan.points
    labels = plane_labels(len(pts), planes)
    cmap = plt.get_cmap("tab20")
    colours = np.where(labels[:, None] >= 0, cmap(np.maximum(labels, 0) % 20), (0.75, 0.75, 0.75, 1.0))
    organized = scan.grid_shape is not None
    fig, axes = plt.subplots(1, 3 if organized else 2, figsize=(16 if organized else 11, 5.2))
    order = np.argsort(labels >= 0, kind="stable")  # planes drawn on top of the rest
    sizes = np.where(labels[order] >= 0, 1.5, 0.4)
    lo, hi = (np.percentile(pts, [0.5, 99.5], axis=0) if len(pts) else (np.zeros(3), np.ones(3)))
    for ax, (i, j, name) in zip(axes, [(0, 1, "top view (x forward, y left)"), (0, 2, "side view (x, z)")]):
        ax.scatter(pts[order, i], pts[order, j], s=sizes, c=colours[order], linewidths=0)
        for k, p in enumerate(planes):
            h = np.vstack([p.hull, p.hull[:1]])
            ax.plot(h[:, i], h[:, j], lw=0.6, color=cmap(k % 20))
        pad = 0.05 * max(hi[i] - lo[i], hi[j] - lo[j], 1.0)
        ax.set_xlim(lo[i] - pad, hi[i] + pad)
        ax.set_ylim(lo[j] - pad, hi[j] + pad)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("m")
    if organized:
        rows, cols = scan.grid_shape
        image = np.full((rows * cols, 4), (1.0, 1.0, 1.0, 1.0))
        cells = np.flatnonzero(scan.valid) if scan.valid is not None else np.arange(rows * cols)
        image[cells] = colours
        axes[2].imshow(image.reshape(rows, cols, 4), aspect="auto", interpolation="nearest")
        axes[2].set_title(f"scanner grid {rows}×{cols} (white: no return)", fontsize=9)
        axes[2].set_xlabel("column")
        axes[2].set_ylabel("row (sweep)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@click.command()
@click.argument("source", metavar="SCAN_OR_DATASET", type=click.Path(exists=True, path_type=Path))
@click.option("--scan", "scan_index", type=int, default=0, show_default=True,
              help="Position of the scan in the dataset (0 = first).")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Result folder (planes.json, planes.png); replaced atomically.")
@click.option("--unorganized", is_flag=True, help="Ignore the scanner grid: use kd-tree neighbourhoods.")
@click.option("--param", "params", multiple=True, metavar="KEY=VALUE",
              help="Override an extractor parameter (see docs/planes.md), e.g. --param min_area=2.")
@click.option("--no-figure", is_flag=True, help="Write planes.json only.")
@click.option("--format", "dataset_format", default=None, metavar="NAME",
              help="Dataset format, a registered loader: points, uos, depth, kitti (docs/datasets.md); "
                   "default: detected from the content.")
def planes(source: Path, scan_index: int, out: Path, unorganized: bool, params: tuple[str, ...],
           no_figure: bool, dataset_format: str | None) -> None:
    """Extract the planes of one scan of SCAN_OR_DATASET (a scanNNN.3d file or a dataset folder).

    \b
    Example:
      sigmaslam planes campus --scan 10 --out results/planes-10
    """
    from ..features.extract import extract_planes
    from ..features.records import plane_to_record
    from .run import open_scans

    settings = parse_params(params)
    dataset = open_scans(source, dataset_format)
    if not -len(dataset) <= scan_index < len(dataset):
        raise InputError(source, f"--scan {scan_index} is out of range: the dataset has {len(dataset)} scans")
    scan = dataset[scan_index]
    grid = None if unorganized else scan.grid_shape
    start = time.perf_counter()
    found = extract_planes(scan.points, grid, None if grid is None else scan.valid, settings)
    elapsed = time.perf_counter() - start
    assigned = int(sum(p.n_points for p in found))
    result = {
        "source": str(scan.source or source),
        "scan": int(scan.index),
        "frame": "sensor (x forward, y left, z up, metres); planes n.x + d = 0, d > 0",
        "n_points": len(scan.points),
        "grid_shape": None if grid is None else list(grid),
        "extraction_seconds": elapsed,
        "assigned_fraction": assigned / max(len(scan.points), 1),
        "params": settings.to_dict(),
        "planes": [plane_to_record(p) for p in found],
    }
    with atomic_output_dir(out) as tmp:
        (tmp / "planes.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
        if not no_figure:
            title = (f"{Path(result['source']).name}: {len(found)} planes, "
                     f"{100 * result['assigned_fraction']:.0f}% of {len(scan.points)} points, "
                     f"{1e3 * elapsed:.0f} ms")
            draw_planes(scan, found, tmp / "planes.png", title)
    click.echo(f"{len(found)} planes in scan {scan.index} ({1e3 * elapsed:.0f} ms, "
               f"{100 * result['assigned_fraction']:.0f}% of points) -> {out}")
