"""Plane fit and its (n, d) covariance: exact recovery, batching, and Monte Carlo agreement."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.errors import ParameterError
from sigmaslam.features.fit import (
    fit_plane,
    fit_planes_labelled,
    normal_noise_variance,
    orient_toward_origin,
    plane_covariance,
)
from sigmaslam.features.neighbourhoods import sym3_eigen


def _plane_points(rng, n_points, normal, d, half=(2.0, 1.0), noise=0.0):
    """Points uniformly on a rectangle of the plane nᵀx + d = 0, noisy along n."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    uv = rng.uniform(-1, 1, size=(n_points, 2)) * half
    base = -d * normal + uv[:, :1] * a + uv[:, 1:] * b
    return base + rng.normal(0.0, noise, (n_points, 1)) * normal if noise else base


def test_exact_plane_is_recovered_and_oriented_toward_the_sensor():
    rng = np.random.default_rng(0)
    n_true = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    pts = _plane_points(rng, 200, n_true, 4.0)
    fit = orient_toward_origin(fit_plane(pts))
    assert fit.d[0] == pytest.approx(4.0, abs=1e-12)
    np.testing.assert_allclose(fit.normal[0], n_true, atol=1e-12)
    assert fit.rms[0] < 1e-7  # sqrt of a rounding-level λ0
    # the flipped plane gives the same oriented result
    fit2 = fit_plane(pts[::-1])
    fit2.normal, fit2.d = -fit2.normal, -fit2.d
    fit2 = orient_toward_origin(fit2)
    np.testing.assert_allclose(fit2.normal[0], n_true, atol=1e-12)


def test_labelled_batch_fit_equals_single_fits_far_from_the_origin():
    rng = np.random.default_rng(1)
    offset = np.array([1000.0, -2000.0, 50.0])  # large coordinates must not lose precision
    sets = [_plane_points(rng, 50 + 30 * k, rng.normal(size=3), 2.0 + k, noise=0.01) + offset
            for k in range(4)]
    pts = np.concatenate(sets)
    labels = np.concatenate([np.full(len(s), k) for k, s in enumerate(sets)])
    labels[::7] = -1  # unassigned points are ignored
    batch = fit_planes_labelled(pts, labels, 4)
    for k in range(4):
        single = fit_plane(pts[labels == k])
        assert batch.n_points[k] == single.n_points[0]
        np.testing.assert_allclose(batch.centroid[k], single.centroid[0], rtol=0, atol=1e-9)
        assert abs(batch.normal[k] @ single.normal[0]) == pytest.approx(1.0, abs=1e-10)
        np.testing.assert_allclose(batch.scatter[k], single.scatter[0], atol=1e-7)
        assert batch.rms[k] == pytest.approx(single.rms[0], rel=1e-6)


def test_covariance_structure_rank_three_with_the_sign_for_d():
    rng = np.random.default_rng(2)
    pts = _plane_points(rng, 300, [0.0, 1.0, 0.2], 3.0, noise=0.02)
    fit = orient_toward_origin(fit_plane(pts))
    cov = plane_covariance(fit, normal_noise_variance(fit))[0]
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    w = np.linalg.eigvalsh(cov)
    assert w[0] == pytest.approx(0.0, abs=1e-12 * w[-1]) and w[1] > 0  # rank 3, PSD
    # [n, 0] is the null direction: the normal cannot change along itself
    np.testing.assert_allclose(cov @ np.r_[fit.normal[0], 0.0], 0.0, atol=1e-15)
    # the cross term is −Cov(n) c (d = −nᵀc)
    np.testing.assert_allclose(cov[:3, 3], -cov[:3, :3] @ fit.centroid[0], atol=1e-15)
    s2 = fit.residual_variance()[0]
    assert cov[3, 3] == pytest.approx(s2 / 300 + fit.centroid[0] @ cov[:3, :3] @ fit.centroid[0])


@pytest.mark.parametrize("range_noise", [None, 0.02])
def test_covariance_matches_monte_carlo_spread(range_noise):
    """Repeated noisy fits of the same patch: predicted and sampled spread agree (ratio 0.8-1.25)."""
    rng = np.random.default_rng(3)
    n_true = np.array([0.2, 0.9, 0.3]) / np.linalg.norm([0.2, 0.9, 0.3])
    d_true, noise, n_points, trials = 5.0, 0.02, 150, 1500
    base = _plane_points(rng, n_points, n_true, d_true, half=(1.5, 0.8))
    base += np.array([2.0, -1.0, 0.5]) - (np.array([2.0, -1.0, 0.5]) @ n_true) * n_true  # off-centre
    z = np.empty((trials, 4))
    for t in range(trials):
        pts = base + rng.normal(0.0, noise, (n_points, 1)) * n_true
        f = orient_toward_origin(fit_plane(pts))
        z[t] = np.r_[f.normal[0], f.d[0]]
    ref = orient_toward_origin(fit_plane(base))
    predicted = plane_covariance(ref, noise**2 if range_noise is None else range_noise**2)[0]
    sample = np.cov(z.T)
    e1, e2 = ref.eigenvectors[0, :, 1], ref.eigenvectors[0, :, 2]
    for v in (np.r_[e1, 0.0], np.r_[e2, 0.0], np.r_[0.0, 0.0, 0.0, 1.0]):
        ratio = (v @ sample @ v) / (v @ predicted @ v)
        assert 0.8 < ratio < 1.25, ratio
    # the cross covariance of the tangent normal components with d agrees too
    for e in (e1, e2):
        ps = e @ sample[:3, 3] / np.sqrt((e @ sample[:3, :3] @ e) * sample[3, 3])
        pp = e @ predicted[:3, 3] / np.sqrt((e @ predicted[:3, :3] @ e) * predicted[3, 3])
        assert abs(ps - pp) < 0.1
    np.testing.assert_allclose(z.mean(axis=0), np.r_[n_true, d_true], atol=3e-3)


def test_noise_from_residuals_and_from_range_noise():
    rng = np.random.default_rng(4)
    pts = _plane_points(rng, 4000, [0, 0, 1], 1.0, half=(3, 3), noise=0.03)
    fit = fit_plane(pts)
    assert np.sqrt(normal_noise_variance(fit)[0]) == pytest.approx(0.03, rel=0.05)
    assert normal_noise_variance(fit, 0.05, [0.5])[0] == pytest.approx(0.05**2 * 0.5)
    with pytest.raises(ParameterError):
        normal_noise_variance(fit, -1.0)


def test_fit_plane_rejects_bad_input():
    with pytest.raises(ParameterError):
        fit_plane(np.zeros((2, 3)))
    with pytest.raises(ParameterError):
        fit_plane(np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 1.0]]))


def test_closed_form_eigen_matches_lapack():
    rng = np.random.default_rng(5)
    A = rng.normal(size=(2000, 3, 3)) * np.array([1.0, 0.3, 0.01])
    S = A @ np.swapaxes(A, 1, 2)
    w, e0 = sym3_eigen(S)
    W, V = np.linalg.eigh(S)
    np.testing.assert_allclose(w, W, atol=1e-10)
    np.testing.assert_allclose(np.abs(np.einsum("ni,ni->n", e0, V[:, :, 0])), 1.0, atol=1e-8)
    w_iso, e_iso = sym3_eigen(np.eye(3)[None] * 2.0)
    np.testing.assert_allclose(w_iso, [[2.0, 2.0, 2.0]])
    assert np.linalg.norm(e_iso[0]) == pytest.approx(1.0)
