"""Point neighbourhoods as fixed-width index arrays, and the local plane of each neighbourhood.

A neighbourhood table is an ``(N, K)`` integer array whose row i lists neighbours of point i (−1 pads
missing ones). Two sources:

* :func:`grid_neighbourhoods`: organized scans (scanner order, a ``rows × cols`` grid): the points of
  a ``w × w`` window around each grid cell, invalid cells skipped. No search at all.
* :func:`knn_neighbourhoods`: any cloud: the K nearest points (``scipy.spatial.cKDTree``) within a
  maximum distance.

:func:`local_planes` fits a plane to every neighbourhood at once (batched 3×3 PCA): the local normal
``n_i = e0`` of ``S_i = Σ_j (p_j − m_i)(p_j − m_i)ᵀ``, the local mean ``m_i`` and the local residual rms
``sqrt(λ0 / K_i)``. :func:`grid_local_planes` computes the same for ``w × w`` grid windows from
box-filtered moments (O(N), no gather). Both use :func:`sym3_eigen`, a closed-form eigen-solver for
symmetric 3×3 matrices that is several times faster than a batched ``numpy.linalg.eigh``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..errors import ParameterError

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def grid_index(n_points: int, grid_shape: tuple[int, int], valid: NDArray[np.bool_] | None) -> IntArray:
    """``(rows, cols)`` array of point indices of an organized scan (−1 where a cell has no point)."""
    rows, cols = grid_shape
    if valid is None:
        if n_points != rows * cols:
            raise ParameterError(
                f"{n_points} points do not fill a {rows}x{cols} grid and no valid mask given")
        return np.arange(n_points, dtype=np.int64).reshape(rows, cols)
    valid = np.asarray(valid, dtype=bool).reshape(-1)
    if valid.size != rows * cols or int(valid.sum()) != n_points:
        raise ParameterError(
            f"valid mask ({valid.size} cells, {int(valid.sum())} set) does not match "
            f"grid {rows}x{cols} and {n_points} points"
        )
    idx = np.full(rows * cols, -1, dtype=np.int64)
    idx[valid] = np.arange(n_points, dtype=np.int64)
    return idx.reshape(rows, cols)


def grid_neighbourhoods(index: IntArray, window: int) -> IntArray:
    """``(N, window²)`` neighbour table from a grid of point indices (window odd, centre included)."""
    r = window // 2
    rows, cols = index.shape
    padded = np.full((rows + 2 * r, cols + 2 * r), -1, dtype=np.int64)
    padded[r:r + rows, r:r + cols] = index
    cells = np.flatnonzero(index.reshape(-1) >= 0)
    ri, ci = np.divmod(cells, cols)
    order = np.argsort(index.reshape(-1)[cells])
    ri, ci = ri[order], ci[order]
    offs = np.arange(-r, r + 1)
    dr, dc = np.meshgrid(offs, offs, indexing="ij")
    return padded[ri[:, None] + r + dr.reshape(1, -1), ci[:, None] + r + dc.reshape(1, -1)]


def wrapping_axes(points: Array, index: IntArray, beam: Array | None = None) -> tuple[bool, bool]:
    """Whether the grid closes on itself along rows / columns (a scanner turning a full circle).

    The last row (column) wraps onto the first when the median angle between their beam
    directions is no more than 1.5 times the median angle between neighbouring rows (columns).
    ``beam`` (the unit beam direction of every point) is computed when not given.
    """
    if beam is None:
        beam = points / np.maximum(np.linalg.norm(points, axis=1), 1e-12)[:, None]
    ok = index >= 0
    at = np.maximum(index, 0)
    u = [np.where(ok, beam[:, k][at], 0.0) for k in range(3)]  # per component

    def median_angle(sa: tuple, sb: tuple) -> float:
        m = ok[sa] & ok[sb]
        if not np.any(m):
            return np.inf
        cos = (u[0][sa] * u[0][sb] + u[1][sa] * u[1][sb]) + u[2][sa] * u[2][sb]
        cos = np.clip(cos[m], -1.0, 1.0)
        # np.median(np.arccos(cos)): arccos decreases, so the middle angles are the arccos of the
        # middle cosines (the same values, then np.median of just those)
        n = len(cos)
        middle = np.partition(cos, [(n - 1) // 2, n // 2])[[(n - 1) // 2, n // 2]] if n > 1 else cos
        return float(np.median(np.arccos(middle if n % 2 == 0 else middle[:1])))

    out = []
    for axis in (0, 1):
        if index.shape[axis] < 3:
            out.append(False)
            continue
        first, last = (slice(None), slice(None)), (slice(None), slice(None))
        head, tail = list(first), list(last)
        head[axis], tail[axis] = slice(None, -1), slice(1, None)
        step = median_angle(tuple(head), tuple(tail))
        lo, hi = list(first), list(last)
        lo[axis], hi[axis] = -1, 0
        seam = median_angle(tuple(lo), tuple(hi))
        out.append(bool(seam <= 1.5 * step))
    return out[0], out[1]


def grid_edges(index: IntArray, wrap: tuple[bool, bool] = (False, False)) -> tuple[IntArray, IntArray]:
    """Pairs ``(i, j)`` of grid-adjacent points (right, down and both diagonals), both valid.

    ``wrap`` = (rows, cols): also join the last row (column) to the first.
    """
    if wrap[0]:
        index = np.vstack([index, index[:1]])
    if wrap[1]:
        index = np.hstack([index, index[:, :1]])
    pairs = []
    for a, b in (
        (index[:, :-1], index[:, 1:]),
        (index[:-1, :], index[1:, :]),
        (index[:-1, :-1], index[1:, 1:]),
        (index[:-1, 1:], index[1:, :-1]),
    ):
        a, b = a.reshape(-1), b.reshape(-1)
        ok = (a >= 0) & (b >= 0)
        pairs.append((a[ok], b[ok]))
    return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])


def knn_neighbourhoods(points: Array, k: int, max_distance: float, workers: int = -1) -> IntArray:
    """``(N, k)`` table of the k nearest points (self included) within ``max_distance``, −1 padded."""
    tree = cKDTree(points)
    k = min(k, len(points))
    dist, idx = tree.query(points, k=k, distance_upper_bound=max_distance, workers=workers)
    idx = np.asarray(idx, dtype=np.int64).reshape(len(points), k)
    idx[~np.isfinite(np.asarray(dist).reshape(len(points), k))] = -1
    return idx


@dataclass
class LocalPlanes:
    """The plane of each point's neighbourhood.

    Attributes:
        normal: ``(N, 3)`` unit local normals (sign arbitrary).
        mean: ``(N, 3)`` neighbourhood means m_i.
        rms: ``(N,)`` local residual rms ``sqrt(λ0 / K_i)``.
        eigenvalues: ``(N, 3)`` λ0 ≤ λ1 ≤ λ2 of the local scatter.
        count: ``(N,)`` neighbourhood sizes K_i.
    """

    normal: Array
    mean: Array
    rms: Array
    eigenvalues: Array
    count: IntArray


def sym3_eigen(S: Array) -> tuple[Array, Array]:
    """Eigenvalues ``(N, 3)`` ascending and the unit eigenvector ``(N, 3)`` of the smallest one.

    Closed form for symmetric 3×3 matrices ``(N, 3, 3)``: the trigonometric solution of the
    characteristic cubic (``λ = q + 2p cos(φ + 2πk/3)`` with ``q = tr S / 3``), then the eigenvector
    of λ0 as the largest cross product of two rows of ``S − λ0 I``. Accurate to ~1e-12 relative to
    ``λ2`` when λ0 is separated from λ1 (a plane); for isotropic S any unit vector is returned.
    """
    return sym3_eigen_parts(S[:, 0, 0], S[:, 1, 1], S[:, 2, 2], S[:, 0, 1], S[:, 0, 2], S[:, 1, 2])


def sym3_eigen_parts(a00: Array, a11: Array, a22: Array, a01: Array, a02: Array,
                     a12: Array) -> tuple[Array, Array]:
    """:func:`sym3_eigen` from the six distinct entries of each matrix (arrays of shape ``(N,)``).

    (Written with in-place operations to spare temporaries; every value is computed by the same
    operations in the same order as the plain formulas in the comments.)
    """
    mul, sub = np.multiply, np.subtract
    q = a00 + a11
    q += a22
    q /= 3.0                                                  # q = (a00 + a11 + a22) / 3
    t = a01 * a01
    t += mul(a02, a02)
    t += mul(a12, a12)
    t *= 2.0                                                  # 2 p1, p1 = a01² + a02² + a12²
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = b00 * b00
    p += mul(b11, b11)
    p += mul(b22, b22)
    p += t
    p /= 6.0
    np.sqrt(p, out=p)                                         # p = sqrt((Σ b_ii² + 2 p1) / 6)
    ps = np.where(p > 0, p, 1.0)
    # det = b00 (b11 b22 − a12²) − a01 (a01 b22 − a12 a02) + a02 (a01 a12 − b11 a02)
    det = b11 * b22
    sub(det, mul(a12, a12, out=t), out=det)
    det *= b00
    u = a01 * b22
    sub(u, mul(a12, a02, out=t), out=u)
    u *= a01
    det -= u
    sub(mul(a01, a12, out=u), mul(b11, a02, out=t), out=u)
    u *= a02
    det += u
    ps **= 3
    ps *= 2.0
    det /= ps
    r = np.clip(det, -1.0, 1.0, out=det)                      # r = clip(det / (2 ps³), −1, 1)
    phi = np.arccos(r, out=r)
    phi /= 3.0
    p *= 2.0                                                  # 2p
    l2 = np.cos(phi, out=t)
    l2 *= p
    l2 += q                                                   # λ2 = q + 2p cos(φ)
    phi += 2.0 * np.pi / 3.0
    l0 = np.cos(phi, out=phi)
    l0 *= p
    l0 += q                                                   # λ0 = q + 2p cos(φ + 2π/3)
    l1 = mul(q, 3.0, out=q)
    l1 -= l0
    l1 -= l2                                                  # λ1 = 3q − λ0 − λ2
    m00, m11, m22 = sub(a00, l0, out=b00), sub(a11, l0, out=b11), sub(a22, l0, out=b22)
    # the three cross products of the rows of S − λ0 I: r0×r1, r0×r2, r1×r2; the longest one wins
    # (the first of equals, as argmax)
    c0 = (a01 * a12 - a02 * m11, a02 * a01 - m00 * a12, m00 * m11 - a01 * a01)
    c1 = (a01 * m22 - a02 * a12, a02 * a02 - m00 * m22, m00 * a12 - a01 * a02)
    c2 = (m11 * m22 - a12 * a12, a12 * a02 - a01 * m22, a01 * a12 - m11 * a02)

    def norm2(c: tuple[Array, Array, Array]) -> Array:
        n = c[0] * c[0]
        n += mul(c[1], c[1], out=p)
        n += mul(c[2], c[2], out=p)                           # (c0² + c1²) + c2²
        return n

    n0, n1, n2 = norm2(c0), norm2(c1), norm2(c2)
    use0 = (n0 >= n1) & (n0 >= n2)
    use1 = ~use0 & (n1 >= n2)
    nrm = np.where(use0, n0, np.where(use1, n1, n2))
    np.sqrt(nrm, out=nrm)
    degenerate = nrm <= 1e-300
    nrm[degenerate] = 1.0
    e0 = np.empty((len(q), 3))
    for k in range(3):
        np.divide(np.where(use0, c0[k], np.where(use1, c1[k], c2[k])), nrm, out=e0[:, k])
    e0[degenerate] = (0.0, 0.0, 1.0)
    return np.stack([l0, l1, l2], axis=1), e0


def _planes_from_moments(points: Array, count: Array, mean_rel: Array, S: Array) -> LocalPlanes:
    w, e0 = sym3_eigen(S)
    return _local_planes(points, count, mean_rel, w, e0)


def _local_planes(points: Array, count: Array, mean_rel: Array, w: Array, e0: Array) -> LocalPlanes:
    w = np.maximum(w, 0.0)
    k = np.maximum(count, 1)
    return LocalPlanes(
        normal=e0, mean=points + mean_rel, rms=np.sqrt(w[:, 0] / k), eigenvalues=w,
        count=np.asarray(count, dtype=np.int64),
    )


def local_planes(points: Array, neighbours: IntArray) -> LocalPlanes:
    """Batched PCA of every neighbourhood (moments taken about the point itself, then centred)."""
    mask = neighbours >= 0
    q = points[np.where(mask, neighbours, 0)] - points[:, None, :]
    q *= mask[:, :, None]
    count = mask.sum(axis=1)
    k = np.maximum(count, 1)[:, None]
    total = q.sum(axis=1)
    mean_rel = total / k
    S = np.matmul(np.swapaxes(q, 1, 2), q) - np.einsum("ni,nj->nij", total, mean_rel)
    return _planes_from_moments(points, count, mean_rel, S)


class GridMoments:
    """Integral images of the point moments of an organized scan: any window's sums in O(1).

    Channels: count, ``Σq`` (3) and ``Σqqᵀ`` (6) with ``q = p − o`` about the scan's mean point
    ``o`` (so the sums stay small); a ``w × w`` window's sums are four lookups of the integral
    image, so local planes at several window sizes cost one pass over the grid plus O(1) per point.
    """

    def __init__(self, points: Array, index: IntArray):
        self.points = points
        self.index = index
        self.rows, self.cols = index.shape
        flat = index.reshape(-1)
        cells = np.flatnonzero(flat >= 0)
        self.origin = points.mean(axis=0) if len(points) else np.zeros(3)
        at = flat[cells]
        qT = np.stack([points[:, k][at] - self.origin[k] for k in range(3)])
        # channel-first (10, rows + 1, cols + 1): a window's sums are four column gathers
        g = np.zeros((10, self.rows * self.cols))
        g[0, cells] = 1.0
        g[1:4, cells] = qT
        for c, (a, b) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), start=4):
            g[c, cells] = qT[a] * qT[b]
        integral = np.zeros((10, self.rows + 1, self.cols + 1))
        np.cumsum(g.reshape(10, self.rows, self.cols), axis=1, out=integral[:, 1:, 1:])
        np.cumsum(integral[:, 1:, 1:], axis=2, out=integral[:, 1:, 1:])
        self.integral = integral
        self.where = cell_of_points(index)

    def planes(self, window: int, subset: IntArray | None = None) -> LocalPlanes:
        """Local planes of the ``window × window`` windows around the points ``subset`` (all)."""
        ids = np.arange(len(self.points)) if subset is None else np.asarray(subset, dtype=np.int64)
        r = window // 2
        ri, ci = np.divmod(self.where[ids], self.cols)
        r0, r1 = np.maximum(ri - r, 0), np.minimum(ri + r + 1, self.rows)
        c0, c1 = np.maximum(ci - r, 0), np.minimum(ci + r + 1, self.cols)
        stride = self.cols + 1
        r0, r1 = r0 * stride, r1 * stride
        I = self.integral.reshape(10, -1)
        box = (np.take(I, r1 + c1, axis=1) - np.take(I, r0 + c1, axis=1) - np.take(I, r1 + c0, axis=1)
               + np.take(I, r0 + c0, axis=1))
        count = np.rint(box[0])
        k = np.maximum(count, 1.0)
        total = box[1:4]
        mean = total / k
        sec = [box[c] - total[a] * mean[b]
               for c, (a, b) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), start=4)]
        p = np.take(self.points, ids, axis=0)
        # sec rows: xx, xy, xz, yy, yz, zz
        w, e0 = sym3_eigen_parts(sec[0], sec[3], sec[5], sec[1], sec[2], sec[4])
        return _local_planes(p, count, mean.T + self.origin - p, w, e0)


def grid_local_planes(
    points: Array, index: IntArray, window: int, subset: IntArray | None = None
) -> LocalPlanes:
    """:func:`local_planes` over ``window × window`` grid windows (see :class:`GridMoments`).

    Moments are centred per window: ``S = Σ qqᵀ − (Σq)(Σq)ᵀ / K``. With ``subset`` (point
    indices) only those points' planes are solved.
    """
    return GridMoments(points, index).planes(window, subset)


def cell_of_points(index: IntArray) -> IntArray:
    """Flat grid cell of every point (the inverse of :func:`grid_index`)."""
    flat = index.reshape(-1)
    cells = np.flatnonzero(flat >= 0)
    where = np.empty(len(cells), dtype=np.int64)
    where[flat[cells]] = cells
    return where


def grid_neighbours_of(
    index: IntArray, ids: IntArray, window: int = 3, where: IntArray | None = None
) -> IntArray:
    """``(len(ids), window²)`` grid-window neighbour table of the points ``ids`` only (−1 padded).

    ``where`` is :func:`cell_of_points` of ``index`` when already known.
    """
    r = window // 2
    rows, cols = index.shape
    where = cell_of_points(index) if where is None else where
    # one gather from the grid padded by r cells of −1 on every side
    width = cols + 2 * r
    padded = np.full((rows + 2 * r, width), -1, dtype=np.int64)
    padded[r:r + rows, r:r + cols] = index
    ri, ci = np.divmod(where[ids], cols)
    offs = np.arange(-r, r + 1)
    step = (offs[:, None] * width + offs[None, :]).reshape(1, -1)
    return np.take(padded.reshape(-1), ((ri + r) * width + (ci + r))[:, None] + step)
