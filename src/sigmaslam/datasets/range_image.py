"""Unorganized spinning-lidar clouds as organized scans: the range image of rings × azimuth bins.

A spinning lidar (Velodyne, Ouster, the synthetic urban lidar) fires a fan of beams at fixed
elevations θ_r (its *rings*) while it turns about its z axis. A point's elevation
``θ = atan2(z, sqrt(x² + y²))`` names its ring and its azimuth ``φ = atan2(y, x)`` its column, so an
unorganized cloud (a KITTI ``.bin``, a ``.pcd`` without a grid, a PointCloud2 of height 1) can be
put back on the sensor's grid, and the plane extractor can use grid windows instead of kd-tree
neighbourhoods (``features/neighbourhoods.py``).

The grid follows the convention of the rotating scanners in this package
(:class:`~sigmaslam.datasets.laser.RotatingScanner`): **rows are azimuth bins** (bin k around
``φ_0 + k·Δφ``, counter-clockwise from the x axis), **columns are rings** (ascending elevation),
and ``points`` lists the kept cells in row-major order, with ``valid`` the mask over all
``rows · cols`` cells, exactly what :class:`~sigmaslam.datasets.scan.Scan` and
:func:`~sigmaslam.features.neighbourhoods.grid_index` expect.

What is not given is estimated from the cloud itself:

* the ring elevations: the sorted elevations are split where two consecutive ones are more than
  ``ring_gap`` apart (a ring's points spread far less than the spacing between rings), each
  cluster's mean is a ring; with a known ring count only the most populated clusters are kept
  (stray points form small clusters of their own);
* the azimuth step ``Δφ``: the median difference between consecutive azimuths of the points of one
  ring, so ``cols = round(2π / Δφ)``;
* the azimuth phase ``φ_0``: the circular mean of ``φ mod Δφ`` (the bins are centred on the
  firing azimuths).

Two points in one cell (a de-skewed scan, dual returns, an azimuth blurred near the poles) keep
the nearer one; a point that lost its cell moves to the other azimuth bin it borders when that one
is empty, else it is left out and counted in :attr:`RangeImage.dropped`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ParameterError
from .scan import Scan

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: default smallest gap (radians) between the elevations of two rings: 0.1°, a quarter of the
#: narrowest spacing of common spinning lidars (HDL-64E: about 0.33°)
RING_GAP = np.deg2rad(0.1)


@dataclass(frozen=True)
class SpinningLidar:
    """What is known of a spinning lidar; anything left ``None`` is estimated from the scan.

    Attributes:
        rings: the number of beams (rings); with ``fov_deg`` the rings are evenly spaced.
        fov_deg: ``(lowest, highest)`` ring elevation in degrees, with ``rings`` evenly spaced.
        elevations_deg: every ring's elevation in degrees (any order); overrides ``rings`` and
            ``fov_deg``.
        columns: azimuth bins per turn (``round(2π / Δφ)``).
        ring_gap_deg: the smallest elevation gap between two rings, for the estimate.
    """

    rings: int | None = None
    fov_deg: tuple[float, float] | None = None
    elevations_deg: tuple[float, ...] | None = None
    columns: int | None = None
    ring_gap_deg: float = float(np.rad2deg(RING_GAP))

    def __post_init__(self) -> None:
        if self.rings is not None and self.rings < 1:
            raise ParameterError(f"lidar rings must be at least 1, got {self.rings}")
        if self.columns is not None and self.columns < 1:
            raise ParameterError(f"lidar columns must be at least 1, got {self.columns}")
        if self.fov_deg is not None:
            lo, hi = (float(v) for v in self.fov_deg)
            if self.rings is None:
                raise ParameterError("a lidar field of view (lowest, highest elevation) needs the ring count")
            if not (-90.0 <= lo <= hi <= 90.0) or (self.rings > 1 and lo == hi):
                raise ParameterError(f"lidar field of view must be lowest < highest elevation within "
                                     f"[-90, 90] degrees, got {list(self.fov_deg)}")
        if self.elevations_deg is not None:
            e = np.asarray(self.elevations_deg, dtype=float)
            if e.size == 0 or not np.all(np.abs(e) <= 90.0):
                raise ParameterError("lidar elevations must be one or more angles within [-90, 90] degrees")
            if np.unique(e).size != e.size:
                raise ParameterError("lidar elevations must be distinct")
        if not self.ring_gap_deg > 0.0:
            raise ParameterError(f"lidar ring gap must be > 0 degrees, got {self.ring_gap_deg}")

    @property
    def elevations(self) -> Array | None:
        """The known ring elevations (radians, ascending), or ``None`` when they are to be estimated."""
        if self.elevations_deg is not None:
            return np.sort(np.deg2rad(np.asarray(self.elevations_deg, dtype=float)))
        if self.fov_deg is not None and self.rings is not None:
            return np.deg2rad(np.linspace(float(self.fov_deg[0]), float(self.fov_deg[1]), self.rings))
        return None


@dataclass
class RangeImage:
    """An unorganized cloud put on its lidar grid.

    Attributes:
        order: indices into the input points of the kept points, in grid (row-major) order.
        grid_shape: ``(rows, cols)`` = ``(azimuth bins, rings)``.
        valid: ``(rows · cols,)`` mask of the cells that hold a point (``valid.sum() == len(order)``).
        elevations: ``(cols,)`` ring elevations, radians, ascending.
        azimuth_step: Δφ (radians); ``azimuth_offset``: φ_0, the azimuth of row 0's centre.
        dropped: points left out because a nearer point took their cell.
    """

    order: IntArray
    grid_shape: tuple[int, int]
    valid: NDArray[np.bool_]
    elevations: Array
    azimuth_step: float
    azimuth_offset: float
    dropped: int


def elevation_azimuth(points: Array) -> tuple[Array, Array]:
    """Elevation ``atan2(z, ρ)`` and azimuth ``atan2(y, x)`` in ``[0, 2π)`` of ``(N, 3)`` points."""
    p = np.asarray(points, dtype=float)
    rho = np.hypot(p[:, 0], p[:, 1])
    az = np.arctan2(p[:, 1], p[:, 0])
    az[az < 0.0] += 2.0 * np.pi
    return np.arctan2(p[:, 2], rho), az


def estimate_ring_elevations(elevation: Array, rings: int | None = None, ring_gap: float = RING_GAP) -> Array:
    """Ring elevations (radians, ascending) from point elevations ``(N,)``.

    The sorted elevations split into clusters wherever two neighbours are more than ``ring_gap``
    apart; each cluster's mean is a ring. Given ``rings``, only the ``rings`` most populated
    clusters are kept (fewer when fewer are seen: a ring without returns cannot be placed).
    """
    e = np.sort(np.asarray(elevation, dtype=float))
    e = e[np.isfinite(e)]
    if e.size == 0:
        return np.empty(0)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(e) > ring_gap) + 1])
    counts = np.diff(np.concatenate([starts, [e.size]]))
    means = np.add.reduceat(e, starts) / counts
    if rings is not None and means.size > rings:
        keep = np.sort(np.argsort(-counts, kind="stable")[:rings])
        means = means[keep]
    return means


def nearest_ring(elevation: Array, elevations: Array) -> IntArray:
    """Index of the nearest of the ascending ``elevations`` for every point elevation."""
    if elevations.size == 1:
        return np.zeros(len(elevation), dtype=np.int64)
    middles = 0.5 * (elevations[1:] + elevations[:-1])
    return np.searchsorted(middles, elevation).astype(np.int64)


def estimate_azimuth_step(azimuth: Array, ring: IntArray) -> float:
    """Δφ: the median gap between consecutive azimuths of points of the same ring (radians).

    Gaps below 1e-9 rad (the same firing twice) are left out; ``inf`` when no ring has two points.
    """
    order = np.lexsort((azimuth, ring))
    a, r = azimuth[order], ring[order]
    gap = np.diff(a)
    gap = gap[(r[1:] == r[:-1]) & (gap > 1e-9)]
    return float(np.median(gap)) if gap.size else np.inf


def azimuth_phase(azimuth: Array, step: float) -> float:
    """φ_0 in ``[−Δφ/2, Δφ/2]``: the circular mean of the azimuths modulo the step (the bins are
    centred on the firings)."""
    angle = azimuth * (2.0 * np.pi / step)
    phase = np.arctan2(np.sin(angle).sum(), np.cos(angle).sum())
    return float(phase * step / (2.0 * np.pi))


def organize_spinning(points: Array, lidar: SpinningLidar | None = None,
                      elevations: Array | None = None) -> RangeImage:
    """Put an unorganized spinning-lidar cloud ``(N, 3)`` (sensor frame) on its range image.

    ``elevations`` (radians, ascending) are the ring elevations when already known (e.g. estimated
    once for a whole dataset); otherwise they come from ``lidar`` or are estimated from the points
    (:func:`estimate_ring_elevations`). The column count is ``lidar.columns`` or
    ``round(2π / Δφ)`` (:func:`estimate_azimuth_step`). Points at the origin (no direction) are
    dropped. Vectorized: a ``lexsort`` over the points and one over those that lost their cell.
    """
    lidar = SpinningLidar() if lidar is None else lidar
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    rng = np.linalg.norm(p, axis=1)
    usable = np.flatnonzero(np.isfinite(rng) & (rng > 0.0))
    el, az = elevation_azimuth(p[usable])
    if elevations is None:
        elevations = lidar.elevations
    if elevations is None:
        elevations = estimate_ring_elevations(el, lidar.rings, np.deg2rad(lidar.ring_gap_deg))
    elevations = np.asarray(elevations, dtype=float)
    n_rings = max(int(elevations.size), 1)
    if elevations.size == 0:
        elevations = np.zeros(1)
    ring = nearest_ring(el, elevations)
    if lidar.columns is not None:
        columns = int(lidar.columns)
        step = 2.0 * np.pi / columns
    else:
        step = estimate_azimuth_step(az, ring)
        columns = max(int(np.rint(2.0 * np.pi / step)), 1) if np.isfinite(step) else 1
        step = 2.0 * np.pi / columns
    offset = azimuth_phase(az, step) if usable.size else 0.0
    position = (az - offset) / step
    row = np.rint(position).astype(np.int64)
    cell = (row % columns) * n_rings + ring
    kept, cells = _first_per_cell(cell, rng[usable], np.arange(cell.size))
    valid = np.zeros(columns * n_rings, dtype=bool)
    valid[cells] = True
    # a point that lost its cell tries the other azimuth bin it borders (near the poles, or with
    # coarsely rounded coordinates, the azimuth of a point is uncertain by about a bin)
    lost = np.setdiff1d(np.arange(cell.size), kept, assume_unique=True)
    other = (row[lost] + np.where(position[lost] >= row[lost], 1, -1)) % columns * n_rings + ring[lost]
    free = ~valid[other]
    moved, moved_cells = _first_per_cell(other[free], rng[usable][lost[free]], lost[free])
    valid[moved_cells] = True
    kept = np.concatenate([kept, moved])
    kept = kept[np.argsort(np.concatenate([cells, moved_cells]), kind="stable")]
    return RangeImage(order=usable[kept], grid_shape=(columns, n_rings), valid=valid,
                      elevations=elevations[:n_rings], azimuth_step=step, azimuth_offset=offset,
                      dropped=int(cell.size - kept.size))


def _first_per_cell(cell: IntArray, distance: Array, ids: IntArray) -> tuple[IntArray, IntArray]:
    """The nearest of the points ``ids`` in each of their cells, and those cells (sorted by cell)."""
    order = np.lexsort((distance, cell))  # by cell, the nearest point first
    first = np.ones(order.size, dtype=bool)
    first[1:] = cell[order[1:]] != cell[order[:-1]]
    return ids[order[first]], cell[order[first]]


def organize_scan(scan: Scan, lidar: SpinningLidar | None = None) -> Scan:
    """``scan`` on its range image (:func:`organize_spinning`); an organized scan is returned as is.

    Per-point arrays in ``scan.extra`` (intensity, reflectance: one value per point) follow the
    points; ``extra["range_image"]`` records the ring elevations, the azimuth step and phase and
    the points dropped as duplicates of a cell.
    """
    if scan.grid_shape is not None:
        return scan
    image = organize_spinning(scan.points, lidar)
    n = len(scan.points)
    extra = {k: (v[image.order] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == n else v)
             for k, v in scan.extra.items()}
    extra["range_image"] = {"elevations_deg": np.rad2deg(image.elevations).tolist(),
                            "azimuth_step_deg": float(np.rad2deg(image.azimuth_step)),
                            "azimuth_offset_deg": float(np.rad2deg(image.azimuth_offset)),
                            "dropped": image.dropped}
    return Scan(index=scan.index, points=scan.points[image.order], odometry_pose=scan.odometry_pose,
                grid_shape=image.grid_shape, valid=image.valid, timestamp=scan.timestamp,
                source=scan.source, extra=extra)
