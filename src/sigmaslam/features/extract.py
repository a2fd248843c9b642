"""Plane extraction from one scan: planar segments (walls, ground, façades) in, clutter out.

The steps of :meth:`PlaneExtractor.extract` (each a function below, all vectorized over points):

1. **neighbourhoods**: a ``w × w`` grid window when the scan is organized (scanner order), widened
   (``2w−1``, ``4w−3``) where the points are so dense that it cannot fix a normal, narrowed to
   3 × 3 where it straddles the edge of a small far plane; else the K nearest points (kd-tree);
2. **local planes**: batched PCA of every neighbourhood gives a local normal and residual rms;
   the range noise σ_r(r) is :attr:`ExtractionSettings.range_noise` or estimated from the local rms;
3. **region growing** as connected components of the graph whose edges join neighbouring planar
   points with nearly parallel normals that lie on each other's local plane;
4. **splitting**: a segment that is not one plane — too thick, or bent (a quadratic explains its
   residuals: ground patches meeting at a slope change, two planes joined through a shallow
   edge) — is cut into planes by a deterministic hypothesise-and-verify search over its own local
   planes (RANSAC-like, refined by least squares, kept connected);
5. **growing**: unassigned points next to a segment and on its plane join it;
6. **merging** of segments of the same plane that touch (a wall cut by an occluder or a scan seam);
7. **trimming, fitting and rejection**: points off their segment's plane are dropped, each
   segment gets its least-squares plane (:mod:`sigmaslam.features.fit`), and small, thick, curved
   or thin-and-elongated segments (tree crowns, car cabins, poles, trunks, scan-line streaks) are
   rejected;
8. **features**: normal oriented toward the sensor (d > 0), centroid, scatter, convex hull on the
   plane, rms and the ``(n, d)`` covariance (``docs/architecture.md``, "Planes") as
   :class:`PlaneFeature`.

Noise-dependent thresholds are multiples of σ_⊥, the range noise projected on the surface normal
(:mod:`sigmaslam.features.noise`).

The paper (§4.2) uses the extraction of its reference [10]; this module is sigmaslam's own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..datasets.scan import Scan
from ..datasets.sensor import SensorNoise
from ..errors import ParameterError
from .fit import (
    PlaneFit,
    adjusted_planes,
    fit_plane,
    fit_planes_labelled,
    fit_planes_weighted,
    noise_scatter,
    normal_noise_variance,
    orient_toward_origin,
    plane_covariance,
    plane_covariance_heteroscedastic,
)
from .hull import hull_candidates
from .neighbourhoods import (
    GridMoments,
    LocalPlanes,
    grid_index,
    grid_neighbours_of,
    knn_neighbourhoods,
    local_planes,
    wrapping_axes,
)
from .noise import RangeNoise
from .plane import PlaneFeature

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: flatness and merge tests use at most this many (evenly spread) points of a segment
MAX_TEST_POINTS = 3000
#: the gap between two segments is measured on at most this many (evenly spread) points of each
MAX_GAP_POINTS = 2000


def _bounds(p: Array) -> tuple[Array, Array]:
    return p.min(axis=0), p.max(axis=0)


def _thin(ids: IntArray, at_most: int) -> IntArray:
    """An even subsample of at most ``at_most`` of ``ids`` (all of them when fewer)."""
    if len(ids) <= at_most:
        return ids
    return ids[np.linspace(0, len(ids) - 1, at_most).astype(np.int64)]


@dataclass(frozen=True)
class ExtractionSettings:
    """Settings of the plane extractor (lengths in metres, angles in degrees).

    Distances that depend on the sensor's noise are multiples of σ_⊥, the point scatter across a
    surface (:mod:`sigmaslam.features.noise`): the range noise ``σ_r(r)`` projected onto the
    surface normal, floored at ``min_noise``. ``σ_r(r) = range_noise + range_noise_per_metre · r``
    when ``range_noise`` is given, else estimated per scan in ``noise_bands`` range bands as the
    ``noise_quantile`` of the local residual rms over ``|nᵀu|``.

    Attributes:
        window: organized scans: side of the grid window for local normals (odd); where the
            normal's angular uncertainty ``σ_⊥ / sqrt(λ1)`` exceeds ``max_normal_error`` the
            window is widened to ``2w − 1`` and ``4w − 3`` (close to the sensor, points are dense).
        max_normal_error: largest acceptable local normal uncertainty (degrees) before widening.
        k_neighbours: unorganized clouds: neighbours per point for local normals.
        max_neighbour_distance: unorganized clouds: farthest neighbour considered.
        range_noise: the laser's range noise σ_r at zero range (m), or None to estimate σ_r(r) from
            the scan. When given it also sets the (n, d) covariance (σ² = mean of σ_⊥²); when
            None the covariance uses the fit residuals (σ² = λ0/(N − 3)).
        range_noise_per_metre: growth of σ_r with range when ``range_noise`` is given.
        noise_quantile: quantile of ``rms / |nᵀu|`` used as σ_r when ``range_noise`` is None ...
        noise_bands: ... in this many range bands.
        min_noise: lower bound on σ_⊥ (m); it also absorbs the unevenness of real surfaces.
        local_rms_factor: a point is planar when its local rms ≤ factor · σ_⊥ ...
        min_local_spread: ... and its neighbourhood is not a line: λ1/λ2 ≥ this (k nearest
            points: a metric neighbourhood that thin is a scan line) ...
        grid_min_local_spread: ... or this for grid windows, only a guard against numerically
            degenerate ones: a grid window's aspect ratio is the sensor's, not the surface's (on
            a 16-ring lidar a ground window spans metres across rings and centimetres along
            them, λ1/λ2 ≈ 1e-4), so there whether it fixes a normal is judged in units of the
            noise alone (``σ_⊥ / sqrt(λ1)``, :func:`planar_points`).
        edge_angle: neighbouring planar points are joined when their normals differ by less ...
        edge_distance_factor: ... and each lies within factor · σ_⊥ of the other's local plane.
        max_rms_factor: a segment is one plane when its fit rms ≤ factor · σ_⊥ (else it is split).
        inlier_factor: splitting and growing: a point is on a plane within factor · σ_⊥.
        max_planes_per_segment: splitting stops after this many planes per segment.
        merge_angle: segments merge when their normals differ by less than this ...
        merge_offset: ... each centroid lies within this distance of the other's plane ...
        merge_gap: ... and their points come within this distance of each other.
        grow_iterations: rounds of attaching unassigned neighbouring points to segments.
        min_points: smallest segment kept.
        min_area: smallest convex-hull area kept (m²). 0.75 would keep the hall world's crate
            faces (0.8 m²) but moved the three real 3DTK indoor scans 0.48 m off their odometry.
        min_width: smallest in-plane width kept, ``sqrt(12 λ1 / N)`` (m): rejects poles and streaks.
        max_bending: largest share of a segment's residual variance that a quadratic surface in
            plane coordinates may explain: more means a curved surface (a tree crown, a car's
            cabin), rejected or split ...
        max_bending_amplitude: ... when the quadratic's part also exceeds this many σ_⊥ (rms).
        max_incidence: a segment is kept only if some of its rays meet its plane at less than this
            angle from the normal (degrees): ``|d| ≥ cos(max_incidence) · r_min``, ``r_min`` its
            nearest point's range. A segment every ray grazes lies on the sensor's own ray fan:
            two image columns at the edge of a depth image along a wall seen edge-on fit the
            plane of those columns' rays (through the sensor, ``d ≈ 0``), not the wall. 90
            turns the test off.
    """

    window: int = 5
    max_normal_error: float = 3.0
    k_neighbours: int = 16
    max_neighbour_distance: float = 1.5
    range_noise: float | None = None
    range_noise_per_metre: float = 0.0
    noise_quantile: float = 0.25
    noise_bands: int = 8
    min_noise: float = 0.005
    local_rms_factor: float = 2.0
    min_local_spread: float = 0.002
    grid_min_local_spread: float = 1e-5
    edge_angle: float = 12.0
    edge_distance_factor: float = 3.0
    max_rms_factor: float = 1.6
    inlier_factor: float = 3.0
    max_planes_per_segment: int = 8
    merge_angle: float = 6.0
    merge_offset: float = 0.15
    merge_gap: float = 1.0
    grow_iterations: int = 2
    min_points: int = 40
    min_area: float = 1.0
    min_width: float = 0.3
    max_bending: float = 0.3
    max_bending_amplitude: float = 0.7
    max_incidence: float = 88.0

    def __post_init__(self) -> None:
        if self.window < 3 or self.window % 2 == 0:
            raise ParameterError(f"ExtractionSettings.window must be an odd integer >= 3, got {self.window}")
        if self.k_neighbours < 4:
            raise ParameterError(f"ExtractionSettings.k_neighbours must be >= 4, got {self.k_neighbours}")
        if self.min_points < 3:
            raise ParameterError(f"ExtractionSettings.min_points must be >= 3, got {self.min_points}")
        if not 0.0 <= self.grid_min_local_spread <= 1.0 or not 0.0 <= self.min_local_spread <= 1.0:
            raise ParameterError(
                "ExtractionSettings.min_local_spread and grid_min_local_spread must be in [0, 1]")
        for name in ("max_neighbour_distance", "edge_angle", "edge_distance_factor", "max_rms_factor",
                     "inlier_factor", "merge_angle", "merge_offset", "local_rms_factor",
                     "min_noise"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ParameterError(f"ExtractionSettings.{name} must be a positive number, got {v}")
        if self.noise_bands < 1 or self.range_noise_per_metre < 0:
            raise ParameterError("ExtractionSettings.noise_bands must be >= 1 and range_noise_per_metre >= 0")
        if self.range_noise is not None and not self.range_noise > 0:
            raise ParameterError(
                f"ExtractionSettings.range_noise must be positive or None, got {self.range_noise}")
        if not 0.0 < self.max_bending <= 1.0:
            raise ParameterError(f"ExtractionSettings.max_bending must be in (0, 1], got {self.max_bending}")
        if not 0.0 < self.max_incidence <= 90.0:
            raise ParameterError(f"ExtractionSettings.max_incidence must be in (0, 90] degrees, got "
                                 f"{self.max_incidence}")
        if not 0.0 < self.noise_quantile < 1.0:
            raise ParameterError(
                f"ExtractionSettings.noise_quantile must be in (0, 1), got {self.noise_quantile}")

    def to_dict(self) -> dict:
        """The parameters as a plain dict (for result files)."""
        return asdict(self)


# --- step 1-2: neighbourhoods, local planes, noise scale ------------------------------------------

def range_noise(points: Array, local: LocalPlanes, params: ExtractionSettings, full: int) -> RangeNoise:
    """The :class:`RangeNoise` of the scan: from the parameters, or estimated from the local planes."""
    if params.range_noise is not None:
        return RangeNoise.given(points, params.range_noise, params.range_noise_per_metre, params.min_noise)
    return RangeNoise.estimate(points, local, full, params.noise_quantile, params.noise_bands,
                               params.min_noise)


def widen_dense_windows(
    moments: GridMoments, local: LocalPlanes, noise: RangeNoise, params: ExtractionSettings,
) -> LocalPlanes:
    """Replace the local plane by a wider window's where the normal is too uncertain.

    The angular uncertainty of a local normal is about ``σ_⊥ / sqrt(λ1)`` (the plane covariance of
    ``docs/architecture.md``, "Planes", with the window's scatter); where it exceeds
    ``max_normal_error`` the window grows to ``2w − 1``, then ``4w − 3`` grid cells.
    """
    limit = np.tan(np.radians(params.max_normal_error))
    weak = np.flatnonzero(noise.along(local.normal) > limit * np.sqrt(local.eigenvalues[:, 1]))
    for k, window in enumerate((2 * params.window - 1, 4 * params.window - 3)):
        if k > 0:  # only the windows widened last time can still be weak: the others did not change
            weak = weak[noise.along(np.take(local.normal, weak, axis=0), weak)
                        > limit * np.sqrt(local.eigenvalues[weak, 1])]
        if len(weak) == 0:
            break
        wide = moments.planes(window, subset=weak)
        for name in ("normal", "mean", "rms", "eigenvalues", "count"):
            getattr(local, name)[weak] = getattr(wide, name)
    return local


def narrow_at_edges(
    moments: GridMoments, local: LocalPlanes, noise: RangeNoise, params: ExtractionSettings,
) -> LocalPlanes:
    """Use the 3 × 3 window where the ``w × w`` one is not planar but the small one is.

    Far from the sensor a wide window spans metres and straddles the edges of small planes; the
    3 × 3 window still fits them (it needs 6 of its 9 cells).
    """
    if params.window <= 3:
        return local
    bad = np.flatnonzero(~planar_points(local, noise.along(local.normal), params, grid=True))
    if len(bad) == 0:
        return local
    small = moments.planes(3, subset=bad)
    ok = planar_points(small, noise.along(small.normal, bad), params, grid=True) & (small.count >= 6)
    for name in ("normal", "mean", "rms", "eigenvalues", "count"):
        getattr(local, name)[bad[ok]] = getattr(small, name)[ok]
    return local


def planar_points(local: LocalPlanes, sigma: Array, params: ExtractionSettings,
                  grid: bool = False) -> NDArray[np.bool_]:
    """Points whose neighbourhood is a plane: thin (rms ≤ factor · σ_⊥, ``sigma``) and not a line.

    Not a line: ``λ1/λ2 ≥ min_local_spread`` (``grid_min_local_spread`` for grid windows,
    ``grid``) and the normal is fixed to within twice
    ``max_normal_error`` (``σ_⊥ / sqrt(λ1)``), which lets elongated windows on walls seen at a
    grazing angle count while the points of a single scan line do not.
    """
    w = local.eigenvalues
    floor = params.grid_min_local_spread if grid else params.min_local_spread
    spread = w[:, 1] >= floor * np.maximum(w[:, 2], 1e-300)
    fixed = sigma <= np.tan(np.radians(2.0 * params.max_normal_error)) * np.sqrt(w[:, 1])
    return (local.count >= 4) & (local.rms <= params.local_rms_factor * sigma) & spread & fixed


# --- step 3: region growing -----------------------------------------------------------------------

def coplanar_edges(
    points: Array, local: LocalPlanes, planar: NDArray[np.bool_], i: IntArray, j: IntArray,
    sigma: Array, params: ExtractionSettings,
) -> tuple[IntArray, IntArray]:
    """The candidate pairs ``(i, j)`` that join two planar points of one smooth planar surface."""
    ok = planar[i] & planar[j]
    i, j = i[ok], j[ok]
    cos_min = np.cos(np.radians(params.edge_angle))
    ni, nj = local.normal[i], local.normal[j]
    par = np.abs(np.einsum("ki,ki->k", ni, nj)) >= cos_min
    tol = params.edge_distance_factor * np.maximum(sigma[i], sigma[j])
    dij = np.abs(np.einsum("ki,ki->k", ni, points[j] - local.mean[i]))
    dji = np.abs(np.einsum("ki,ki->k", nj, points[i] - local.mean[j]))
    keep = par & (dij <= tol) & (dji <= tol)
    return i[keep], j[keep]


def grid_coplanar_edges(
    points: Array, local: LocalPlanes, planar: NDArray[np.bool_], index: IntArray,
    wrap: tuple[bool, bool], sigma: Array, params: ExtractionSettings,
) -> tuple[IntArray, IntArray]:
    """:func:`coplanar_edges` of the :func:`grid_edges` pairs, computed on the grid itself.

    The per-point quantities are laid out on the grid once and each neighbour direction compares
    two shifted views of it, so no per-edge gathers are needed; the pairs and their order are
    those of ``coplanar_edges(points, local, planar, *grid_edges(index, wrap), sigma, params)``
    (the dot products are summed in the order numpy's ``einsum`` uses there, ``(x0 + x2) + x1``,
    so even the rounding is the same).
    """
    if wrap[0]:
        index = np.vstack([index, index[:1]])
    if wrap[1]:
        index = np.hstack([index, index[:, :1]])
    valid = index >= 0
    at = np.maximum(index, 0)
    ok = valid & planar[at]
    n = [local.normal[:, k][at] for k in range(3)]
    m = [local.mean[:, k][at] for k in range(3)]
    q = [points[:, k][at] for k in range(3)]
    s = sigma[at]
    cos_min = np.cos(np.radians(params.edge_angle))
    out_i, out_j = [], []
    whole, head, tail = slice(None), slice(None, -1), slice(1, None)
    for a, b in (((whole, head), (whole, tail)), ((head, whole), (tail, whole)),
                 ((head, head), (tail, tail)), ((head, tail), (tail, head))):
        na, nb = [c[a] for c in n], [c[b] for c in n]
        par = np.abs((na[0] * nb[0] + na[2] * nb[2]) + na[1] * nb[1]) >= cos_min
        tol = params.edge_distance_factor * np.maximum(s[a], s[b])
        dij = np.abs((na[0] * (q[0][b] - m[0][a]) + na[2] * (q[2][b] - m[2][a]))
                     + na[1] * (q[1][b] - m[1][a]))
        dji = np.abs((nb[0] * (q[0][a] - m[0][b]) + nb[2] * (q[2][a] - m[2][b]))
                     + nb[1] * (q[1][a] - m[1][b]))
        keep = ok[a] & ok[b] & par & (dij <= tol) & (dji <= tol)
        out_i.append(index[a][keep])
        out_j.append(index[b][keep])
    return np.concatenate(out_i), np.concatenate(out_j)


def adjacency(n_points: int, i: IntArray, j: IntArray) -> csr_matrix:
    """Sparse adjacency matrix of the edges ``(i, j)``, one entry per edge: read as an undirected
    graph (``connected_components(..., directed=False)`` joins both ways), so it is not
    symmetrized."""
    return csr_matrix((np.ones(len(i)), (i, j)), shape=(n_points, n_points))


def grow_regions(graph: csr_matrix, min_points: int) -> IntArray:
    """Labels ``0..M−1`` of the connected components with at least ``min_points`` points, else −1."""
    _, comp = connected_components(graph, directed=False)
    sizes = np.bincount(comp)
    big = np.flatnonzero(sizes >= min_points)
    remap = np.full(len(sizes), -1, dtype=np.int64)
    remap[big[np.argsort(-sizes[big], kind="stable")]] = np.arange(len(big))
    return remap[comp]


# --- step 4: splitting thick segments -------------------------------------------------------------

def _segment_graph(edges: tuple[IntArray, IntArray], members: IntArray) -> tuple[IntArray, IntArray]:
    """The edges of one segment as positions in its (sorted) ``members``, ordered by the first end."""
    li, lj = np.searchsorted(members, edges[0]), np.searchsorted(members, edges[1])
    order = np.argsort(li, kind="stable")
    return li[order], lj[order].astype(np.int32)  # int32 columns, as scipy.sparse.csgraph takes them


def _largest_component(graph: tuple[IntArray, IntArray], n: int, inside: IntArray) -> IntArray:
    """The positions (sorted) forming the largest connected piece of ``graph`` among ``inside``.

    ``graph`` is a :func:`_segment_graph` over ``n`` positions and ``inside`` sorted positions;
    of equal pieces the one holding the smallest position wins (``connected_components`` numbers
    the pieces in the order of their first node, and the positions outside are isolated nodes).
    """
    li, lj = graph
    mask = np.zeros(n, dtype=bool)
    mask[inside] = True
    keep = mask[li] & mask[lj]
    indptr = np.zeros(n + 1, dtype=np.int32)
    indptr[1:] = np.cumsum(np.bincount(li[keep], minlength=n))
    sub = csr_matrix((np.ones(int(indptr[-1])), lj[keep], indptr), shape=(n, n))
    _, comp = connected_components(sub, directed=False)
    c = comp[inside]
    return inside[c == np.argmax(np.bincount(c))]


def _on_plane(p: Array, sigma_r: Array, beam: Array, normal: Array, offset: float, floor: float,
              factor: float) -> NDArray[np.bool_]:
    """``|nᵀp + d| ≤ factor · σ_⊥`` for the points ``p`` of range noise ``sigma_r`` and beams ``beam``
    (:meth:`RangeNoise.along` on the points' already gathered noise and beams)."""
    sigma = np.maximum(sigma_r * np.abs(np.einsum("ni,ni->n", np.broadcast_to(normal, p.shape), beam)), floor)
    return np.abs(p @ normal + offset) <= factor * sigma


def split_segment(
    points: Array, local: LocalPlanes, edges: tuple[IntArray, IntArray], members: IntArray,
    noise: RangeNoise, params: ExtractionSettings, n_hypotheses: int = 32,
) -> list[IntArray]:
    """Cut one segment into planes: hypothesise-and-verify over its own local planes.

    Repeatedly: score ``n_hypotheses`` local planes (evenly spread over the remaining points) by
    their inlier count (``|nᵀ(p − m)| ≤ inlier_factor · σ_⊥``, counted on an even subsample of at
    most :data:`MAX_TEST_POINTS` points), refine the best by two least-squares refits on its
    inliers, keep the largest connected piece of the inliers as a plane, remove it.
    Deterministic: no random sampling. ``members`` is sorted; ``edges`` are the segment's own.
    """
    n = len(members)
    graph = _segment_graph(edges, members)
    alive = np.ones(n, dtype=bool)
    rem = np.arange(n)  # positions in members of the remaining points
    planes: list[IntArray] = []
    while len(rem) >= params.min_points and len(planes) < params.max_planes_per_segment:
        remaining = members[rem]
        p = np.take(points, remaining, axis=0)
        seeds = remaining[np.linspace(0, len(remaining) - 1, min(n_hypotheses, len(remaining))).astype(int)]
        hn = np.take(local.normal, seeds, axis=0)
        hd = -np.einsum("mi,mi->m", hn, np.take(local.mean, seeds, axis=0))
        sample = np.linspace(0, len(remaining) - 1, min(MAX_TEST_POINTS, len(remaining))).astype(np.int64)
        sigma_r, beam = noise.sigma_r[remaining], np.take(noise.beam, remaining, axis=0)
        # votes: |p·n + d| ≤ inlier_factor · σ_⊥ (RangeNoise.across), evaluated in place
        dist = np.take(p, sample, axis=0) @ hn.T
        dist += hd
        np.abs(dist, out=dist)
        tol = np.take(beam, sample, axis=0) @ hn.T
        np.abs(tol, out=tol)
        tol *= sigma_r[sample, None]
        np.maximum(tol, noise.floor, out=tol)
        tol *= params.inlier_factor
        votes = np.less_equal(dist, tol).view(np.uint8)
        best = int(np.argmax(np.add.reduce(votes, axis=0, dtype=np.uint16)))  # ≤ MAX_TEST_POINTS
        normal, offset = hn[best], hd[best]
        for _ in range(2):
            inl = _on_plane(p, sigma_r, beam, normal, offset, noise.floor, params.inlier_factor)
            if np.count_nonzero(inl) < 3:
                break
            f = fit_plane(np.take(p, np.flatnonzero(inl), axis=0))
            normal, offset = f.normal[0], f.d[0]
        inl = _on_plane(p, sigma_r, beam, normal, offset, noise.floor, params.inlier_factor)
        if np.count_nonzero(inl) < params.min_points:
            break
        piece = _largest_component(graph, n, rem[inl])
        if len(piece) < params.min_points:
            break
        planes.append(members[piece])
        alive[piece] = False
        rem = np.flatnonzero(alive)
    return planes


def split_thick_segments(
    points: Array, local: LocalPlanes, edges: tuple[IntArray, IntArray], labels: IntArray,
    noise: RangeNoise,
    params: ExtractionSettings,
) -> IntArray:
    """Relabel so that every segment is one plane: thin (rms ≤ ``max_rms_factor · σ_⊥``) and flat.

    Flat: not :func:`is_bent`; a region bent along a shallow edge fails this before it gets thick.
    """
    return _split(points, local, edges, labels, noise, params)[0]


def _split(
    points: Array, local: LocalPlanes, edges: tuple[IntArray, IntArray], labels: IntArray,
    noise: RangeNoise, params: ExtractionSettings,
) -> tuple[IntArray, PlaneFit | None]:
    """:func:`split_thick_segments`, and the fits of the returned segments (None when there are
    none)."""
    n_labels = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    if n_labels == 0:
        return labels, None
    fits = fit_planes_labelled(points, labels, n_labels)
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(n_labels + 1))
    seg_sigma = noise.of_segments(labels, fits.normal)
    thick = fits.rms > params.max_rms_factor * seg_sigma
    for m in np.flatnonzero(~thick):
        # bending() judges an even subsample of at most MAX_TEST_POINTS: gather only those
        thick[m] = is_bent(np.take(points, _thin(order[starts[m]:starts[m + 1]], MAX_TEST_POINTS), axis=0),
                           fits, m, seg_sigma[m], params)
    if not np.any(thick):
        return labels, fits
    out = labels.copy()
    next_label = n_labels
    ei, ej = edges
    same = (labels[ei] == labels[ej]) & (labels[ei] >= 0) & thick[np.maximum(labels[ei], 0)]
    ei, ej = ei[same], ej[same]
    by_label = np.argsort(labels[ei], kind="stable")
    ei, ej = ei[by_label], ej[by_label]
    edge_starts = np.searchsorted(labels[ei], np.arange(n_labels + 1))
    for s in np.flatnonzero(thick):
        members = order[starts[s]:starts[s + 1]]
        out[members] = -1
        own = (ei[edge_starts[s]:edge_starts[s + 1]], ej[edge_starts[s]:edge_starts[s + 1]])
        for piece in split_segment(points, local, own, members, noise, params):
            out[piece] = next_label
            next_label += 1
    compact, old_of_new = _compact(out)
    piece = old_of_new >= n_labels  # the thick segments are gone, their pieces are new
    return compact, _refit(points, compact, len(old_of_new), fits.take(np.minimum(old_of_new, n_labels - 1)),
                           piece)


def compact_labels(labels: IntArray) -> IntArray:
    """Renumber labels ``≥ 0`` to ``0..M−1`` by decreasing size; negatives stay −1."""
    return _compact(labels)[0]


def _compact(labels: IntArray) -> tuple[IntArray, IntArray]:
    """:func:`compact_labels` and, for each new label, the old label it was."""
    pos = labels >= 0
    if not np.any(pos):
        return np.full_like(labels, -1), np.zeros(0, dtype=np.int64)
    sizes = np.bincount(labels[pos])
    used = np.flatnonzero(sizes)
    old_of_new = used[np.argsort(-sizes[used], kind="stable")]
    remap = np.full(len(sizes), -1, dtype=np.int64)
    remap[old_of_new] = np.arange(len(used))
    out = np.full_like(labels, -1)
    out[pos] = remap[labels[pos]]
    return out, old_of_new


def _refit(points: Array, labels: IntArray, n_labels: int, fits: PlaneFit,
           changed: NDArray[np.bool_]) -> PlaneFit:
    """``fit_planes_labelled(points, labels, n_labels)`` when ``fits`` (``n_labels`` planes) already
    holds the fits of the segments not ``changed``: only the changed ones are fitted again (a
    segment's fit depends on its own points only, so the result is the same to the bit)."""
    if not np.any(changed):
        return fits
    pos = labels >= 0
    lab = np.where(pos & changed[np.where(pos, labels, 0)], labels, -1)
    new = fit_planes_labelled(points, lab, n_labels)
    c1, c2 = changed[:, None], changed[:, None, None]
    return PlaneFit(
        normal=np.where(c1, new.normal, fits.normal), d=np.where(changed, new.d, fits.d),
        centroid=np.where(c1, new.centroid, fits.centroid), scatter=np.where(c2, new.scatter, fits.scatter),
        eigenvalues=np.where(c1, new.eigenvalues, fits.eigenvalues),
        eigenvectors=np.where(c2, new.eigenvectors, fits.eigenvectors),
        n_points=np.where(changed, new.n_points, fits.n_points), rms=np.where(changed, new.rms, fits.rms),
    )


# --- step 6: merging ------------------------------------------------------------------------------

def _segment_bounds(points: Array, labels: IntArray, order: IntArray, starts: IntArray,
                    members: dict[int, IntArray]) -> dict[int, tuple[Array, Array]]:
    """:func:`_bounds` of the points of each segment in ``members`` (``order``: the points by label,
    stably; ``starts``: where each label begins in it); by ``reduceat`` over all segments at once
    when none is empty."""
    first = int(starts[0])
    if len(starts) < 2 or np.any(np.diff(starts) == 0):
        return {k: _bounds(np.take(points, v, axis=0)) for k, v in members.items()}
    at = starts[:-1] - first
    cols = [points[:, k][order[first:]] for k in range(3)]
    lo = np.stack([np.minimum.reduceat(c, at) for c in cols], axis=1)
    hi = np.stack([np.maximum.reduceat(c, at) for c in cols], axis=1)
    return {k: (lo[k], hi[k]) for k in members}


def _come_close(pa: Array, pb: Array, box_a: tuple[Array, Array], box_b: tuple[Array, Array],
                gap: float) -> bool:
    """Whether a point of ``pb`` has a point of ``pa`` within ``gap`` (a ``cKDTree`` nearest-point
    query bounded by ``gap``); ``box_a``, ``box_b`` hold the points' bounds.

    Only the points inside the other set's bounds widened by a little more than ``gap`` can be
    within ``gap`` of it, so the tree and the query are restricted to those; and a close pair
    among a few of them settles it (the full query would find that one or a closer one).
    """
    reach = gap * (1.0 + 1e-6) + 1e-9
    near_a = pa[np.all((pa >= box_b[0] - reach) & (pa <= box_b[1] + reach), axis=1)]
    if len(near_a) == 0:
        return False
    near_b = pb[np.all((pb >= box_a[0] - reach) & (pb <= box_a[1] + reach), axis=1)]
    if len(near_b) == 0:
        return False
    # a pair found among even subsamples first (a pair within gap is one for the full query too)
    few_a, few_b = near_a[::max(1, len(near_a) // 128)], near_b[::max(1, len(near_b) // 128)]
    if np.any(np.isfinite(cKDTree(few_a).query(few_b, k=1, distance_upper_bound=gap)[0])):
        return True
    dist, _ = cKDTree(near_a).query(near_b, k=1, distance_upper_bound=gap)
    return bool(np.any(np.isfinite(dist)))


def merge_coplanar_segments(
    points: Array, labels: IntArray, noise: RangeNoise, params: ExtractionSettings,
) -> IntArray:
    """Merge segments of one plane that touch: nearly parallel and coplanar, within ``merge_gap``.

    Candidate pairs (normals within ``merge_angle``, centroids within ``merge_offset`` of the other
    plane) are tested closest-in-angle first; a merge is kept only when the union still fits one
    plane (rms ≤ ``max_rms_factor`` times the union's σ_⊥, and flat: :func:`bending` at most
    ``max_bending``), which is the decisive test.
    """
    return _merge(points, labels, noise, params)[0]


def _merge(points: Array, labels: IntArray, noise: RangeNoise,
           params: ExtractionSettings) -> tuple[IntArray, PlaneFit | None]:
    """:func:`merge_coplanar_segments`, and the fits of the returned segments (None when there are
    none)."""
    n_labels = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    if n_labels == 0:
        return labels, None
    fits = fit_planes_labelled(points, labels, n_labels)
    if n_labels < 2:
        return labels, fits
    cosang = np.abs(fits.normal @ fits.normal.T)
    off = np.abs(fits.centroid @ fits.normal.T + fits.d[None, :])  # off[a, b]: centroid a to plane b
    tol = params.merge_offset
    cand = (cosang >= np.cos(np.radians(params.merge_angle))) & (off <= tol) & (off.T <= tol)
    a_idx, b_idx = np.nonzero(np.triu(cand, 1))
    if len(a_idx) == 0:
        return labels, fits
    order = np.argsort(-cosang[a_idx, b_idx], kind="stable")
    order_all = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order_all], np.arange(n_labels + 1))
    members = {int(s): order_all[starts[s]:starts[s + 1]] for s in np.unique(np.concatenate([a_idx, b_idx]))}
    parent = np.arange(n_labels)

    def root(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    groups = {s: members[s] for s in members}
    boxes = _segment_bounds(points, labels, order_all, starts, members)
    for a, b in zip(a_idx[order], b_idx[order]):
        ra, rb = root(int(a)), root(int(b))
        if ra == rb:
            continue
        (lo_a, hi_a), (lo_b, hi_b) = boxes[int(a)], boxes[int(b)]
        if np.linalg.norm(np.maximum(0.0, np.maximum(lo_a - hi_b, lo_b - hi_a))) > params.merge_gap:
            continue  # their bounding boxes are already too far apart
        if not _come_close(np.take(points, _thin(members[int(a)], MAX_GAP_POINTS), axis=0),
                           np.take(points, _thin(members[int(b)], MAX_GAP_POINTS), axis=0),
                           (lo_a, hi_a), (lo_b, hi_b), params.merge_gap):
            continue
        union = np.concatenate([groups[ra], groups[rb]])
        test = union
        if len(test) > MAX_TEST_POINTS:  # an even subsample judges the union's fit well enough
            test = union[np.linspace(0, len(union) - 1, MAX_TEST_POINTS).astype(np.int64)]
        pt = np.take(points, test, axis=0)
        f = fit_plane(pt)
        union_sigma = noise.of_points(test, f.normal[0])
        if f.rms[0] > params.max_rms_factor * union_sigma:
            continue
        if is_bent(pt, f, 0, union_sigma, params):
            continue
        parent[rb] = ra
        groups[ra] = union
        del groups[rb]
    roots = np.array([root(s) for s in range(n_labels)])
    out = labels.copy()
    pos = out >= 0
    out[pos] = roots[out[pos]]
    compact, old_of_new = _compact(out)
    grew = np.zeros(n_labels, dtype=bool)
    grew[roots[roots != np.arange(n_labels)]] = True  # the segments that took in others
    changed = grew[old_of_new]
    return compact, _refit(points, compact, len(old_of_new), fits.take(old_of_new), changed)


# --- step 5: growing ------------------------------------------------------------------------------

def attach_neighbours(
    points: Array, neighbours: Callable[[IntArray], IntArray], labels: IntArray, noise: RangeNoise,
    params: ExtractionSettings, fits: PlaneFit | None = None,
) -> IntArray:
    """Give unassigned points a neighbouring segment's label when they lie on its plane.

    ``neighbours(ids)`` returns the neighbour table rows of the points ``ids``; ``fits``: the
    :func:`~sigmaslam.features.fit.fit_planes_labelled` of ``labels`` when already known.
    """
    out = labels.copy()
    changed = None
    for _ in range(params.grow_iterations):
        n_labels = int(out.max()) + 1 if out.size and out.max() >= 0 else 0
        if n_labels == 0:
            break
        free = np.flatnonzero(out < 0)
        if len(free) == 0:
            break
        nb = neighbours(free)
        nl = np.where(nb >= 0, out[np.maximum(nb, 0)], -1)
        has = nl >= 0
        any_lab = has.any(axis=1)
        free, nl, has = free[any_lab], nl[any_lab], has[any_lab]
        cand = nl[np.arange(len(free)), np.argmax(has, axis=1)]
        if fits is None or len(fits) != n_labels:
            fits = fit_planes_labelled(points, out, n_labels)
        elif changed is not None:  # only the segments that grew are fitted again
            fits = _refit(points, out, n_labels, fits, changed)
        nc = np.take(fits.normal, cand, axis=0)
        r = np.abs(np.einsum("ki,ki->k", nc, np.take(points, free, axis=0)) + fits.d[cand])
        ok = r <= params.inlier_factor * noise.along(nc, free)
        if not np.any(ok):
            break
        out[free[ok]] = cand[ok]
        changed = np.zeros(n_labels, dtype=bool)
        changed[cand[ok]] = True
    return out


# --- step 7-8: fitting, rejection, features -------------------------------------------------------

def trim_outliers(points: Array, labels: IntArray, noise: RangeNoise, params: ExtractionSettings,
                  rounds: int = 2) -> IntArray:
    """Drop the points farther than ``inlier_factor · σ_⊥`` from their segment's plane, refitting.

    Region growing and merging can carry a fringe of another surface along (the first cells past
    a shallow edge); trimming keeps each segment's fit to its own plane.
    """
    return _trim(points, labels, noise, params, rounds)[0]


def _trim(points: Array, labels: IntArray, noise: RangeNoise, params: ExtractionSettings,
          rounds: int = 2, fits: PlaneFit | None = None) -> tuple[IntArray, PlaneFit | None]:
    """:func:`trim_outliers`, and the fits of the returned segments (a segment's fit depends on
    its points only, not on its label; only the segments that lost points are fitted again), or
    None when there are none. ``fits``: those of ``labels`` when already known."""
    out = labels.copy()
    n_labels = int(out.max()) + 1 if out.size and out.max() >= 0 else 0
    if n_labels == 0:
        return compact_labels(out), None
    if fits is None or len(fits) != n_labels:
        fits = fit_planes_labelled(points, out, n_labels)
    changed = np.zeros(n_labels, dtype=bool)
    for k in range(rounds + 1):
        if k > 0:
            fits = _refit(points, out, n_labels, fits, changed)
        if k == rounds:
            break
        pos = np.flatnonzero(out >= 0)
        lab = out[pos]
        nl = np.take(fits.normal, lab, axis=0)
        r = np.abs(np.einsum("ki,ki->k", np.take(points, pos, axis=0), nl) + fits.d[lab])
        far = r > params.inlier_factor * noise.along(nl, pos)
        if not np.any(far):
            break
        out[pos[far]] = -1
        changed = np.zeros(n_labels, dtype=bool)
        changed[lab[far]] = True
    compact, old_of_new = _compact(out)
    return compact, fits.take(old_of_new)


def plane_hull(points: Array, fit: PlaneFit, m: int) -> tuple[Array, float]:
    """Convex hull of a segment in plane coordinates, lifted back onto the plane; and its area."""
    e1, e2 = fit.eigenvectors[m, :, 2], fit.eigenvectors[m, :, 1]
    c = fit.centroid[m]
    q = points - c
    u, v = q @ e1, q @ e2
    keep = hull_candidates(u, v)  # the hull of all points, from its possible vertices only
    uv = np.stack([u[keep], v[keep]], axis=1)
    try:
        hull = ConvexHull(uv)
    except (QhullError, ValueError):
        return np.empty((0, 3)), 0.0
    v = uv[hull.vertices]
    return c + v[:, :1] * e1 + v[:, 1:] * e2, float(hull.volume)


def is_bent(points: Array, fit: PlaneFit, m: int, sigma: float, params: ExtractionSettings) -> bool:
    """A curved segment: a quadratic explains more than ``max_bending`` of its residual variance
    and the explained part is larger than ``max_bending_amplitude · σ_⊥`` (rms).

    The amplitude condition spares real walls whose few-millimetre bow (scanner calibration) is
    a large share of an already small residual.
    """
    share = bending(points, fit, m)
    if share <= params.max_bending:
        return False
    return bool(np.sqrt(share) * fit.rms[m] > params.max_bending_amplitude * sigma)


def bending(points: Array, fit: PlaneFit, m: int) -> float:
    """Share of the residual variance of plane ``m`` that a quadratic surface explains.

    In plane coordinates ``(u, v)`` the residuals ``r = nᵀp + d`` are fitted by least squares with
    ``a + b u + c v + e u² + f uv + g v²``; noise on a true plane leaves about ``6/N`` of the
    variance to the quadratic, a curved surface much more.
    """
    if len(points) > MAX_TEST_POINTS:  # a statistic: an even subsample is enough
        points = points[np.linspace(0, len(points) - 1, MAX_TEST_POINTS).astype(np.int64)]
    c = fit.centroid[m]
    q = points - c
    u, v = q @ fit.eigenvectors[m, :, 2], q @ fit.eigenvectors[m, :, 1]
    r = q @ fit.normal[m]
    r = r - r.mean()
    total = float(r @ r)
    if total <= 0.0 or len(r) < 12:
        return 0.0
    scale = max(float(np.sqrt(np.mean(u * u + v * v))), 1e-12)
    u, v = u / scale, v / scale
    A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=1)
    G = A.T @ A
    b = A.T @ r
    try:
        coef = np.linalg.solve(G + 1e-12 * np.trace(G) * np.eye(6), b)
    except np.linalg.LinAlgError:
        return 0.0
    explained = float(coef @ b)  # ‖A coef‖² for the least-squares coef
    return min(max(explained / total, 0.0), 1.0)


def seen_not_edge_on(points: Array, order: IntArray, starts: IntArray, d: Array,
                     max_incidence: float) -> NDArray[np.bool_]:
    """Per segment (``order[starts[m]:starts[m+1]]`` its points), whether its nearest point sees
    the plane ``(n, d)`` at an incidence below ``max_incidence`` degrees: ``|d| ≥ cos(max_incidence)
    · r_min`` (the ray to a point p of the plane meets it at ``cos θ = |d| / ‖p‖``)."""
    if max_incidence >= 90.0:
        return np.ones(len(d), dtype=bool)
    sizes = np.diff(starts)
    nearest = np.full(len(d), np.inf)
    filled = sizes > 0
    if filled.any():
        r = np.sqrt(np.einsum("ij,ij->i", points, points))[order]
        nearest[filled] = np.minimum.reduceat(r, starts[:-1][filled])
    return np.abs(d) >= np.cos(np.radians(max_incidence)) * nearest


def segment_features(
    points: Array, labels: IntArray, noise: RangeNoise, params: ExtractionSettings,
    fits: PlaneFit | None = None, sensor: SensorNoise | None = None, flatness_probability: float = 0.999,
    weighted: bool = False, adjust: bool = False,
) -> list[PlaneFeature]:
    """Fit every segment, reject the unfit ones, and build the :class:`PlaneFeature` of the rest.

    ``fits``: the segments' :func:`~sigmaslam.features.fit.fit_planes_labelled` when already known.
    ``sensor``: the point noise model; with one, each plane's covariance comes from every point's
    variance along the plane's normal (the flatness test at ``flatness_probability``): the plain
    fit's covariance under that noise (:func:`~sigmaslam.features.fit.plane_covariance_heteroscedastic`),
    or with ``weighted`` the weighted fit's ``(n, d)`` and covariance
    (:func:`~sigmaslam.features.fit.fit_planes_weighted`); the extents (centroid, scatter, hull) stay
    those of the plain fit. ``adjust`` (plain fit with a sensor model): the ``(n, d)`` come from the
    scatter less the sensor noise's expected share (:func:`~sigmaslam.features.fit.adjusted_planes`),
    which removes the tilt that errors along oblique rays give the plain fit.
    """
    n_labels = int(labels.max()) + 1 if labels.size and labels.max() >= 0 else 0
    if n_labels == 0:
        return []
    if fits is None or len(fits) != n_labels:
        fits = fit_planes_labelled(points, labels, n_labels)
    fits = orient_toward_origin(fits)
    n = np.maximum(fits.n_points, 1)
    width = np.sqrt(12.0 * fits.eigenvalues[:, 1] / n)
    seg_sigma = noise.of_segments(labels, fits.normal)
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(n_labels + 1))
    ok = (
        (fits.n_points >= params.min_points)
        & (fits.rms <= params.max_rms_factor * seg_sigma)
        & (width >= params.min_width)
        & seen_not_edge_on(points, order, starts, fits.d, params.max_incidence)
    )
    normal, offset, scale = fits.normal, fits.d, np.full(n_labels, np.nan)
    if sensor is None:
        if params.range_noise is None:
            sigma2 = normal_noise_variance(fits)
        else:
            sigma2 = noise.of_segments(labels, fits.normal) ** 2
        cov = plane_covariance(fits, sigma2)
    else:
        if weighted:
            sigma2 = _point_variances(points, labels, fits, sensor)
            w = fit_planes_weighted(points, labels, len(fits), sigma2, flatness_probability)
            normal, offset, cov, scale = w.normal, w.d, w.covariance, w.noise_scale
        else:
            fit_labels, planes = labels, fits
            if adjust:
                planes = _adjusted(points, labels, n_labels, sensor, fits)
                fit_labels = _uncensored_labels(points, labels, planes, sensor)
                if fit_labels is not labels:
                    planes = _adjusted(points, fit_labels, n_labels, sensor)
            sigma2 = _point_variances(points, fit_labels, planes, sensor)
            cov, scale = plane_covariance_heteroscedastic(points, fit_labels, planes, sigma2,
                                                          flatness_probability)
            normal, offset = planes.normal, planes.d
    features: list[PlaneFeature] = []
    for m in np.flatnonzero(ok):
        idx = order[starts[m]:starts[m + 1]]
        pts = np.take(points, idx, axis=0)
        hull, area = plane_hull(pts, fits, m)
        if area < params.min_area or is_bent(pts, fits, m, seg_sigma[m], params):
            continue
        features.append(PlaneFeature(
            normal=normal[m].copy(), d=float(offset[m]), covariance=cov[m],
            centroid=fits.centroid[m].copy(), scatter=fits.scatter[m] / n[m], hull=hull,
            n_points=int(fits.n_points[m]), rms=float(fits.rms[m]), point_indices=idx.astype(np.int64),
            area=area, noise_scale=float(scale[m]),
        ))
    return features


#: smallest point standard deviation along a normal used as a weight (m): a lidar beam that grazes
#: a surface exactly has σ_n = 0 in the model without beam-angle noise
MIN_POINT_SIGMA = 1e-4


def _adjusted(points: Array, labels: IntArray, n_labels: int, sensor: SensorNoise,
              fits: PlaneFit | None = None) -> PlaneFit:
    """The planes of the segments ``labels`` fitted on the scatter less the sensor noise's share
    (:func:`~sigmaslam.features.fit.adjusted_planes`), oriented toward the sensor; ``fits``: their
    plain fits when already known (only their centroid and scatter are used)."""
    fits = fit_planes_labelled(points, labels, n_labels) if fits is None else fits
    return orient_toward_origin(adjusted_planes(fits, _noise_scatter(points, labels, n_labels, sensor)))


def _uncensored_labels(points: Array, labels: IntArray, planes: PlaneFit, sensor: SensorNoise) -> IntArray:
    """``labels`` without the pixels whose depth on their segment's plane exceeds the camera's
    uncensored depth (:meth:`~sigmaslam.datasets.sensor.DepthCameraNoise.uncensored_depth`), or
    ``labels`` itself when nothing is dropped (no depth limit, a lidar, or no pixel that far).

    A pixel's ray at unit depth is ``q = p / z`` (the noisy point stays on its ray); the plane
    ``nᵀx + d = 0`` puts it at depth ``−d / nᵀq``, which, unlike the measured depth, does not
    depend on the pixel's own error, so selecting on it does not bias the kept errors. A segment
    that would keep fewer than 3 points keeps all of them.
    """
    limit = getattr(sensor, "uncensored_depth", lambda: None)()
    if limit is None:
        return labels
    pos = np.flatnonzero(labels >= 0)
    p = points[pos]
    lab = labels[pos]
    nq = np.einsum("ij,ij->i", np.take(planes.normal, lab, axis=0), p) / np.where(p[:, 0] > 0, p[:, 0], 1.0)
    depth = np.where(nq < 0.0, -np.take(planes.d, lab) / np.where(nq < 0.0, nq, -1.0), np.inf)
    drop = depth > limit
    if not np.any(drop):
        return labels
    kept = np.bincount(lab[~drop], minlength=len(planes))
    drop &= kept[lab] >= 3
    out = labels.copy()
    out[pos[drop]] = -1
    return out


def _noise_scatter(points: Array, labels: IntArray, n_labels: int, sensor: SensorNoise) -> Array:
    """Each segment's expected scatter of the sensor's point noise, ``(1 − 1/N) Σ_i Σ_{p_i}``
    (:func:`~sigmaslam.features.fit.noise_scatter`), ``(n_labels, 3, 3)``."""
    pos = np.flatnonzero(labels >= 0)
    return noise_scatter(sensor.point_covariance(points[pos]), labels[pos], n_labels)


def _point_variances(points: Array, labels: IntArray, fits: PlaneFit, sensor: SensorNoise) -> Array:
    """Each labelled point's noise variance along its segment's (plain-fit) normal from the sensor
    model, floored at :data:`MIN_POINT_SIGMA`² (1 for unlabelled points, which no fit uses)."""
    pos = np.flatnonzero(labels >= 0)
    sigma2 = np.ones(len(points))
    sigma2[pos] = np.maximum(sensor.normal_variance(points[pos], np.take(fits.normal, labels[pos], axis=0)),
                             MIN_POINT_SIGMA**2)
    return sigma2


# --- the extractor --------------------------------------------------------------------------------

def extract_planes(
    points: ArrayLike,
    grid_shape: tuple[int, int] | None = None,
    valid: ArrayLike | None = None,
    params: ExtractionSettings | None = None,
    sensor: SensorNoise | None = None,
    flatness_probability: float = 0.999,
    weighted: bool = False,
    adjust: bool = False,
) -> list[PlaneFeature]:
    """Planar segments of a point cloud in the sensor frame (sensor at the origin), largest first.

    ``grid_shape`` (and ``valid``, the mask of grid cells that hold a point, as in
    :class:`~sigmaslam.datasets.scan.Scan`) switch to the organized path; otherwise neighbourhoods
    come from a kd-tree. ``sensor``: the point noise model the planes' covariances are computed from
    (:func:`segment_features`); None: from the range noise or the fit residuals as before.
    """
    params = params or ExtractionSettings()
    p = np.ascontiguousarray(np.asarray(points, dtype=float))
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"extract_planes needs (N, 3) points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError("extract_planes: points contain NaN or infinity; drop them first")
    if len(p) < params.min_points:
        return []
    if grid_shape is not None:
        index = grid_index(len(p), tuple(grid_shape), None if valid is None else np.asarray(valid))

        moments = GridMoments(p, index)

        def neighbours(ids: IntArray) -> IntArray:
            return grid_neighbours_of(index, ids, 3, moments.where)

        local = moments.planes(params.window)                              # step 2
        noise = range_noise(p, local, params, params.window**2)
        local = widen_dense_windows(moments, local, noise, params)
        local = narrow_at_edges(moments, local, noise, params)
        wrap = wrapping_axes(p, index, noise.beam)
    else:
        table = knn_neighbourhoods(p, params.k_neighbours, params.max_neighbour_distance)
        k_edge = min(table.shape[1], 9)
        ei = np.repeat(np.arange(len(p)), k_edge - 1)
        ej = table[:, 1:k_edge].reshape(-1)
        keep = ej >= 0
        ei, ej = ei[keep], ej[keep]
        local = local_planes(p, table)                                      # step 2
        noise = range_noise(p, local, params, params.k_neighbours)

        def neighbours(ids: IntArray) -> IntArray:
            return table[ids]

    sigma = noise.along(local.normal)
    planar = planar_points(local, sigma, params, grid=grid_shape is not None)
    if grid_shape is not None:                                              # step 3
        i, j = grid_coplanar_edges(p, local, planar, index, wrap, sigma, params)
    else:
        i, j = coplanar_edges(p, local, planar, ei, ej, sigma, params)
    graph = adjacency(len(p), i, j)
    labels = grow_regions(graph, params.min_points)
    labels, fits = _split(p, local, (i, j), labels, noise, params)          # step 4
    labels = attach_neighbours(p, neighbours, labels, noise, params, fits)  # step 5
    labels, fits = _merge(p, labels, noise, params)                         # step 6
    labels, fits = _trim(p, labels, noise, params, fits=fits)               # step 7
    return segment_features(p, labels, noise, params, fits, sensor, flatness_probability, weighted,  # 7-8
                            adjust)


class PlaneExtractor:
    """``PlaneExtractor(params).extract(scan)``: the planes of one :class:`Scan` (sensor frame).

    ``sensor``: a function ``(declared model or None) -> model or None`` choosing the point noise
    model from the one the scan declares (``Scan.sensor``), e.g.
    :meth:`~sigmaslam.datasets.sensor.SensorSettings.resolve`; None: use the declared one.
    """

    def __init__(self, params: ExtractionSettings | None = None,
                 sensor: Callable[[SensorNoise | None], SensorNoise | None] | None = None,
                 flatness_probability: float = 0.999, weighted: bool = False, adjust: bool = False):
        self.params = params or ExtractionSettings()
        self.sensor = sensor
        self.flatness_probability = flatness_probability
        self.weighted = weighted
        self.adjust = adjust

    def extract(self, scan: Scan) -> list[PlaneFeature]:
        """Planar segments of ``scan``, using its organized grid when it has one."""
        declared = getattr(scan, "sensor", None)
        model = declared if self.sensor is None else self.sensor(declared)
        return extract_planes(scan.points, scan.grid_shape, scan.valid, self.params, model,
                              self.flatness_probability, self.weighted, self.adjust)
