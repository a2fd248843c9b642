"""``sigmaslam synth``: write a synthetic world (campus, urban canyon, indoor hall) as a uos folder."""

from __future__ import annotations

import time
from pathlib import Path

import click

WORLD_CHOICES = ["campus", "urban", "hall"]


@click.command()
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder to write (replaced atomically if it exists).")
@click.option("--world", "world", type=click.Choice(WORLD_CHOICES), default="campus", show_default=True,
              help="campus: Hannover-like campus, rotating 2D laser; urban: urban canyon, 16-ring lidar; "
                   "hall: indoor hall and corridor, depth camera.")
@click.option("--scans", default=None, type=click.IntRange(min=1),
              help="Number of scans (default: the whole route; campus 468). Fewer: the beginning of it.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="Seed of the sensor noise, odometry errors and attitude vibration.")
@click.option("--world-seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="Seed of the clutter layout.")
@click.option("--workers", default=None, type=click.IntRange(min=1),
              help="Processes for the ray casting (default: up to 2).")
@click.option("--labels", is_flag=True, help="Also write scanNNN.labels.npy (hit label per ray).")
def synth(out: Path, world: str, scans: int | None, seed: int, world_seed: int, workers: int | None,
          labels: bool) -> None:
    """Generate a synthetic world: scanNNN.3d/.pose, groundtruth.txt, world.json.

    \b
    Example:
      sigmaslam synth --world urban --scans 60 --out urban
    """
    import numpy as np

    from ..datasets.trajectory import read_tum
    from ..datasets.worlds import generate_world
    from .run import _progress_bar

    start = time.perf_counter()
    bar, progress = _progress_bar()
    with bar:
        path = generate_world(world, out, scans, seed, world_seed=world_seed, workers=workers, labels=labels,
                              progress=progress)
    _, truth = read_tum(path / "groundtruth.txt")
    _, odo = read_tum(path / "odometry.txt")
    drift = np.linalg.norm(truth[:, :3, 3] - odo[:, :3, 3], axis=1)
    click.echo(f"wrote {len(truth)} scans to {path} in {time.perf_counter() - start:.1f} s; "
               f"odometry-only error: max {drift.max():.2f} m, final {drift[-1]:.2f} m")
