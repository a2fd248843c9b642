"""Least-squares plane fit of a point set and the measurement covariance of its ``(n, d)``.

For points ``p_1..p_N`` with centroid ``c`` and scatter ``S = Σ (p_i − c)(p_i − c)ᵀ`` with eigenpairs
``λ0 ≤ λ1 ≤ λ2``, ``e0, e1, e2``, the total-least-squares plane ``nᵀx + d = 0`` is ``n = e0``,
``d = −nᵀc``, with residual sum of squares ``λ0`` (``docs/architecture.md``, "Planes"). For point
noise of variance ``σ²`` along the normal, to first order

    Cov(n)    = σ² (e1 e1ᵀ / λ1 + e2 e2ᵀ / λ2)      (rank 2, tangent to the unit sphere)
    Cov(n, d) = −Cov(n) c                         (d = −nᵀc, so the sign of the cross term flips)
    Var(d)    = σ²/N + cᵀ Cov(n) c

which is the measurement noise of the paper's plane observation ``z = [n, d]`` (eq 31). The 4×4
matrix has rank 3; downstream code must use a tangent parameterization or a robust square root.

With a sensor noise model each point has its own variance along the normal,
``σ_i² = nᵀ Σ_{p_i} n`` (:mod:`sigmaslam.datasets.sensor`), and :func:`fit_planes_weighted` fits the
weighted total-least-squares plane: with weights ``w_i = 1/σ_i²``, the weighted centroid
``c = Σ w_i p_i / W`` (``W = Σ w_i``) and weighted scatter ``S_w = Σ w_i (p_i − c)(p_i − c)ᵀ``,
eigenpairs ``μ0 ≤ μ1 ≤ μ2``, ``n = e0`` and ``d = −nᵀc``. Its information matrix in the minimal
coordinates (tilts along e1, e2 and the offset at c) is ``Σ w_i J_iᵀ J_i = diag(μ1, μ2, W)``
(``J_i = [(p_i − c)ᵀe1, (p_i − c)ᵀe2, 1]``, the cross terms vanish at the weighted centroid), so

    Cov(n) = e1 e1ᵀ / μ1 + e2 e2ᵀ / μ2,   Cov(n, d) = −Cov(n) c,   Var(d) = 1/W + cᵀ Cov(n) c,

the formula above with ``σ²/λ_k`` replaced by ``1/μ_k`` and ``σ²/N`` by ``1/W`` (the same when every
σ_i is equal). The weighted residual sum ``Σ w_i r_i² = μ0`` is χ²(N − 3) when the surface is flat
at the sensor's noise; when it exceeds the ``flatness_probability`` quantile the covariance is scaled
by ``μ0 / (N − 3)``, the noise the residuals show.

Every function here works on a batch: :func:`fit_planes_labelled` fits all segments of a labelled
cloud at once from per-label sums (``np.bincount``), without a Python loop over segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from ..quantiles import chi2  # scipy.stats costs ~0.45 s of CPU to import; the same quantiles

Array = NDArray[np.float64]


@dataclass
class PlaneFit:
    """Least-squares planes, batched over a leading axis of length M (M = 1 for a single fit).

    Attributes:
        normal: ``(M, 3)`` unit normals n = e0 (sign as fitted; see :func:`orient_toward_origin`).
        d: ``(M,)`` offsets with ``nᵀx + d = 0``, ``d = −nᵀc``.
        centroid: ``(M, 3)`` centroids c.
        scatter: ``(M, 3, 3)`` scatter matrices S = Σ (p − c)(p − c)ᵀ (sums, not means).
        eigenvalues: ``(M, 3)`` λ0 ≤ λ1 ≤ λ2 of S.
        eigenvectors: ``(M, 3, 3)`` columns e0, e1, e2 of S.
        n_points: ``(M,)`` point counts N.
        rms: ``(M,)`` root-mean-square point-to-plane residual ``sqrt(λ0 / N)``.
    """

    normal: Array
    d: Array
    centroid: Array
    scatter: Array
    eigenvalues: Array
    eigenvectors: Array
    n_points: NDArray[np.int64]
    rms: Array

    def __len__(self) -> int:
        return int(self.d.shape[0])

    def residual_variance(self) -> Array:
        """Unbiased point-to-plane noise estimate ``σ̂² = λ0 / (N − 3)`` per plane."""
        return self.eigenvalues[:, 0] / np.maximum(self.n_points - 3, 1)

    def take(self, index: ArrayLike) -> PlaneFit:
        """The sub-batch of planes selected by ``index`` (indices or a boolean mask)."""
        index = np.asarray(index)
        return PlaneFit(
            self.normal[index], self.d[index], self.centroid[index], self.scatter[index],
            self.eigenvalues[index], self.eigenvectors[index], self.n_points[index], self.rms[index],
        )


def _from_moments(count: Array, total: Array, second: Array) -> PlaneFit:
    """Planes from per-segment moments: ``count`` N, ``total`` Σp ``(M, 3)``, ``second`` Σ(p−o)(p−o)ᵀ.

    ``second`` may be taken about any origin ``o`` per segment as long as ``total`` is too; the
    scatter is ``S = second − total totalᵀ / N`` (both relative to ``o``), the centred form.
    """
    n = np.maximum(count, 1.0)
    mean = total / n[:, None]
    S = second - np.einsum("mi,mj->mij", total, mean)
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    w, V = np.linalg.eigh(S)
    w = np.maximum(w, 0.0)
    normal = V[:, :, 0]
    return PlaneFit(
        normal=normal, d=np.zeros(len(n)), centroid=mean, scatter=S, eigenvalues=w, eigenvectors=V,
        n_points=count.astype(np.int64), rms=np.sqrt(w[:, 0] / n),
    )


def fit_plane(points: ArrayLike) -> PlaneFit:
    """Total-least-squares plane of one point set ``(N, 3)``, N ≥ 3 (a batch of length 1)."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise ParameterError(f"fit_plane needs an (N, 3) array with N >= 3, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError("fit_plane: points contain NaN or infinity")
    c = p.mean(axis=0)
    q = p - c
    fit = _from_moments(np.array([float(len(p))]), np.zeros((1, 3)), (q.T @ q)[None])
    fit.centroid = c[None]
    fit.d = -np.einsum("mi,mi->m", fit.normal, fit.centroid)
    return fit


def _about_first_points(p: Array, keep: NDArray[np.int64], lab: NDArray[np.int64],
                        n_labels: int) -> tuple[Array, Array]:
    """Each label's first point ``o_m`` ``(n_labels, 3)`` (zeros for an empty label) and the kept
    points about it, ``q = p − o_label`` as ``(3, K)``: one contiguous row per coordinate, for
    ``bincount``. Accumulating moments about ``o_m`` keeps large coordinates from cancelling."""
    first = np.full(n_labels, -1, dtype=np.int64)
    first[lab[::-1]] = keep[::-1]  # the last write wins: the first point of each label
    has = first >= 0
    origin = np.zeros((n_labels, 3))
    origin[has] = np.take(p, first[has], axis=0)
    qT = np.empty((3, len(keep)))
    for i in range(3):
        np.subtract(p[:, i][keep], origin[:, i][lab], out=qT[i])
    return origin, qT


def fit_planes_labelled(points: ArrayLike, labels: ArrayLike, n_labels: int) -> PlaneFit:
    """Fit one plane per label ``0..n_labels−1`` of a labelled cloud, all at once.

    ``labels`` is ``(N,)`` with values in ``[0, n_labels)``, or negative for points that belong to no
    segment. Moments are accumulated about each segment's first point (so large coordinates do not
    cancel), then centred as in :func:`_from_moments`.
    """
    p = np.asarray(points, dtype=float)
    lab = np.asarray(labels, dtype=np.int64)
    keep = np.flatnonzero(lab >= 0)
    lab = lab[keep]
    count = np.bincount(lab, minlength=n_labels).astype(float)
    origin, qT = _about_first_points(p, keep, lab, n_labels)
    total = np.stack([np.bincount(lab, qT[i], minlength=n_labels) for i in range(3)], axis=1)
    second = np.empty((n_labels, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            second[:, i, j] = second[:, j, i] = np.bincount(lab, qT[i] * qT[j], minlength=n_labels)
    fit = _from_moments(count, total, second)
    fit.centroid = fit.centroid + origin
    fit.d = -np.einsum("mi,mi->m", fit.normal, fit.centroid)
    return fit


def orient_toward_origin(fit: PlaneFit) -> PlaneFit:
    """Flip normals so that ``d ≥ 0``: the normal points toward the sensor at the origin.

    With ``nᵀx + d = 0`` the origin's signed distance is ``d``, so ``d > 0`` means the origin lies on
    the side n points to. The covariance of ``(n, d)`` is unchanged by the joint flip.
    """
    s = np.where(fit.d < 0.0, -1.0, 1.0)
    fit.normal = fit.normal * s[:, None]
    fit.d = fit.d * s
    fit.eigenvectors = fit.eigenvectors.copy()
    fit.eigenvectors[:, :, 0] *= s[:, None]
    return fit


def normal_noise_variance(
    fit: PlaneFit, range_noise: float | None = None, mean_cos2: ArrayLike | None = None
) -> Array:
    """Point noise variance σ² along each normal.

    Without ``range_noise``: the residuals' ``σ̂² = λ0 / (N − 3)``. With a laser's range noise
    ``σ_r`` (along each beam): ``σ² = σ_r² · mean_i (nᵀu_i)²`` where ``u_i`` is the beam direction of
    point i, given as ``mean_cos2`` (``(M,)``; 1 when omitted, i.e. beams along the normal).
    """
    if range_noise is None:
        return fit.residual_variance()
    if not np.isfinite(range_noise) or range_noise <= 0.0:
        raise ParameterError(f"range_noise must be a positive number of metres, got {range_noise}")
    c2 = np.ones(len(fit)) if mean_cos2 is None else np.asarray(mean_cos2, dtype=float)
    return range_noise**2 * c2


def plane_covariance(fit: PlaneFit, sigma2: ArrayLike) -> Array:
    """The ``(M, 4, 4)`` covariance of ``[n, d]`` of each fitted plane (``docs/architecture.md``, "Planes").

    ``Cov(n) = σ²(e1e1ᵀ/λ1 + e2e2ᵀ/λ2)``, ``Cov(n, d) = −Cov(n)c``, ``Var(d) = σ²/N + cᵀCov(n)c``.
    Degenerate (collinear) fits with λ1 = 0 get an infinite variance on that direction replaced by
    a huge finite one (1e12), so the matrix stays finite.
    """
    s2 = np.broadcast_to(np.asarray(sigma2, dtype=float), (len(fit),))
    V, w = fit.eigenvectors, fit.eigenvalues
    inv1 = np.where(w[:, 1] > 0, 1.0 / np.where(w[:, 1] > 0, w[:, 1], 1.0), 1e12)
    inv2 = np.where(w[:, 2] > 0, 1.0 / np.where(w[:, 2] > 0, w[:, 2], 1.0), 1e12)
    n = np.maximum(fit.n_points, 1)
    return s2[:, None, None] * _plane_block(V[:, :, 1], V[:, :, 2], inv1, inv2, fit.centroid, 1.0 / n)


@dataclass
class WeightedPlanes:
    """Weighted least-squares planes of the segments of a labelled cloud (:func:`fit_planes_weighted`).

    Attributes:
        normal: ``(M, 3)`` unit normals, oriented toward the sensor (``d ≥ 0``).
        d: ``(M,)`` offsets.
        centroid: ``(M, 3)`` weighted centroids c.
        covariance: ``(M, 4, 4)`` covariance of ``[n, d]``, scaled by ``noise_scale``.
        chi2: ``(M,)`` weighted residual sums ``Σ w_i r_i²``.
        dof: ``(M,)`` degrees of freedom ``N − 3``.
        noise_scale: ``(M,)`` the factor applied to the covariance: ``chi2 / dof`` when the plane
            failed the flatness test, else 1.
    """

    normal: Array
    d: Array
    centroid: Array
    covariance: Array
    chi2: Array
    dof: Array
    noise_scale: Array


def fit_planes_weighted(points: ArrayLike, labels: ArrayLike, n_labels: int, sigma2: ArrayLike,
                        flatness_probability: float = 0.999) -> WeightedPlanes:
    """The weighted total-least-squares plane of every label ``0..n_labels−1`` and its covariance.

    ``sigma2`` is ``(N,)``, each point's noise variance along its segment's normal (used for the
    points with ``labels ≥ 0``; must be positive there). Moments are accumulated about each segment's
    first point as in :func:`fit_planes_labelled`; see the module docstring for the formulas.
    """
    p = np.asarray(points, dtype=float)
    lab_all = np.asarray(labels, dtype=np.int64)
    keep = np.flatnonzero(lab_all >= 0)
    lab = lab_all[keep]
    w = 1.0 / np.asarray(sigma2, dtype=float)[keep]
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ParameterError("fit_planes_weighted: every point variance must be positive and finite")
    count = np.bincount(lab, minlength=n_labels).astype(float)
    origin, qT = _about_first_points(p, keep, lab, n_labels)
    W = np.bincount(lab, w, minlength=n_labels)
    total = np.stack([np.bincount(lab, w * qT[i], minlength=n_labels) for i in range(3)], axis=1)
    second = np.empty((n_labels, 3, 3))
    for i in range(3):
        wi = w * qT[i]
        for j in range(i, 3):
            second[:, i, j] = second[:, j, i] = np.bincount(lab, wi * qT[j], minlength=n_labels)
    Wsafe = np.where(W > 0, W, 1.0)
    mean = total / Wsafe[:, None]
    S = second - np.einsum("mi,mj->mij", total, mean)
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    mu, V = np.linalg.eigh(S)
    mu = np.maximum(mu, 0.0)
    c = mean + origin
    n = V[:, :, 0]
    d = -np.einsum("mi,mi->m", n, c)
    flip = np.where(d < 0.0, -1.0, 1.0)
    n, d = n * flip[:, None], d * flip
    inv1 = np.where(mu[:, 1] > 0, 1.0 / np.where(mu[:, 1] > 0, mu[:, 1], 1.0), 1e12)
    inv2 = np.where(mu[:, 2] > 0, 1.0 / np.where(mu[:, 2] > 0, mu[:, 2], 1.0), 1e12)
    cov = _plane_block(V[:, :, 1], V[:, :, 2], inv1, inv2, c, 1.0 / Wsafe)
    dof = np.maximum(count - 3.0, 1.0)
    stat = mu[:, 0]
    limit = chi2.ppf(flatness_probability, dof)
    scale = np.where(stat > limit, stat / dof, 1.0)
    return WeightedPlanes(n, d, c, cov * scale[:, None, None], stat, dof, scale)


def _plane_block(e1: Array, e2: Array, inv1: Array, inv2: Array, c: Array, var_centroid: Array) -> Array:
    """``(M, 4, 4)`` covariance of ``[n, d]`` from the normal's variances ``inv1``, ``inv2`` along the
    tangents ``e1``, ``e2``, the centroid ``c`` and the offset's variance at the centroid."""
    cov_n = (inv1[:, None, None] * np.einsum("mi,mj->mij", e1, e1)
             + inv2[:, None, None] * np.einsum("mi,mj->mij", e2, e2))
    cross = -np.einsum("mij,mj->mi", cov_n, c)
    out = np.zeros((len(c), 4, 4))
    out[:, :3, :3] = cov_n
    out[:, :3, 3] = cross
    out[:, 3, :3] = cross
    out[:, 3, 3] = var_centroid + np.einsum("mi,mij,mj->m", c, cov_n, c)
    return out


def noise_scatter(point_covariances: ArrayLike, labels: ArrayLike, n_labels: int) -> Array:
    """The expected contribution of the point noise to each label's scatter, ``(M, 3, 3)``.

    For independent zero-mean point errors ``δ_i`` of covariance ``Σ_i`` (``point_covariances``,
    ``(N, 3, 3)``, used where ``labels ≥ 0``) the scatter about the centroid of the noisy points has
    ``E[S] = S_true + (1 − 1/N) Σ_i Σ_i`` (the centring removes ``Σ_i Σ_i / N``; eq (1) of
    :func:`adjusted_planes`). This returns ``(1 − 1/N) Σ_i Σ_i`` per label.
    """
    lab_all = np.asarray(labels, dtype=np.int64)
    keep = np.flatnonzero(lab_all >= 0)
    lab = lab_all[keep]
    C = np.asarray(point_covariances, dtype=float)[keep]
    count = np.bincount(lab, minlength=n_labels).astype(float)
    out = np.empty((n_labels, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            out[:, i, j] = out[:, j, i] = np.bincount(lab, C[:, i, j], minlength=n_labels)
    return out * (1.0 - 1.0 / np.maximum(count, 1.0))[:, None, None]


def adjusted_planes(fit: PlaneFit, noise: ArrayLike) -> PlaneFit:
    """The planes of ``fit`` with the point noise's share ``noise`` (:func:`noise_scatter`) taken out
    of the scatter before the eigen-decomposition (adjusted least squares).

    The plain fit's normal is the eigenvector of the smallest eigenvalue of ``S``. Its expectation is
    ``E[S] = S_true + Σ_noise`` (1) with ``S_true n = 0``; when the point errors do not lie along the
    normal (a depth camera's error is along the pixel's ray, which grazes an oblique wall),
    ``Σ_noise`` has cross terms ``e_kᵀ Σ_noise n ≠ 0`` and tilts the smallest eigenvector by about
    ``−e_kᵀ Σ_noise n / λ_k`` along each tangent ``e_k`` (first-order eigenvector perturbation): a
    bias of order ``σ²/extent²`` that does not shrink with the number of points, while the
    covariance of :func:`plane_covariance` does. ``S − Σ_noise`` has ``n`` as its null vector in
    expectation, so its smallest eigenvector has no such bias. The centroid is unbiased and kept;
    ``d = −nᵀc``; the eigenvalues (and ``rms``) are those of the adjusted scatter, floored at 0.
    """
    S = fit.scatter - np.asarray(noise, dtype=float)
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    w, V = np.linalg.eigh(S)
    w = np.maximum(w, 0.0)
    normal = V[:, :, 0]
    n = np.maximum(fit.n_points, 1)
    d = -np.einsum("mi,mi->m", normal, fit.centroid)
    return PlaneFit(normal=normal, d=d, centroid=fit.centroid.copy(), scatter=S, eigenvalues=w,
                    eigenvectors=V, n_points=fit.n_points.copy(), rms=np.sqrt(w[:, 0] / n))


def _weighted_moments(lab: NDArray[np.int64], s2: Array, a1: Array, a2: Array, M: int) -> Array:
    """``(M, 3, 3)`` per-label sums ``Σ σ_i² J_i J_iᵀ`` with ``J_i = [a1_i, a2_i, 1]`` (each product
    taken as ``(σ² J_k) J_l``; a factor 1 is left out, which changes no bit)."""
    w1, w2 = s2 * a1, s2 * a2
    mid = np.empty((M, 3, 3))
    for (i, j), x in (((0, 0), w1 * a1), ((0, 1), w1 * a2), ((0, 2), w1),
                      ((1, 1), w2 * a2), ((1, 2), w2), ((2, 2), s2)):
        mid[:, i, j] = mid[:, j, i] = np.bincount(lab, x, minlength=M)
    return mid


def plane_covariance_heteroscedastic(points: ArrayLike, labels: ArrayLike, fit: PlaneFit, sigma2: ArrayLike,
                                     flatness_probability: float = 0.999) -> tuple[Array, Array]:
    """The covariance of the plain (unweighted) fit ``fit`` of every label when each point has its own
    noise variance ``sigma2`` along the normal: ``(M, 4, 4)`` and the flatness factor ``(M,)``.

    With ``J_i = [(p_i − c)ᵀe1, (p_i − c)ᵀe2, 1]`` (tilts along e1, e2, offset at the centroid c) the
    plain fit solves ``Λ δ = Σ J_iᵀ r_i`` with ``Λ = Σ J_iᵀJ_i = diag(λ1, λ2, N)``, so its covariance
    is the sandwich ``Λ⁻¹ (Σ σ_i² J_iᵀJ_i) Λ⁻¹``, mapped to ``[n, d]`` by ``n = e0 + θ1 e1 + θ2 e2``,
    ``d = d_c − (θ1 e1 + θ2 e2)ᵀc``. It equals :func:`plane_covariance` when every σ_i² is equal. The
    flatness test is that of :func:`fit_planes_weighted` on ``Σ r_i²/σ_i²``.
    """
    p = np.asarray(points, dtype=float)
    lab_all = np.asarray(labels, dtype=np.int64)
    keep = np.flatnonzero(lab_all >= 0)
    lab = lab_all[keep]
    M = len(fit)
    s2 = np.asarray(sigma2, dtype=float)[keep]
    if not np.all(np.isfinite(s2)) or np.any(s2 <= 0):
        raise ParameterError("plane_covariance_heteroscedastic: point variances must be positive and finite")
    q = p[keep] - fit.centroid[lab]
    V = fit.eigenvectors
    a = np.einsum("ni,nik->nk", q, V[lab])      # coordinates along e0 (residual), e1, e2
    mid = _weighted_moments(lab, s2, a[:, 1].copy(), a[:, 2].copy(), M)
    lam = np.stack([fit.eigenvalues[:, 1], fit.eigenvalues[:, 2], fit.n_points.astype(float)], axis=1)
    inv = np.where(lam > 0, 1.0 / np.where(lam > 0, lam, 1.0), 1e12)
    C3 = inv[:, :, None] * mid * inv[:, None, :]
    e1, e2, c = V[:, :, 1], V[:, :, 2], fit.centroid
    G = np.zeros((M, 4, 3))
    G[:, :3, 0], G[:, :3, 1] = e1, e2
    G[:, 3, 0] = -np.einsum("mi,mi->m", e1, c)
    G[:, 3, 1] = -np.einsum("mi,mi->m", e2, c)
    G[:, 3, 2] = 1.0
    cov = np.einsum("mik,mkl,mjl->mij", G, C3, G)
    stat = np.bincount(lab, a[:, 0] ** 2 / s2, minlength=M)
    dof = np.maximum(fit.n_points - 3.0, 1.0)
    scale = np.where(stat > chi2.ppf(flatness_probability, dof), stat / dof, 1.0)
    return cov * scale[:, None, None], scale
