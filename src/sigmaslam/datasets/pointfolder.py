"""A folder of point files (``.npy``/``.ply``/``.pcd``/``.xyz``) plus a poses file: the generic dataset.

Scans are the point files of the folder, ordered by the time or number in their names
(:mod:`.stamps`: PCL grabber ``frame_20121214T142255.814212.pcd``, ROS ``1561043765.100000000.pcd``,
``000123.pcd``, ``cloud_7.ply``), or by name when they have none; ``scan.timestamp`` is that time.
Initial poses come from ``poses.txt`` (TUM or KITTI; the identity for every scan when absent),
ground truth from ``groundtruth.txt``; both are matched to the scans by
:func:`~.stamps.poses_for_scans` (by time for time-named scans and a TUM file, else by scan
number or order). Points are in metres in the sensor's right-handed frame, as those formats
usually are. Given a :class:`~.range_image.SpinningLidar`, unorganized clouds are put on their
spinning-lidar range image (:func:`~.range_image.organize_scan`); organized ones stay as they are.
"""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, ParameterError
from .base import ScanDataset, check_range_limits
from .pointfiles import POINT_SUFFIXES, read_point_file
from .range_image import SpinningLidar, organize_scan
from .scan import Scan
from .stamps import TIMED_KINDS, StampedFile, order_by_name_time, poses_for_scans

Array = NDArray[np.float64]

POSES_FILE = "poses.txt"
GROUND_TRUTH_FILE = "groundtruth.txt"
#: largest time difference (s) between a time-named scan and its pose in a TUM file
DEFAULT_TOLERANCE = 0.02


def find_point_files(folder: str | os.PathLike[str]) -> tuple[str, list[StampedFile]]:
    """The naming kind (:mod:`.stamps`) and the point files of ``folder`` in scan order."""
    return order_by_name_time([e.path for e in os.scandir(folder)
                               if e.is_file() and Path(e.name).suffix.lower() in POINT_SUFFIXES])


class PointFolderDataset(ScanDataset):
    """A folder of point files (or one point file), streamed one :class:`Scan` at a time.

    Args:
        folder: the folder, or a single point file (a one-scan dataset).
        min_range, max_range: range limits in metres.
        poses: the initial-poses file (default ``poses.txt`` in the folder, if present).
        ground_truth: the ground-truth file (default ``groundtruth.txt`` in the folder, if present).
        tolerance: for time-named scans and a TUM poses or ground-truth file, the largest time
            difference (s) between a scan and the pose it takes.
        lidar: the clouds come from this spinning lidar: unorganized ones are organized (opt-in;
            ``None``: they stay unorganized and the extractor uses kd-tree neighbourhoods).

    Attributes:
        naming: how the file names were read (:mod:`.stamps`: ``iso``, ``seconds``,
            ``sec_nanosec``, ``epoch``, ``number`` or ``name``).
        timestamps: ``(N,)`` scan times in seconds (for ``number`` and ``name`` the scan numbers).
    """

    def __init__(self, folder: str | os.PathLike[str], min_range: float = 0.0, max_range: float = np.inf,
                 poses: str | os.PathLike[str] | None = None,
                 ground_truth: str | os.PathLike[str] | None = None, tolerance: float = DEFAULT_TOLERANCE,
                 lidar: SpinningLidar | None = None):
        root = Path(folder)
        if root.is_file():
            naming, files = order_by_name_time([root])
            base = root.parent
        elif root.is_dir():
            (naming, files), base = find_point_files(root), root
            if not files:
                raise InputError(root, f"no point files ({', '.join(POINT_SUFFIXES)}) in this folder")
        else:
            raise InputError(root, "no such file or folder")
        super().__init__(root, base.resolve().name if root.is_dir() else root.stem, [f.number for f in files])
        check_range_limits(min_range, max_range)
        if not tolerance >= 0.0:
            raise ParameterError(f"tolerance must be >= 0 s, got {tolerance}")
        self.min_range, self.max_range = float(min_range), float(max_range)
        self.naming, self.tolerance = naming, float(tolerance)
        self.lidar = lidar
        self.timestamps = np.array([f.time for f in files], dtype=float)
        self._paths = [f.path for f in files]
        self._poses_path = Path(poses) if poses is not None else base / POSES_FILE
        self._gt_path = Path(ground_truth) if ground_truth is not None else base / GROUND_TRUTH_FILE
        for given, path in ((poses, self._poses_path), (ground_truth, self._gt_path)):
            if given is not None and not path.is_file():
                raise InputError(path, "no such file")

    def load(self, i: int) -> Scan:
        pts = read_point_file(self._paths[i], self.min_range, self.max_range)
        extra = {} if pts.reflectance is None else {"intensity": pts.reflectance}
        scan = Scan(index=self.numbers[i], points=pts.points, odometry_pose=self.odometry_poses[i],
                    grid_shape=pts.grid_shape, valid=pts.valid, timestamp=float(self.timestamps[i]),
                    source=str(self._paths[i]), extra=extra)
        return scan if self.lidar is None else organize_scan(scan, self.lidar)

    @cached_property
    def odometry_poses(self) -> Array:
        """``(N, 4, 4)`` initial poses from the poses file, or identities when there is none."""
        if self._poses_path.is_file():
            return self._match(self._poses_path)
        return np.broadcast_to(np.eye(4), (len(self.numbers), 4, 4)).copy()

    @cached_property
    def ground_truth(self) -> Array | None:
        """``(N, 4, 4)`` true poses from the ground-truth file, or ``None``."""
        return self._match(self._gt_path) if self._gt_path.is_file() else None

    def _match(self, path: Path) -> Array:
        times = self.timestamps if self.naming in TIMED_KINDS else None
        return poses_for_scans(path, self.numbers, times, self.tolerance)
