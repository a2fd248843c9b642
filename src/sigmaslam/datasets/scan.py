"""The value every scan reader yields: one 3D scan in sigmaslam's frame and units."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .sensor import DepthCameraNoise, LidarNoise


@dataclass
class Scan:
    """One 3D laser scan.

    Attributes:
        index: the scan number (``scanNNN`` → NNN).
        points: ``(N, 3)`` points in metres in the sensor's right-handed frame (x forward, y left,
            z up), in scanner order when the sensor is organized.
        odometry_pose: ``4×4`` initial (odometry-based) pose estimate in the dataset's world frame,
            ``p_world = R p_local + t`` (the ``.pose`` file of the uos format).
        grid_shape: ``(rows, cols)`` when ``points`` (before any filtering) form an organized grid
            in scanner order, else ``None``.
        valid: boolean mask over the organized grid (``rows * cols``) telling which grid cells kept
            a point after range filtering; ``points`` holds only the valid ones. ``None`` when
            unorganized.
        timestamp: seconds, or the index when the format has no time.
        source: where it came from (file path), for error messages and reports.
        sensor: the point noise model of the sensor that recorded it
            (:class:`~sigmaslam.datasets.sensor.LidarNoise` or
            :class:`~sigmaslam.datasets.sensor.DepthCameraNoise`), None when the dataset does not say.
    """

    index: int
    points: NDArray[np.float64]
    odometry_pose: NDArray[np.float64]
    grid_shape: tuple[int, int] | None = None
    valid: NDArray[np.bool_] | None = None
    timestamp: float = 0.0
    source: str = ""
    extra: dict = field(default_factory=dict)
    sensor: LidarNoise | DepthCameraNoise | None = None
