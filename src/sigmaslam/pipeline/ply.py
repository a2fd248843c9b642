"""A planar run's geometry as PLY files: the plane map as coloured polygons, the registered scans as
a voxel-downsampled point cloud.

``map.ply``: one polygon face per plane landmark, its hull Δ on the landmark's current plane
(the polygon of ``map.json``), with the face properties ``id``, ``nx ny nz d`` (the plane
nᵀx + d = 0 of the state) and ``red green blue``; every vertex carries the same colour and ``id``,
so viewers that colour by vertex show the same picture. The colour of id ``i`` is the golden-ratio
hue sequence h = frac(0.618034 · i), fixed for an id whatever the map holds.

``registered_scans.ply``: the scans' points moved into the world frame by the estimated poses,
p_W = R̂_k p + t̂_k, averaged per cube of edge ``voxel_size`` (the mean of the points in each voxel,
with their ``count``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..datasets.ply_writer import write_ply_mesh
from ..errors import ParameterError, SigmaslamError
from .figures import landmark_polygons

Array = NDArray[np.float64]

__all__ = ["RegisteredScans", "VoxelGrid", "id_colours", "registered_cloud", "voxel_downsample",
           "write_cloud_ply", "write_map_ply"]

GOLDEN = 0.6180339887498949
#: voxel indices are packed into one int64 key, 21 bits per axis: |index| < 2²⁰ voxels
KEY_BITS = 21
_HALF = 1 << (KEY_BITS - 1)


def id_colours(ids: ArrayLike) -> NDArray[np.uint8]:
    """RGB ``(N, 3)`` uint8 of landmark ids: hue frac(0.618034 · id), saturation 0.65, value 0.95."""
    h = np.mod(np.asarray(ids, dtype=float) * GOLDEN, 1.0)
    s, v = 0.65, 0.95
    k = np.mod(np.array([5.0, 3.0, 1.0])[None, :] + 6.0 * h[:, None], 6.0)
    rgb = v - v * s * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return np.round(255.0 * rgb).astype(np.uint8)


def write_map_ply(path: str | os.PathLike[str], landmarks: Mapping[int, tuple[Array, Array]],
                  plane_map) -> Path:
    """``map.ply`` of a run: each landmark with a hull of 3 or more vertices as one polygon face
    (module docstring). Landmarks whose hull is a point or a segment are left out."""
    polys = {lid: p for lid, p in sorted(landmark_polygons(plane_map, landmarks).items()) if len(p) >= 3}
    ids = np.array(list(polys), dtype=np.int32)
    sizes = np.array([len(p) for p in polys.values()], dtype=np.int64)
    xyz = np.concatenate(list(polys.values())) if polys else np.zeros((0, 3))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]) if polys else np.zeros(0, np.int64)
    faces = [np.arange(s, s + m) for s, m in zip(starts, sizes)]
    planes = np.array([landmarks[int(i)][0] for i in ids]).reshape(-1, 4)
    rgb = id_colours(ids)
    vid = np.repeat(ids, sizes)
    vrgb = np.repeat(rgb, sizes, axis=0)
    vertex = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "red": vrgb[:, 0], "green": vrgb[:, 1],
              "blue": vrgb[:, 2], "id": vid}
    face = {"id": ids, "nx": planes[:, 0], "ny": planes[:, 1], "nz": planes[:, 2], "d": planes[:, 3],
            "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]}
    return write_ply_mesh(path, vertex, faces, face,
                          comments=["sigmaslam plane map: one face per landmark, plane n.x + d = 0",
                                    "frame: dataset world frame, metres"])


def _check_voxel(voxel_size: float) -> float:
    v = float(voxel_size)
    if not (np.isfinite(v) and v > 0.0):
        raise ParameterError(f"voxel_size must be a positive number of metres, got {voxel_size}")
    return v


def _keys(points: Array, voxel_size: float) -> NDArray[np.int64]:
    idx = np.floor(points / voxel_size)
    if idx.size and np.abs(idx).max() >= _HALF:
        raise ParameterError(f"points farther than {voxel_size * _HALF:g} m from the origin: increase "
                             f"voxel_size ({voxel_size:g} m) for this cloud")
    u = (idx.astype(np.int64) + _HALF)
    return (u[:, 0] << (2 * KEY_BITS)) | (u[:, 1] << KEY_BITS) | u[:, 2]


def _reduce(keys: NDArray[np.int64], sums: Array, counts: NDArray[np.int64]
            ) -> tuple[NDArray[np.int64], Array, NDArray[np.int64]]:
    uniq, inv = np.unique(keys, return_inverse=True)
    out = np.stack([np.bincount(inv, weights=sums[:, j], minlength=len(uniq)) for j in range(3)], axis=1)
    return uniq, out, np.bincount(inv, weights=counts, minlength=len(uniq)).astype(np.int64)


def voxel_downsample(points: ArrayLike, voxel_size: float) -> tuple[Array, NDArray[np.int64]]:
    """The mean of the points ``(N, 3)`` in each occupied cube [i v, (i+1) v)³ and their counts:
    ``(M, 3)`` means and ``(M,)`` counts, ordered by voxel index (x, then y, then z)."""
    grid = VoxelGrid(voxel_size)
    grid.add(points)
    return grid.means()


class VoxelGrid:
    """Running per-voxel sums of points added scan by scan; :meth:`means` gives the voxel means.

    Points are reduced per call (``np.unique`` on packed voxel keys, ``np.bincount`` sums); the
    reduced blocks are merged when they hold more voxels than the merged grid, so the total work
    stays O(N log N) in the number of points added.
    """

    def __init__(self, voxel_size: float):
        self.voxel_size = _check_voxel(voxel_size)
        self._keys = np.zeros(0, np.int64)
        self._sums = np.zeros((0, 3))
        self._counts = np.zeros(0, np.int64)
        self._pending: list[tuple[NDArray[np.int64], Array, NDArray[np.int64]]] = []
        self._n_pending = 0

    def add(self, points: ArrayLike) -> None:
        """Add points ``(N, 3)`` (world frame, metres); non-finite rows are ignored."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        p = p[np.isfinite(p).all(axis=1)]
        if not len(p):
            return
        block = _reduce(_keys(p, self.voxel_size), p, np.ones(len(p), np.int64))
        self._pending.append(block)
        self._n_pending += len(block[0])
        if self._n_pending > max(len(self._keys), 100_000):
            self._merge()

    def _merge(self) -> None:
        if not self._pending:
            return
        parts = [(self._keys, self._sums, self._counts), *self._pending]
        self._keys, self._sums, self._counts = _reduce(*(np.concatenate(c) for c in zip(*parts)))
        self._pending, self._n_pending = [], 0

    def __len__(self) -> int:
        self._merge()
        return len(self._keys)

    def means(self) -> tuple[Array, NDArray[np.int64]]:
        """``(M, 3)`` voxel means and ``(M,)`` point counts."""
        self._merge()
        return self._sums / self._counts[:, None], self._counts.copy()


@dataclass
class RegisteredScans:
    """A request for ``registered_scans.ply``: the dataset whose scans are read again (in order, the
    scans of the run) and the voxel edge in metres."""

    dataset: Iterable
    voxel_size: float = 0.1

    def __post_init__(self) -> None:
        self.voxel_size = _check_voxel(self.voxel_size)


def registered_cloud(dataset: Iterable, poses: ArrayLike, scan_indices: ArrayLike,
                     voxel_size: float) -> tuple[Array, NDArray[np.int64]]:
    """The scans of ``dataset`` moved by the estimated ``poses`` ``(T, 4, 4)`` and voxel-averaged.

    The first T scans are read one at a time; scan k must be the run's scan ``scan_indices[k]``
    (else the poses would be applied to the wrong scans). Returns :meth:`VoxelGrid.means`.
    """
    T = np.asarray(poses, dtype=float)
    want = np.asarray(scan_indices)
    grid = VoxelGrid(voxel_size)
    it = iter(dataset)
    for k in range(len(T)):
        try:
            scan = next(it)
        except StopIteration:
            raise SigmaslamError(f"the dataset has {k} scans, the run {len(T)}: cannot register "
                                 f"them") from None
        if int(scan.index) != int(want[k]):
            raise SigmaslamError(f"scan {k} of the dataset is number {scan.index}, the run's is {want[k]}")
        pts = np.asarray(scan.points, dtype=float).reshape(-1, 3)
        grid.add(pts @ T[k, :3, :3].T + T[k, :3, 3])
    return grid.means()


def write_cloud_ply(path: str | os.PathLike[str], points: ArrayLike, counts: ArrayLike,
                    voxel_size: float) -> Path:
    """A voxel-averaged cloud as a PLY point cloud: ``x y z`` (float32) and ``count`` (int32)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    vertex = {"x": p[:, 0].astype(np.float32), "y": p[:, 1].astype(np.float32),
              "z": p[:, 2].astype(np.float32), "count": np.asarray(counts, dtype=np.int32)}
    return write_ply_mesh(path, vertex, comments=[
        "sigmaslam registered scans: points moved by the estimated poses, one vertex per voxel (mean)",
        f"voxel_size {voxel_size:g} m; frame: dataset world frame, metres"])
