"""The sensor's noise seen along surface normals: range noise σ_r(r) projected onto a normal.

A laser measures along its beam: point i lies at ``p_i = r_i u_i`` with range noise ``σ_r(r_i)``,
so its scatter across a surface of normal n is ``σ_⊥ = σ_r(r_i) |nᵀu_i|``: small where a beam
grazes the ground far away, the full ``σ_r`` on a wall seen head-on. Every distance threshold of
the extractor is a multiple of ``σ_⊥`` (floored at ``min_noise``, which also absorbs the small
unevenness of real surfaces).

``σ_r(r)`` is either given (``σ_0 + k r``) or estimated per scan: points whose local plane faces
the beam (``|nᵀu| ≥ 0.25``) are sorted by range and cut into bands of equal count; a band's σ_r is
a low quantile of ``rms_i / |nᵀu_i|`` (most points of a built scene lie on planes), corrected for
the local fit's lost degrees of freedom, made non-decreasing with range and interpolated.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from .neighbourhoods import LocalPlanes

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: points whose local normal makes |nᵀu| at least this with the beam estimate σ_r
FACING = 0.25


def _range_bands(ids: IntArray, r: Array, bands: int) -> list[IntArray]:
    """``np.array_split(ids[argsort(r, stable)], bands)`` as sets (the order inside a band is not
    kept): by partition around the band boundaries, O(n); by the stable sort when a range value
    is tied across a boundary, so the bands are always the sorted ones."""
    n = len(ids)
    sizes = np.full(bands, n // bands)
    sizes[: n % bands] += 1
    edges = np.concatenate([[0], np.cumsum(sizes)])
    inner = edges[1:-1]
    order = np.argpartition(r, inner) if len(inner) else np.arange(n)
    rs = r[order]
    for lo, hi in pairwise(edges):
        if hi < n and lo < hi and rs[lo:hi].max() >= rs[hi]:
            order = np.argsort(r, kind="stable")  # a tie at a boundary
            break
    return [ids[order[lo:hi]] for lo, hi in pairwise(edges)]


@dataclass
class RangeNoise:
    """Range noise of every point, and the beam directions to project it onto normals.

    Attributes:
        sigma_r: ``(N,)`` range noise σ_r at each point's range (m).
        beam: ``(N, 3)`` unit beam directions u_i (from the sensor at the origin).
        floor: lower bound of every projected noise (m).
    """

    sigma_r: Array
    beam: Array
    floor: float

    @classmethod
    def given(cls, points: Array, sigma0: float, per_metre: float, floor: float) -> RangeNoise:
        """``σ_r(r) = σ_0 + k r``."""
        r = np.linalg.norm(points, axis=1)
        return cls(sigma0 + per_metre * r, points / np.maximum(r, 1e-12)[:, None], floor)

    @classmethod
    def estimate(cls, points: Array, local: LocalPlanes, full: int, quantile: float, bands: int,
                 floor: float) -> RangeNoise:
        """σ_r(r) from the local planes (see the module docstring)."""
        r = np.linalg.norm(points, axis=1)
        beam = points / np.maximum(r, 1e-12)[:, None]
        cos = np.abs(np.einsum("ni,ni->n", local.normal, beam))
        ok = np.flatnonzero((local.count >= max(4, full // 2)) & (cos >= FACING))
        if len(ok) < max(bands, 1) * 10:
            return cls(np.full(len(points), floor), beam, floor)
        k = float(np.median(local.count[ok]))
        scale = 1.0 / np.sqrt(max(k - 3.0, 1.0) / k)
        parts = _range_bands(ok, r[ok], bands)
        centre = np.array([np.median(r[b]) for b in parts])
        level = np.array([np.quantile(local.rms[b] / cos[b], quantile) for b in parts]) * scale
        level = np.maximum.accumulate(np.maximum(level, floor))
        return cls(np.interp(r, centre, level), beam, floor)

    def along(self, normals: Array, ids: IntArray | None = None) -> Array:
        """``σ_⊥`` of points ``ids`` (all when None) across the surfaces of normals ``(len(ids), 3)``."""
        s = self.sigma_r if ids is None else self.sigma_r[ids]
        u = self.beam if ids is None else np.take(self.beam, ids, axis=0)
        return np.maximum(s * np.abs(np.einsum("ni,ni->n", normals, u)), self.floor)

    def across(self, normals: Array, ids: IntArray) -> Array:
        """``σ_⊥`` of points ``ids`` across each of M planes of normals ``(M, 3)``: ``(len(ids), M)``."""
        return np.maximum(self.sigma_r[ids, None] * np.abs(np.take(self.beam, ids, axis=0) @ normals.T),
                          self.floor)

    def of_segments(self, labels: IntArray, normals: Array) -> Array:
        """RMS of ``σ_⊥`` over each segment's points, across the segment's normal: ``(M,)``."""
        pos = np.flatnonzero(labels >= 0)
        lab = labels[pos]
        s2 = self.along(np.take(normals, lab, axis=0), pos) ** 2
        count = np.maximum(np.bincount(lab, minlength=len(normals)), 1)
        return np.sqrt(np.bincount(lab, s2, minlength=len(normals)) / count)

    def of_points(self, ids: IntArray, normal: Array) -> float:
        """RMS of ``σ_⊥`` of points ``ids`` across one plane of normal ``normal``."""
        return float(np.sqrt(np.mean(self.along(np.broadcast_to(normal, (len(ids), 3)), ids) ** 2)))
