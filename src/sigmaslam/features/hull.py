"""The points of a planar point set that can be vertices of its convex hull (Akl–Toussaint).

The extreme points of a set along the eight directions ``±u``, ``±v``, ``±(u + v)``, ``±(u − v)``
are vertices of its convex hull and, in the order of those directions' angles, the corners of a
convex polygon P inside the hull (an octagon; fewer corners where extremes coincide). A point
strictly inside P is no vertex of the hull, so dropping it leaves the hull unchanged: on a dense
planar segment only a thin rim of points is left for qhull (5 % of the points of the synthetic
worlds' large segments).

Qhull builds a 2-d hull from extreme points only (the initial simplex and the farthest point of
each facet's outside set are hull vertices) and takes its precision constants from the coordinate
bounds, which the extreme points keep: the hull of the remaining points is the one of all points,
vertex order included (``tests/test_features_hull.py``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: a point is dropped only when it lies inside every edge of P by more than this share of the
#: squared extent of the set (as a cross product; its round-off is ~1e-16 of it)
INSIDE_MARGIN = 1e-10
#: smaller sets go to qhull whole (the test's fixed cost is about that of qhull on them)
MIN_POINTS = 512


def extreme_polygon(u: Array, v: Array) -> Array:
    """The corners ``(K, 2)`` of P, counter-clockwise, a corner equal to the one before it dropped:
    the extremes along the directions at −90°, −45°, 0°, 45°, 90°, 135°, 180°, 225° (the first
    point of ties)."""
    s, t = u + v, u - v
    corner = [v.argmin(), t.argmax(), u.argmax(), s.argmax(), v.argmax(), t.argmin(), u.argmin(), s.argmin()]
    P = np.column_stack([u[corner], v[corner]])
    new = (P != P[_PREVIOUS]).any(axis=1)
    return P[new] if new.any() else P[:1]


#: the corner before each of the eight
_PREVIOUS = np.array([7, 0, 1, 2, 3, 4, 5, 6])


def hull_candidates(u: Array, v: Array) -> IntArray:
    """Indices (ascending) of the points ``(u, v)`` that may be vertices of their convex hull: all
    but those strictly inside :func:`extreme_polygon` (all of them for fewer than
    :data:`MIN_POINTS` points, or when P has fewer than three corners)."""
    n = len(u)
    if n < MIN_POINTS:
        return np.arange(n)
    P = extreme_polygon(u, v)
    if len(P) < 3:
        return np.arange(n)
    edge = np.concatenate([P[1:], P[:1]]) - P
    span = float((P.max(axis=0) - P.min(axis=0)).max())
    # strictly inside edge k (counter-clockwise): e_k × (x − a_k) > margin, i.e.
    # e_k0 v − e_k1 u > margin + e_k0 a_k1 − e_k1 a_k0
    limit = INSIDE_MARGIN * span * span + edge[:, 0] * P[:, 1] - edge[:, 1] * P[:, 0]
    inside = np.ones(n, dtype=bool)
    side, tmp = np.empty(n), np.empty(n)
    for (e0, e1), c in zip(edge.tolist(), limit.tolist()):
        np.multiply(v, e0, out=side)
        side -= np.multiply(u, e1, out=tmp)
        inside &= side > c
    return np.flatnonzero(~inside)
