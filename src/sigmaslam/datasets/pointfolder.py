"""A folder of point files (``.npy``/``.ply``/``.pcd``/``.xyz``) plus a poses file: the generic dataset.

Scans are the point files of the folder, ordered by the last number in their names (``000123.pcd``,
``cloud_7.ply``), or by name when they have none. Initial poses come from ``poses.txt`` (TUM or
KITTI; the identity for every scan when absent), ground truth from ``groundtruth.txt``; both are
matched to the scans by :func:`~.trajectory.scan_ground_truth`. Points are in metres in the
sensor's right-handed frame, as those formats usually are.
"""

from __future__ import annotations

import os
import re
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from .base import ScanDataset, check_range_limits
from .pointfiles import POINT_SUFFIXES, read_point_file
from .scan import Scan
from .trajectory import scan_ground_truth

Array = NDArray[np.float64]

POSES_FILE = "poses.txt"
GROUND_TRUTH_FILE = "groundtruth.txt"
_LAST_NUMBER = re.compile(r"(\d+)(?!.*\d)")


def find_point_files(folder: str | os.PathLike[str]) -> list[tuple[int, Path]]:
    """``(number, path)`` of the point files in ``folder``, in scan order."""
    files = sorted(Path(e.path) for e in os.scandir(folder)
                   if e.is_file() and Path(e.name).suffix.lower() in POINT_SUFFIXES)
    numbered = [(_LAST_NUMBER.search(p.stem), p) for p in files]
    if files and all(m is not None for m, _ in numbered):
        out = sorted((int(m.group(1)), p) for m, p in numbered)
        seen: dict[int, Path] = {}
        for n, p in out:
            if n in seen:
                raise InputError(p, f"scan number {n} also used by {seen[n].name}")
            seen[n] = p
        return out
    return list(enumerate(files))


class PointFolderDataset(ScanDataset):
    """A folder of point files (or one point file), streamed one :class:`Scan` at a time.

    Args:
        folder: the folder, or a single point file (a one-scan dataset).
        min_range, max_range: range limits in metres.
        poses: the initial-poses file (default ``poses.txt`` in the folder, if present).
        ground_truth: the ground-truth file (default ``groundtruth.txt`` in the folder, if present).
    """

    def __init__(self, folder: str | os.PathLike[str], min_range: float = 0.0, max_range: float = np.inf,
                 poses: str | os.PathLike[str] | None = None,
                 ground_truth: str | os.PathLike[str] | None = None):
        root = Path(folder)
        if root.is_file():
            files, base = [(0, root)], root.parent
        elif root.is_dir():
            files, base = find_point_files(root), root
            if not files:
                raise InputError(root, f"no point files ({', '.join(POINT_SUFFIXES)}) in this folder")
        else:
            raise InputError(root, "no such file or folder")
        super().__init__(root, base.resolve().name if root.is_dir() else root.stem, [n for n, _ in files])
        check_range_limits(min_range, max_range)
        self.min_range, self.max_range = float(min_range), float(max_range)
        self._paths = [p for _, p in files]
        self._poses_path = Path(poses) if poses is not None else base / POSES_FILE
        self._gt_path = Path(ground_truth) if ground_truth is not None else base / GROUND_TRUTH_FILE
        for given, path in ((poses, self._poses_path), (ground_truth, self._gt_path)):
            if given is not None and not path.is_file():
                raise InputError(path, "no such file")

    def load(self, i: int) -> Scan:
        pts = read_point_file(self._paths[i], self.min_range, self.max_range)
        extra = {} if pts.reflectance is None else {"intensity": pts.reflectance}
        return Scan(index=self.numbers[i], points=pts.points, odometry_pose=self.odometry_poses[i],
                    grid_shape=pts.grid_shape, valid=pts.valid, timestamp=float(self.numbers[i]),
                    source=str(self._paths[i]), extra=extra)

    @cached_property
    def odometry_poses(self) -> Array:
        """``(N, 4, 4)`` initial poses from the poses file, or identities when there is none."""
        if self._poses_path.is_file():
            return scan_ground_truth(self._poses_path, self.numbers)
        return np.broadcast_to(np.eye(4), (len(self.numbers), 4, 4)).copy()

    @cached_property
    def ground_truth(self) -> Array | None:
        """``(N, 4, 4)`` true poses from the ground-truth file, or ``None``."""
        return scan_ground_truth(self._gt_path, self.numbers) if self._gt_path.is_file() else None
