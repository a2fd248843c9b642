"""The synthetic Hannover-like campus: the project's built-in default dataset, written as a uos folder.

:func:`generate_campus` lays out the world (:mod:`.campus_world`), drives the route
(:mod:`.campus_route`), scans at every stop with the rotating laser (:mod:`.laser`) and corrupts
the true relative motions with the odometry error model (:mod:`.odometry_errors`). It writes

- ``scanNNN.3d``: the scan in 3DTK's left-handed centimetre frame, in scanner order, the full
  sweeps × beams grid, "no return" rays at 3276.7 cm as the 3DTK scans have them (the reader's
  range limit drops them and keeps the grid mask);
- ``scanNNN.pose``: the odometry-only (dead-reckoned) pose estimate, as in the Hannover set;
- ``groundtruth.txt`` (TUM, timestamp = scan index) and ``odometry.txt`` (the ``.pose`` poses as
  TUM), in sigmaslam's right-handed metre world frame;
- ``world.json``: the true planes (id, kind, n, d with ``nᵀx + d = 0``, polygon, coplanar group),
  the clutter objects, the scanner and odometry-error parameters;
- ``metadata.json``: the grid shape and name, read by :class:`~.uos.UosDataset`.

Everything is deterministic for ``(seed, world_seed)``; a short sequence (``n_scans=40``) is the
beginning of the default 468-scan one.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import ParameterError
from ..geometry import integrate_increments, odometry_increments
from ..outputs import atomic_output_dir
from .campus_route import DEFAULT_SCANS, SCANNER_HEIGHT, route_poses
from .campus_world import CampusWorld, build_world
from .laser import RotatingScanner
from .odometry_errors import OdometryErrorModel
from .raycast import NO_HIT
from .trajectory import write_tum
from .uos import GROUND_TRUTH_FILE, METADATA_FILE, NO_RETURN_CM, scan_file_name, write_points, write_pose

Array = NDArray[np.float64]

#: bump when the generated data changes, so cached copies are regenerated
CAMPUS_VERSION = 4
#: scans simulated per task handed to a worker process (a progress step)
SCANS_PER_TASK = 8
#: decimals of a centimetre written to the .3d files (1 → 0.1 mm, far below the range noise)
POINT_DECIMALS = 1


def campus_poses(n_scans: int = DEFAULT_SCANS, seed: int = 0, world: CampusWorld | None = None,
                 odometry: OdometryErrorModel | None = None) -> tuple[Array, Array]:
    """True poses and odometry-only poses ``(n_scans, 4, 4)`` of the campus route.

    The odometry poses integrate corrupted relative motions from the first true pose; the noise
    is drawn for the whole loop, so a shorter sequence is the beginning of the longer one.
    """
    world = build_world() if world is None else world
    odometry = OdometryErrorModel() if odometry is None else odometry
    loop = max(int(n_scans), DEFAULT_SCANS)
    truth = route_poses(world, loop, seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x0D0]))
    odo = integrate_increments(truth[0], odometry.corrupt(odometry_increments(truth), rng))
    return truth[:n_scans], odo[:n_scans]


def simulate_scan(world: CampusWorld, pose: Array, rng: np.random.Generator,
                  scanner: RotatingScanner | None = None) -> tuple[Array, NDArray[np.int64]]:
    """One scan from sensor pose ``pose``: points ``(R, 3)`` in the sensor frame and hit labels.

    All ``sweeps × beams`` rays in scanner order; rays without a return lie at the "no return"
    range (32.767 m) with label :data:`~.raycast.NO_HIT`. Labels are plane ids or clutter ids
    (see :mod:`.campus_world`).
    """
    scanner = RotatingScanner() if scanner is None else scanner
    ranges, labels = scanner.measure(world.scene, pose, rng)
    ranges = np.where(np.isfinite(ranges), ranges, NO_RETURN_CM / 100.0)
    return ranges[:, None] * scanner.directions, labels


def _scan_rng(seed: int, number: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, 0x5CA9, number]))


def run_scan_tasks(write: Callable[[tuple], int], tasks: list[tuple], workers: int,
                   progress: Callable[[str, int, int], None] | None, n_scans: int) -> None:
    """Run ``write(task)`` (a top-level function that simulates and writes one chunk of scans and
    returns their count) for every task, in this process (``workers == 1``) or in a process pool,
    reporting ``progress("synth", done, n_scans)`` as chunks finish."""
    done = 0
    with contextlib.ExitStack() as stack:
        if workers == 1:
            results = map(write, tasks)
        else:
            pool = stack.enter_context(ProcessPoolExecutor(max_workers=workers))
            results = pool.map(write, tasks)
        for written in results:
            done += written
            if progress is not None:
                progress("synth", done, n_scans)


def _write_scans(task: tuple) -> int:
    """Worker: simulate and write the scans of one chunk (runs in a separate process); returns their count."""
    world, scanner, out, seed, numbers, truth, odo, labels = task
    for number, T, T_odo in zip(numbers, truth, odo):
        points, lab = simulate_scan(world, T, _scan_rng(seed, number), scanner)
        write_points(out / scan_file_name(number), points, decimals=POINT_DECIMALS)
        write_pose(out / scan_file_name(number, ".pose"), T_odo)
        if labels:
            np.save(out / scan_file_name(number, ".labels.npy"), lab.astype(np.int16), allow_pickle=False)
    return len(numbers)


def generate_campus(out_dir: str | os.PathLike[str], n_scans: int = DEFAULT_SCANS, seed: int = 0, *,
                    world_seed: int = 0, scanner: RotatingScanner | None = None,
                    odometry: OdometryErrorModel | None = None, workers: int | None = None,
                    labels: bool = False, progress: Callable[[str, int, int], None] | None = None) -> Path:
    """Write the synthetic campus as a uos folder ``out_dir`` and return its path.

    Args:
        out_dir: the folder to create (replaced atomically when it exists).
        n_scans: scans to write (the loop has ``max(n_scans, 468)`` stops).
        seed: drives the range noise, the odometry errors and the attitude vibration.
        world_seed: places the clutter (buildings and ground are fixed).
        scanner, odometry: sensor and odometry-error parameters (defaults as documented).
        workers: processes for the ray casting (default: up to 2, one per CPU).
        labels: also write ``scanNNN.labels.npy`` (int16 hit label per ray, grid order).
        progress: called as ``progress("synth", scans_done, n_scans)`` as the scans are written.
    """
    if n_scans < 1:
        raise ParameterError(f"n_scans must be at least 1, got {n_scans}")
    scanner = RotatingScanner() if scanner is None else scanner
    odometry = OdometryErrorModel() if odometry is None else odometry
    world = build_world(world_seed)
    truth, odo = campus_poses(n_scans, seed, world, odometry)
    numbers = list(range(n_scans))
    workers = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    chunks = np.array_split(np.arange(n_scans), -(-n_scans // SCANS_PER_TASK))
    with atomic_output_dir(out_dir, kind="dataset") as tmp:
        tasks = [(world, scanner, tmp, seed, [numbers[i] for i in c], truth[c], odo[c], labels)
                 for c in chunks if c.size]
        run_scan_tasks(_write_scans, tasks, workers, progress, n_scans)
        write_tum(tmp / GROUND_TRUTH_FILE, truth, np.arange(n_scans, dtype=float))
        write_tum(tmp / "odometry.txt", odo, np.arange(n_scans, dtype=float))
        info = {
            "name": f"campus-seed{seed}",
            "version": CAMPUS_VERSION,
            "seed": seed,
            "world_seed": world_seed,
            "n_scans": n_scans,
            "scanner": scanner.to_json(),
            "scanner_height": SCANNER_HEIGHT,
            "odometry_errors": odometry.to_json(),
            "no_return_label": NO_HIT,
            **world.to_json(),
        }
        (tmp / "world.json").write_text(json.dumps(info, indent=1), encoding="utf-8")
        meta = {"format": "uos", "name": info["name"], "grid_shape": list(scanner.grid_shape),
                "generator": "sigmaslam synth", "version": CAMPUS_VERSION, "seed": seed,
                "world_seed": world_seed, "n_scans": n_scans}
        (tmp / METADATA_FILE).write_text(json.dumps(meta, indent=1), encoding="utf-8")
    return Path(out_dir)


def cache_root() -> Path:
    """Where generated datasets are cached: ``$SIGMASLAM_CACHE`` or ``~/.cache/sigmaslam``."""
    env = os.environ.get("SIGMASLAM_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "sigmaslam"


def default_campus_path(cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The folder of the default campus (468 scans, seed 0) in the cache (may not exist yet)."""
    root = cache_root() if cache_dir is None else Path(cache_dir)
    return root / f"campus-{CAMPUS_VERSION}-seed0"


def ensure_default_campus(cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The default campus folder, generated once into the cache and reused afterwards."""
    path = default_campus_path(cache_dir)
    meta = path / METADATA_FILE
    if meta.is_file():
        try:
            info = json.loads(meta.read_text(encoding="utf-8"))
        except ValueError:
            info = {}
        if info.get("version") == CAMPUS_VERSION and info.get("n_scans") == DEFAULT_SCANS:
            return path
    return generate_campus(path, DEFAULT_SCANS, seed=0)
