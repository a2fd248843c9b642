"""2D SLAM with the engine: partial vs full, hand-written EKF-SLAM step, landmark initialization."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.gaussian import make_rule
from sigmaslam.slam.engine import SlamEngine
from sigmaslam.slam.models2d import Bicycle, RangeBearing, RangeBearingInverse
from sigmaslam.slam.state import SlamState

RULES = ["ekf", "ukf", "ckf", "rspkf"]


class LinearVehicle:
    """x_v⁺ = A x_v + B u (a linear-Gaussian stand-in for the bicycle)."""

    state_size, control_size, angle_indices = 3, 2, ()
    A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.05], [0.02, 0.0, 0.9]])
    B = np.array([[0.1, 0.0], [0.0, 0.2], [0.05, 0.1]])

    def __call__(self, xv, u):
        return xv @ self.A.T + u @ self.B.T


class LinearObservation:
    """z = x_m − M x_v (landmark position relative to a linear function of the vehicle)."""

    landmark_size, measurement_size = 2, 2
    M = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, -0.2]])

    def __call__(self, xv, xm):
        return xm - xv @ self.M.T


class LinearAugmentation:
    landmark_size, measurement_size = 2, 2

    def __call__(self, xv, z):
        return z + xv @ LinearObservation.M.T


def random_pd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + 0.5 * np.eye(n))


def linear_state(rng, n_landmarks=3):
    n = 3 + 2 * n_landmarks
    x = rng.normal(size=n)
    P = random_pd(rng, n, 0.5)
    s = SlamState(x, P, vehicle_size=3)
    for j in range(n_landmarks):
        s._slices[10 + j] = slice(3 + 2 * j, 5 + 2 * j)
    return s


def kalman_reference(x, P, ids_slices, z, R):
    """Textbook Kalman update for the linear observation of several landmarks."""
    n = x.size
    M = LinearObservation.M
    H = np.zeros((2 * len(ids_slices), n))
    for i, sl in enumerate(ids_slices):
        H[2 * i:2 * i + 2, :3] = -M
        H[2 * i:2 * i + 2, sl] = np.eye(2)
    S = H @ P @ H.T + np.kron(np.eye(len(ids_slices)), R)
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (z.ravel() - H @ x), P - K @ S @ K.T


@pytest.mark.parametrize("rule_name", RULES)
def test_partial_and_full_modes_agree_on_linear_gaussian_slam(rule_name):
    rng = np.random.default_rng(11)
    base = linear_state(rng)
    Q = np.diag([0.3, 0.1])
    R = np.diag([0.2, 0.4])
    u = np.array([1.0, -0.5])
    z = rng.normal(size=(2, 2))
    new_z = rng.normal(size=(1, 2))
    out = {}
    for mode in ("partial", "full"):
        state = base.copy()
        engine = SlamEngine(make_rule(rule_name, rng=np.random.default_rng(3)), LinearVehicle(),
                            LinearObservation(), LinearAugmentation(), mode=mode)
        state = engine.predict(state, u, Q)
        state, _ = engine.update(state, [10, 12], z, R)
        state = engine.augment(state, [99], new_z, R)
        state = engine.predict(state, u, Q)
        state, _ = engine.update(state, [99, 11], z, R)
        out[mode] = state
    np.testing.assert_allclose(out["partial"].x, out["full"].x, atol=1e-10)
    np.testing.assert_allclose(out["partial"].P, out["full"].P, atol=1e-10)

    # and both equal the textbook Kalman filter (one predict + one stacked update)
    state = base.copy()
    engine = SlamEngine(make_rule(rule_name, rng=np.random.default_rng(3)), LinearVehicle(),
                        LinearObservation(), LinearAugmentation())
    engine.predict(state, u, Q)
    engine.update(state, [10, 12], z, R)
    x, P = base.x.copy(), base.P.copy()
    F = np.eye(x.size)
    F[:3, :3] = LinearVehicle.A
    G = np.zeros((x.size, 2))
    G[:3] = LinearVehicle.B
    x = F @ x + G @ u
    P = F @ P @ F.T + G @ Q @ G.T
    x, P = kalman_reference(x, P, [slice(3, 5), slice(7, 9)], z, R)
    np.testing.assert_allclose(state.x, x, atol=1e-10)
    np.testing.assert_allclose(state.P, P, atol=1e-10)


def range_bearing_state(rng):
    xv = np.array([2.0, -1.0, 0.4])
    lms = np.array([[12.0, 5.0], [4.0, 15.0]])
    x = np.concatenate([xv, lms.ravel()])
    P = random_pd(rng, 7, 0.2)
    s = SlamState(x, P, vehicle_size=3)
    s._slices[0] = slice(3, 5)
    s._slices[1] = slice(5, 7)
    return s


def test_ekf_partial_update_equals_hand_written_ekf_slam_step():
    rng = np.random.default_rng(5)
    state = range_bearing_state(rng)
    x0, P0 = state.x.copy(), state.P.copy()
    h = RangeBearing()
    R = np.diag([1.0, np.radians(1.0) ** 2])
    z = h(x0[:3], x0[5:7]) + np.array([0.7, np.radians(-2.0)])
    engine = SlamEngine(make_rule("ekf"), Bicycle(), h, RangeBearingInverse(), mode="partial")
    state, (rec,) = engine.update(state, [1], z, R)

    # hand-written EKF-SLAM update (Bailey/Durrant-Whyte form): H sparse, K = P Hᵀ S⁻¹
    Hv, Hm = h.jacobian(x0[:3], x0[5:7])
    H = np.zeros((2, 7))
    H[:, :3] = Hv
    H[:, 5:7] = Hm
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    nu = h.residual(z, h(x0[:3], x0[5:7]))
    x1 = x0 + K @ nu
    P1 = P0 - K @ S @ K.T
    np.testing.assert_allclose(rec.innovation_cov, S, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(state.x, x1, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(state.P, P1, rtol=1e-7, atol=1e-9)


def test_range_bearing_landmark_initialization_cross_covariance():
    rng = np.random.default_rng(6)
    state = range_bearing_state(rng)
    x0, P0 = state.x.copy(), state.P.copy()
    g = RangeBearingInverse()
    R = np.diag([0.5**2, np.radians(2.0) ** 2])
    z = np.array([8.0, 0.3])
    engine = SlamEngine(make_rule("ekf"), Bicycle(), RangeBearing(), g)
    state = engine.augment(state, [7], z, R)
    sl = state.landmark_slice(7)
    Gv, Gz = g.jacobian(x0[:3], z)
    np.testing.assert_allclose(state.x[sl], g(x0[:3], z), atol=1e-12)
    # P_xm = P_xv Gvᵀ (cross-covariance with the vehicle AND the other landmarks), eq 26
    np.testing.assert_allclose(state.P[:7, sl], P0[:, :3] @ Gv.T, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(state.P[sl, sl], Gv @ P0[:3, :3] @ Gv.T + Gz @ R @ Gz.T,
                               rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(state.P, state.P.T)

    # the sigma-point rules agree with the Monte Carlo moments of g(x_v, z) (heading σ ≈ 5°)
    small = range_bearing_state(np.random.default_rng(6))
    small.P[...] *= 0.02
    Pv = small.P[:3, :3].copy()
    n_mc = 400_000
    samples_v = rng.multivariate_normal(x0[:3], Pv, size=n_mc)
    samples_z = rng.multivariate_normal(z, R, size=n_mc)
    y = g(samples_v, samples_z)
    cross_mc = (samples_v - samples_v.mean(0)).T @ (y - y.mean(0)) / n_mc
    for name in ("ukf", "ckf", "rspkf"):
        s = small.copy()
        SlamEngine(make_rule(name, rng=np.random.default_rng(1)), Bicycle(), RangeBearing(), g).augment(
            s, [7], z, R)
        np.testing.assert_allclose(s.P[:3, s.landmark_slice(7)], cross_mc, atol=0.01)
        assert not np.allclose(s.P[:3, s.landmark_slice(7)], 0.0)


def test_batched_state_equals_separate_runs():
    rng = np.random.default_rng(8)
    states = [range_bearing_state(np.random.default_rng(i)) for i in range(3)]
    X = np.stack([s.x for s in states])
    P = np.stack([s.P for s in states])
    batched = SlamState(X, P, vehicle_size=3)
    batched._slices = dict(states[0]._slices)
    R = np.diag([1.0, np.radians(1.0) ** 2])
    Q = np.diag([1.0, np.radians(1.0) ** 2])
    u = np.array([[2.0, 0.1], [2.1, 0.0], [1.9, -0.1]])
    z = np.array([[[10.0, 0.5]], [[10.5, 0.45]], [[9.8, 0.52]]])
    engine = SlamEngine(make_rule("ukf"), Bicycle(), RangeBearing(), RangeBearingInverse())
    engine.predict(batched, u, Q)
    engine.update(batched, [0], z, R)
    engine.augment(batched, [5], z[:, 0] + rng.normal(size=(3, 2)) * 0.01, R)
    for b, s in enumerate(states):
        engine.predict(s, u[b], Q)
        engine.update(s, [0], z[b], R)
    for b, s in enumerate(states):
        np.testing.assert_allclose(batched.x[b, :7], s.x, atol=1e-12)
        np.testing.assert_allclose(batched.P[b, :7, :7], s.P, atol=1e-12)
