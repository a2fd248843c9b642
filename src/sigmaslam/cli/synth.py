"""``sigmaslam synth``: write the synthetic Hannover-like campus as a uos folder."""

from __future__ import annotations

import time
from pathlib import Path

import click


@click.command()
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder to write (replaced atomically if it exists).")
@click.option("--scans", default=468, show_default=True, type=click.IntRange(min=1),
              help="Number of scans (fewer than 468: the beginning of the default loop).")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="Seed of the range noise, odometry errors and attitude vibration.")
@click.option("--world-seed", default=0, show_default=True, type=click.IntRange(min=0),
              help="Seed of the clutter layout.")
@click.option("--workers", default=None, type=click.IntRange(min=1),
              help="Processes for the ray casting (default: up to 2).")
@click.option("--labels", is_flag=True, help="Also write scanNNN.labels.npy (hit label per ray).")
def synth(out: Path, scans: int, seed: int, world_seed: int, workers: int | None, labels: bool) -> None:
    """Generate the synthetic campus: scanNNN.3d/.pose, groundtruth.txt, world.json."""
    import numpy as np

    from ..datasets.campus import generate_campus
    from ..datasets.trajectory import read_tum
    from .run import _progress_bar

    start = time.perf_counter()
    bar, progress = _progress_bar()
    with bar:
        path = generate_campus(out, scans, seed, world_seed=world_seed, workers=workers, labels=labels,
                               progress=progress)
    _, truth = read_tum(path / "groundtruth.txt")
    _, odo = read_tum(path / "odometry.txt")
    drift = np.linalg.norm(truth[:, :3, 3] - odo[:, :3, 3], axis=1)
    click.echo(f"wrote {scans} scans to {path} in {time.perf_counter() - start:.1f} s; "
               f"odometry-only error: max {drift.max():.2f} m, final {drift[-1]:.2f} m")
