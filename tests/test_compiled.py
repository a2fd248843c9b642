"""The compiled kernels equal their numpy references, fail without side effects, and the filter
gives the same answers with and without them."""

import numpy as np
import pytest

from sigmaslam import compiled
from sigmaslam.filter import CovarianceHealth, predict, update
from sigmaslam.gaussian import Cubature, StochasticIntegration, Unscented
from sigmaslam.gaussian.base import reduce_moments, sigma_points
from sigmaslam.gaussian.stochastic import haar_orthogonal
from sigmaslam.linalg import project_psd, solve_psd, symmetrize

NONE = np.zeros(0, dtype=np.intp)

pytestmark = pytest.mark.skipif(not compiled.AVAILABLE, reason="numba not installed (the fast extra)")


def spd(rng, n, jitter=0.3):
    L = rng.standard_normal((n, n))
    return L @ L.T + jitter * np.eye(n)


@pytest.mark.parametrize("n", [1, 2, 5, 12, 30])
def test_gram_schmidt_gives_lapacks_sign_corrected_q(n):
    Z = np.random.default_rng(n).standard_normal((7, n, n))
    Q, R = np.linalg.qr(Z)
    expected = Q * np.sign(np.diagonal(R, axis1=-2, axis2=-1))[..., None, :]
    got = compiled.gram_schmidt_q(Z)
    np.testing.assert_allclose(got, expected, atol=1e-11)
    eye = np.broadcast_to(np.eye(n), Z.shape)
    np.testing.assert_allclose(np.swapaxes(got, -1, -2) @ got, eye, atol=1e-13)


def test_haar_matrices_are_the_same_draws_with_and_without_the_kernel(monkeypatch):
    fast = haar_orthogonal(np.random.default_rng(3), (4,), 6)
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    slow = haar_orthogonal(np.random.default_rng(3), (4,), 6)
    np.testing.assert_allclose(fast, slow, atol=1e-12)


def test_sigma_points_and_moments_equal_numpy():
    rng = np.random.default_rng(0)
    n, k = 4, 3
    m, P = rng.standard_normal(n), spd(rng, n)
    xi, wm, wc = Unscented(alpha=0.8, beta=2.0, kappa=1.0).unit_points(n)
    X, dX = np.empty(xi.shape), np.empty(xi.shape)
    assert compiled.sigma_points(m, P, xi, X, dX)
    X_ref, dX_ref = sigma_points(m, np.linalg.cholesky(P), xi)
    np.testing.assert_allclose(X, X_ref, atol=1e-14)
    Y = np.sin(X[:, :k]) + X[:, 1:2] ** 2
    y, Py, Pxy = np.empty(k), np.empty((k, k)), np.empty((n, k))
    compiled.moments(dX, Y, wm, wc, y, Py, Pxy)
    y_ref = wm @ Y
    dY = Y - y_ref
    np.testing.assert_allclose(y, y_ref, atol=1e-14)
    np.testing.assert_allclose(Py, (wc[:, None] * dY).T @ dY, atol=1e-13)
    np.testing.assert_allclose(Pxy, (wc[:, None] * dX_ref).T @ dY, atol=1e-13)
    assert np.array_equal(Py, Py.T)


def test_batch_kernels_equal_single_ones():
    rng = np.random.default_rng(1)
    B, n = 5, 3
    m = rng.standard_normal((B, n))
    P = np.stack([spd(rng, n) for _ in range(B)])
    xi, wm, wc = Cubature().unit_points(n)
    X, dX, ok = compiled.sigma_points_batch(m, P, xi[None])
    assert ok
    Y = np.cos(X) * X[..., :1]
    y, Py, Pxy = compiled.moments_batch(dX, Y, wm[None], wc[None])
    for b in range(B):
        Xb, dXb = np.empty(xi.shape), np.empty(xi.shape)
        assert compiled.sigma_points(m[b], P[b], xi, Xb, dXb)
        np.testing.assert_allclose(X[b], Xb, atol=1e-14)
        yb, Pyb, Pxyb = reduce_moments(dXb, Y[b], wm, wc, None, None)
        np.testing.assert_allclose(y[b], yb, atol=1e-14)
        np.testing.assert_allclose(Py[b], Pyb, atol=1e-13)
        np.testing.assert_allclose(Pxy[b], Pxyb, atol=1e-13)


@pytest.mark.parametrize("bad", ["indefinite", "nan_mean", "nan_upper"])
def test_sigma_points_report_what_numpy_must_handle(bad):
    m, P = np.zeros(3), np.eye(3)
    if bad == "indefinite":
        P[2, 2] = -1.0
    elif bad == "nan_mean":
        m[1] = np.nan
    else:
        P[0, 2] = np.inf  # read by no Cholesky: the kernel checks it separately
    xi = Cubature().unit_points(3)[0]
    assert not compiled.sigma_points(m, P, xi, np.empty(xi.shape), np.empty(xi.shape))
    assert not compiled.sigma_points_batch(m[None], P[None], xi[None])[2]


def test_kalman_update_equals_the_textbook_form():
    rng = np.random.default_rng(2)
    n, k = 6, 3
    x, P = rng.standard_normal(n), spd(rng, n)
    Pxz, S, nu = 0.1 * rng.standard_normal((n, k)), spd(rng, k), rng.standard_normal(k)
    K = Pxz @ np.linalg.inv(S)
    x_ref, P_ref = x + K @ nu, symmetrize(P) - K @ S @ K.T
    status, nis, log_det = compiled.kalman_update(x, P, Pxz, S, nu, 1e8, NONE, False, 1e-12)
    assert status == compiled.UPDATE_OK
    np.testing.assert_allclose(x, x_ref, atol=1e-12)
    np.testing.assert_allclose(P, P_ref, atol=1e-12)
    assert nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-12)
    assert log_det == pytest.approx(np.linalg.slogdet(S)[1], rel=1e-12)


@pytest.mark.parametrize("case, status", [("not_pd", compiled.UPDATE_NOT_PD),
                                          ("ill", compiled.UPDATE_ILL_CONDITIONED),
                                          ("nan", compiled.UPDATE_NOT_FINITE)])
def test_kalman_update_failures_write_nothing(case, status):
    rng = np.random.default_rng(3)
    x, P = rng.standard_normal(4), spd(rng, 4)
    Pxz, S, nu = 0.1 * rng.standard_normal((4, 2)), np.eye(2), np.ones(2)
    if case == "not_pd":
        S[1, 1] = -1.0
    elif case == "ill":
        S[1, 1] = 1e-10
    else:
        nu[0] = np.nan
    x0, P0 = x.copy(), P.copy()
    assert compiled.kalman_update(x, P, Pxz, S, nu, 1e8, NONE, False, 1e-12)[0] == status
    assert np.array_equal(x, x0) and np.array_equal(P, P0)


def test_kalman_update_asks_for_joseph_where_the_standard_form_would_be_indefinite():
    # a gain that removes slightly more than the prior variance of x_0: P_00 − K S Kᵀ < 0
    P, x = np.eye(3), np.zeros(3)
    Pxz, S = np.array([[1.0 + 1e-6], [0.0], [0.0]]), np.array([[1.0]])
    status = compiled.kalman_update(x, P, Pxz, S, np.array([0.5]), 1e8, NONE, True, 1e-12)[0]
    assert status == compiled.UPDATE_ILL_CONDITIONED
    assert np.array_equal(P, np.eye(3)) and not x.any()
    status = compiled.kalman_update(x, P, Pxz, S, np.array([0.5]), 1e8, NONE, False, 1e-12)[0]
    assert status == compiled.UPDATE_OK
    assert P[0, 0] < 0  # what the check prevents
    P, x = np.eye(3), np.zeros(3)  # the same through explicit indices
    status = compiled.kalman_update(x, P, Pxz, S, np.array([0.5]), 1e8, np.array([0, 2]), False, 1e-12)[0]
    assert status == compiled.UPDATE_ILL_CONDITIONED
    status = compiled.kalman_update(x, P, Pxz, S, np.array([0.5]), 1e8, np.array([1, 2]), False, 1e-12)[0]
    assert status == compiled.UPDATE_OK


def test_numpy_update_detects_the_same_cancellation():
    from sigmaslam.filter import _loses_definiteness

    W = np.array([[1.0 + 1e-6], [0.0], [0.0]])
    assert _loses_definiteness(np.eye(3), W, None)
    assert not _loses_definiteness(np.eye(3), 0.5 * W, None)
    assert _loses_definiteness(np.eye(2), W, np.array([0, 2]))
    assert not _loses_definiteness(np.eye(2), W, np.array([1, 2]))


def test_regression_guard_equals_solve_and_projection():
    rng = np.random.default_rng(4)
    Pss, Psy = spd(rng, 3), rng.standard_normal((3, 2))
    gain_ref = solve_psd(Pss, Psy)
    cond_pd = spd(rng, 2)
    ok, gain, out, repaired = compiled.regression_guard(Pss, Psy, cond_pd + Psy.T @ gain_ref)
    assert ok and not repaired
    np.testing.assert_allclose(gain, gain_ref, atol=1e-12)
    cond_bad = np.array([[1.0, 0.0], [0.0, -0.5]])
    Pyy = cond_bad + Psy.T @ gain_ref
    ok, gain, out, repaired = compiled.regression_guard(Pss, Psy, Pyy)
    fixed, bad = project_psd(cond_bad)
    assert ok and repaired and bad
    np.testing.assert_allclose(out, symmetrize(Pyy) + fixed - cond_bad, atol=1e-12)
    assert not compiled.regression_guard(np.zeros((3, 3)), Psy, Pyy)[0]  # singular: numpy's pinv


def test_draw_estimates_equal_the_numpy_error_estimate():
    rng = np.random.default_rng(5)
    N, n, k = 6, 2, 3
    dev = rng.standard_normal((2 * n * N, k))
    rho2 = rng.chisquare(n + 2, size=N)
    w0, wi = 1.0 - n / rho2, 1.0 / (2.0 * rho2)
    SR, w, err = compiled.draw_estimates(dev, w0, wi)
    SR_ref = wi[:, None] * dev.reshape(N, 2 * n, k).sum(axis=1)
    np.testing.assert_allclose(SR, SR_ref, atol=1e-14)
    assert err == pytest.approx(np.linalg.norm(np.var(SR_ref, axis=0, ddof=1) / N), rel=1e-12)
    assert w.sum() == pytest.approx(1.0, abs=1e-14)
    assert compiled.draw_estimates(dev[: 2 * n], w0[:1], wi[:1])[2] == np.inf


def test_symmetric_sum_flags_a_non_finite_noise():
    A = np.array([[1.0, 2.0], [0.0, 1.0]])
    C = np.empty((2, 2))
    assert compiled.symmetric_sum(A, np.eye(2), C)
    assert np.array_equal(C, C.T) and C[0, 1] == 1.0 and C[0, 0] == 2.0
    assert not compiled.symmetric_sum(A, np.array([[1.0, np.nan], [0.0, 1.0]]), C)


def _step(rule, n, residual_model=False):
    rng = np.random.default_rng(7)
    x, P = rng.standard_normal(n) + 2.0, 0.1 * spd(rng, n)
    Q, R = 0.01 * np.eye(n), np.diag([0.1, 0.02])

    def f(X):
        return X + 0.1 * np.sin(np.roll(X, 1, axis=-1))

    def h(X):
        return np.stack([np.hypot(X[:, 0], X[:, 1]), np.arctan2(X[:, 1], X[:, 0])], axis=-1)

    health = CovarianceHealth()
    records = []
    for t in range(5):
        predict(rule, x, P, f, additive_noise=Q, health=health)
        z = h(x[None])[0] + 0.01 * t
        records.append(update(rule, x, P, h, z, R, health=health))
    return x, P, [r.nis for r in records], health.repairs


@pytest.mark.parametrize("make", [lambda: Unscented(kappa=1.0), Cubature,
                                  lambda: StochasticIntegration(rng=np.random.default_rng(9))])
@pytest.mark.parametrize("n", [3, 8])
def test_filter_steps_are_the_same_with_and_without_kernels(make, n, monkeypatch):
    fast = _step(make(), n)
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    slow = _step(make(), n)
    np.testing.assert_allclose(fast[0], slow[0], atol=1e-10)
    np.testing.assert_allclose(fast[1], slow[1], atol=1e-10)
    np.testing.assert_allclose(fast[2], slow[2], rtol=1e-8)
    assert fast[3] == slow[3]


def test_environment_variable_switches_the_kernels_off():
    import subprocess
    import sys

    code = "import sigmaslam.compiled as c; print(c.AVAILABLE)"
    out = subprocess.run([sys.executable, "-c", code], env={"SIGMASLAM_JIT": "0", "PATH": ""},
                         capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"


def test_innovation_sum_flags_a_non_finite_measurement_or_noise():
    A = np.array([[1.0, 2.0], [0.0, 1.0]])
    C = np.empty((2, 2))
    assert compiled.innovation_sum(A, np.eye(2), np.array([0.5, -0.5]), C)
    assert np.array_equal(C, C.T) and C[0, 1] == 1.0 and C[0, 0] == 2.0
    assert not compiled.innovation_sum(A, np.eye(2), np.array([0.5, np.nan]), C)
    assert not compiled.innovation_sum(A, np.array([[1.0, 0.0], [np.inf, 1.0]]), np.zeros(2), C)
