"""True association for synthetic data: which true plane of ``world.json`` each measured plane is.

A measured plane ``[n_L, d_L]`` is put in the world frame with the *true* pose of its scan (eq 32:
``n_W = R n_L``, ``d_W = d_L − n_Wᵀp``; centroid and hull ``R x + p``, eq 33). It is labelled with
the true plane whose normal is within ``max_angle`` degrees, whose ``d`` is within ``max_distance``
metres, and whose polygon is within ``max_gap`` metres of the measured hull (or, without a hull, of
the measured centroid) in the plane's own 2D coordinates, so two walls on one infinite plane but far
apart stay apart; among several, the smallest ``|Δd| + gap`` wins. Planes matching no true plane
(clutter, a segment bridging a corner) get ``None``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..slam.plane_map import convex_polygon, plane_coordinates, polygon_distance

Array = NDArray[np.float64]


def world_planes(world: dict) -> tuple[Array, Array, list[Array]]:
    """``(ids (P,), planes [n, d] (P, 4), polygons)`` of a ``world.json`` dict."""
    rows = world.get("planes", [])
    ids = np.array([int(p["id"]) for p in rows], dtype=int)
    planes = np.array([[*p["n"], p["d"]] for p in rows], dtype=float).reshape(-1, 4)
    polygons = [np.asarray(p["polygon"], dtype=float).reshape(-1, 3) for p in rows]
    return ids, planes, polygons


def label_planes(
    z: Sequence[ArrayLike],
    centroids: Sequence[ArrayLike],
    true_pose: ArrayLike,
    world: dict,
    hulls: Sequence[ArrayLike] | None = None,
    max_angle: float = 5.0,
    max_distance: float = 0.25,
    max_gap: float = 0.5,
) -> list[int | None]:
    """True plane id (or None) of each measured plane ``z[i] = [n_L, d_L]`` (sensor frame)."""
    ids, true_planes, polygons = world_planes(world)
    if not len(z) or not len(ids):
        return [None] * len(z)
    T = np.asarray(true_pose, dtype=float)
    R, p = T[:3, :3], T[:3, 3]
    Z = np.asarray(z, dtype=float).reshape(-1, 4)
    n_w = Z[:, :3] @ R.T
    n_w /= np.linalg.norm(n_w, axis=1, keepdims=True)
    d_w = Z[:, 3] - n_w @ p
    cos = n_w @ true_planes[:, :3].T  # (M, P)
    dd = np.abs(d_w[:, None] - true_planes[None, :, 3])
    near = (cos > np.cos(np.deg2rad(max_angle))) & (dd < max_distance)
    out: list[int | None] = []
    for i in range(len(Z)):
        if hulls is not None and hulls[i] is not None:
            shape_w = np.asarray(hulls[i], dtype=float).reshape(-1, 3) @ R.T + p
        else:
            shape_w = (R @ np.asarray(centroids[i], dtype=float) + p)[None]
        best, best_score = None, np.inf
        for j in np.flatnonzero(near[i]):
            plane = true_planes[j]
            gap = polygon_distance(convex_polygon(plane_coordinates(shape_w, plane)),
                                   convex_polygon(plane_coordinates(polygons[j], plane)))
            score = dd[i, j] + gap
            if gap <= max_gap and score < best_score:
                best, best_score = int(ids[j]), score
        out.append(best)
    return out
