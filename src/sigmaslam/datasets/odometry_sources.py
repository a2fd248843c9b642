"""Odometry for a dataset that has none (or other odometry than its own): a poses file or KISS-ICP.

:class:`WithOdometry` wraps any scan dataset and replaces each scan's ``odometry_pose``; the
points, the ground truth and the rest of the dataset are the wrapped one's. The poses come from

* a trajectory file (:func:`poses_from_file`): TUM or KITTI, interpolated to the scans' stamps
  (TUM, when the dataset has real time stamps inside the file's span) or matched by index
  (:func:`~.trajectory.scan_ground_truth`: integer TUM stamps = scan numbers, one row per scan, or
  row i = scan i);
* KISS-ICP's odometry run over the scans (:func:`kiss_icp_poses`, optional extra ``kiss``).

The constant-velocity motion model is not a pose source: it predicts from the filter's own
estimates, so it lives in the pipeline (:mod:`sigmaslam.pipeline.controls`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError, ParameterError, require
from .interpolation import interpolate_poses
from .scan import Scan
from .trajectory import read_trajectory, scan_ground_truth

Array = NDArray[np.float64]

__all__ = ["WithOdometry", "kiss_icp_poses", "poses_from_file", "scan_times"]


def scan_times(dataset) -> Array | None:
    """The scans' time stamps ``(N,)`` in seconds when the dataset has real ones (a ``timestamps``
    attribute, as the ROS bag reader has), else None (uos folders, point folders: only numbers)."""
    t = getattr(dataset, "timestamps", None)
    if t is None or callable(t):
        return None
    t = np.asarray(t, dtype=float)
    return t if t.shape == (len(dataset),) else None


def poses_from_file(path: str | os.PathLike[str], dataset) -> Array:
    """The poses ``(N, 4, 4)`` of the trajectory file ``path`` (TUM or KITTI) for the scans of
    ``dataset``.

    A TUM file is interpolated to the scans' stamps (translation linear, rotation SLERP) when the
    dataset has real time stamps and all of them lie inside the file's time span; otherwise poses
    are matched by index as :func:`~.trajectory.scan_ground_truth` does.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such file")
    traj = read_trajectory(path)
    stamps = scan_times(dataset)
    if traj.timestamps is not None and stamps is not None and stamps.size:
        t = traj.timestamps
        if np.any(np.diff(t) < 0):
            raise InputError(path, "the time stamps must not decrease")
        if t[0] <= stamps.min() and stamps.max() <= t[-1]:
            origin = t[0]
            poses, _ = interpolate_poses(t - origin, traj.poses, stamps - origin)
            return poses
    numbers = getattr(dataset, "numbers", None)
    if numbers is None:
        numbers = list(range(len(dataset)))
    return scan_ground_truth(path, numbers)


def kiss_icp_poses(dataset, *, max_range: float = 100.0, min_range: float = 0.0,
                   voxel_size: float | None = None, max_scans: int | None = None,
                   progress: Callable[[str, int, int | None], None] | None = None) -> Array:
    """Poses ``(N, 4, 4)`` from KISS-ICP's odometry (point-to-point ICP against a voxel map, with
    its adaptive threshold) run over the scans of ``dataset``, expressed in the dataset's world
    frame: ``T_k = T_0 · T_kiss,k`` with ``T_0`` the first scan's own odometry pose.

    ``voxel_size`` defaults to KISS-ICP's ``max_range / 100``; deskewing is off (the scans have no
    per-point times). ``progress("kiss-icp", done, total)`` is called after every scan.
    """
    kiss = require("kiss_icp.kiss_icp", "kiss", "--odometry kiss-icp")
    config_mod = require("kiss_icp.config", "kiss", "--odometry kiss-icp")
    if not 0.0 <= min_range < max_range:
        raise ParameterError(f"KISS-ICP needs 0 <= min_range < max_range, got {min_range} and {max_range}")
    if voxel_size is not None and not voxel_size > 0:
        raise ParameterError(f"KISS-ICP voxel_size must be > 0, got {voxel_size}")
    config = config_mod.KISSConfig()
    config.data.max_range, config.data.min_range = float(max_range), float(min_range)
    config.data.deskew = False
    config.mapping.voxel_size = float(max_range / 100.0 if voxel_size is None else voxel_size)
    odometry = kiss.KissICP(config)
    n = len(dataset) if max_scans is None else min(len(dataset), max_scans)
    out = np.empty((n, 4, 4))
    T0 = None
    for k in range(n):
        scan = dataset[k]
        if T0 is None:
            T0 = np.asarray(scan.odometry_pose, dtype=float)
        points = np.ascontiguousarray(scan.points, dtype=np.float64)
        odometry.register_frame(points, np.zeros(points.shape[0]))
        out[k] = T0 @ np.asarray(odometry.last_pose, dtype=float)
        if progress is not None:
            progress("kiss-icp", k + 1, n)
    return out


class WithOdometry:
    """``dataset`` with each scan's ``odometry_pose`` replaced by ``poses[i]``.

    Indexing, iteration, ``len``, the ground truth and every other attribute are the dataset's;
    ``odometry_poses`` are ``poses``. With fewer poses than scans (KISS-ICP run on the first
    ``max_scans``), the dataset is cut to the scans that have one.
    """

    def __init__(self, dataset, poses: Array, source: str):
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or not 0 < len(poses) <= len(dataset):
            raise ParameterError(f"need 1..{len(dataset)} poses (K, 4, 4), got {poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise ParameterError(f"odometry from {source}: a pose is not finite")
        self.dataset = dataset
        self._poses = poses
        self.odometry_source = source
        self.name = f"{getattr(dataset, 'name', 'dataset')} (odometry: {source})"

    def __len__(self) -> int:
        return len(self._poses)

    def __getitem__(self, i: int) -> Scan:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"scan index {i} out of range for a dataset of {n} scans")
        scan = self.dataset[i % n]
        scan.odometry_pose = self._poses[i % n].copy()
        return scan

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    @property
    def odometry_poses(self) -> Array:
        return self._poses.copy()

    @property
    def ground_truth(self) -> Array | None:
        gt = getattr(self.dataset, "ground_truth", None)
        return None if gt is None else np.asarray(gt, dtype=float)[: len(self)]

    @property
    def numbers(self) -> list[int]:
        return list(getattr(self.dataset, "numbers", range(len(self.dataset))))[: len(self)]

    @property
    def timestamps(self) -> Array | None:
        t = scan_times(self.dataset)
        return None if t is None else t[: len(self)]

    def __getattr__(self, name: str):  # root, frame, ... of the wrapped dataset
        if name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)
