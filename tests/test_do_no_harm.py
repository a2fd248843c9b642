"""Do no harm in degenerate geometry (issue 12 item 4): the DoNoHarm update policy of the SLAM step."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from sigmaslam.errors import ParameterError
from sigmaslam.gaussian import make_rule
from sigmaslam.slam.association import Association, Decision
from sigmaslam.slam.degenerate import DoNoHarm, pose_information, weak_directions
from sigmaslam.slam.engine import SlamEngine
from sigmaslam.slam.observations import Measurements
from sigmaslam.slam.planes import PlaneAugmentation, PlaneObservation, SE3Motion
from sigmaslam.slam.state import SlamState

R_PLANE = np.diag([1e-4, 1e-4, 1e-4, 1e-4])


def _state(landmarks: list[np.ndarray], landmark_sigma: list[float], normal_sigma: float | None = None
           ) -> SlamState:
    """A vehicle at the origin (σ 0.1 m, 0.02 rad) with plane landmarks of independent covariance
    (σ of d ``landmark_sigma``, of each normal component ``normal_sigma``, the same when None)."""
    state = SlamState.initial(np.zeros(6), np.diag([0.1**2] * 3 + [0.02**2] * 3))
    for lid, (m, s) in enumerate(zip(landmarks, landmark_sigma)):
        sn = s if normal_sigma is None else normal_sigma
        state.append(lid, np.asarray(m, float), np.diag([sn**2] * 3 + [s**2]), np.zeros((6 + 4 * lid, 4)))
    return state


def _policy(rule: str = "ekf", ratio: float = 0.1):
    engine = SlamEngine(make_rule(rule, rng=np.random.default_rng(0)), SE3Motion(), PlaneObservation(),
                        PlaneAugmentation(), sequential=False)
    guard = DoNoHarm(PlaneObservation(), ratio, 0.999)

    def update(state, association, measurements):
        matches = association.matches
        if not matches:
            return []
        z, R = measurements.select([i for i, _ in matches])
        return engine.update(state, [lid for _, lid in matches], z, R)[1]

    return guard, guard.wrap(SimpleNamespace(engine=engine), update)


def _matches(n: int) -> Association:
    return Association([Decision(i, "match", i, 0.0) for i in range(n)])


def test_weak_directions_are_the_generalized_eigenvectors_below_the_ratio():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((6, 6))
    P = A @ A.T + 6 * np.eye(6)
    L = np.linalg.cholesky(P)
    lam = np.array([0.0, 0.05, 0.2, 1.0, 5.0, 50.0])      # information ratios
    U = np.linalg.qr(rng.standard_normal((6, 6)))[0]
    Li = np.linalg.inv(L)
    info = Li.T @ U @ np.diag(lam) @ U.T @ Li             # Lᵀ I L = U diag(λ) Uᵀ
    _, Uw, lw = weak_directions(P, info, 0.1)
    assert Uw.shape == (6, 2)
    np.testing.assert_allclose(np.sort(lw), lam[:2], atol=1e-9)
    np.testing.assert_allclose(np.abs(Uw.T @ U[:, :2]) @ np.ones(2), [1, 1], atol=1e-9)
    Hv = rng.standard_normal((3, 4, 6))
    R = np.broadcast_to(np.diag([1.0, 2.0, 3.0, 4.0]), (3, 4, 4))
    want = sum(h.T @ np.linalg.inv(r) @ h for h, r in zip(Hv, R))
    np.testing.assert_allclose(pose_information(Hv, R), want, rtol=1e-12)


def test_a_wall_alone_moves_the_pose_only_along_its_normal_with_the_projected_gain_covariance():
    """One wall (normal x) constrains x translation, pitch and yaw; y, z and roll (zero information)
    must not move, and the vehicle covariance is the Joseph form of the projected gain, to round-off."""
    wall = np.array([-1.0, 0.0, 0.0, 5.0])
    state = _state([wall], [1e-3])
    x0, P0 = state.x.copy(), state.P.copy()
    obs = PlaneObservation()
    z = obs(np.array([0.05, 0.04, -0.03, 0.01, 0.02, -0.01]), wall)[None]   # the vehicle is elsewhere
    guard, update = _policy()
    update(state, _matches(1), Measurements(z, R_PLANE[None]))
    assert guard.last_weak == 3
    # the independent linear computation: H at the prior, K = P Hᵀ S⁻¹, Π from the reduction
    Hv, Hm = obs.jacobian(x0[:6], x0[6:10])
    H = np.hstack([Hv, Hm])
    S = H @ P0 @ H.T + R_PLANE
    K = P0 @ H.T @ np.linalg.inv(S)
    G = K @ S @ K.T
    L, Uw, _ = weak_directions(P0[:6, :6], Hv.T @ np.linalg.inv(R_PLANE) @ Hv, 0.1)
    M = np.eye(10)
    M[:6, :6] = np.eye(6) - L @ Uw @ Uw.T @ np.linalg.inv(L)
    Kp = M @ K
    nu = z[0] - obs(x0[:6], x0[6:10])
    np.testing.assert_allclose(state.x[:6], x0[:6] + Kp[:6] @ nu, atol=1e-12)
    IKH = np.eye(10) - Kp @ H
    joseph = IKH @ P0 @ IKH.T + Kp @ R_PLANE @ Kp.T
    tol = 20 * np.finfo(float).eps * np.abs(P0).max()
    np.testing.assert_allclose(state.P[:6, :6], joseph[:6, :6], atol=tol)
    # nothing moved along the weak directions, which kept their prior variance
    white = np.linalg.solve(L, state.x[:6] - x0[:6])
    np.testing.assert_allclose(Uw.T @ white, 0.0, atol=1e-12)
    # and the vehicle block is P⁺ plus what the update took off along them
    Li = np.linalg.inv(L)
    plain = P0 - G
    back = L @ Uw @ (Uw.T @ Li @ G[:6, :6] @ Li.T @ Uw) @ Uw.T @ L.T
    np.testing.assert_allclose(state.P[:6, :6], plain[:6, :6] + back, atol=tol)


@pytest.mark.parametrize("rule", ["ekf", "ukf", "ckf", "rspkf"])
def test_a_fully_constrained_scan_is_the_plain_update(rule):
    planes = [np.array([-1.0, 0, 0, 4.0]), np.array([0, -1.0, 0, 3.0]), np.array([0, 0, 1.0, 1.0]),
              np.array([0.6, 0.8, 0, 6.0])]
    obs = PlaneObservation()
    z = obs(np.broadcast_to([0.02, -0.03, 0.01, 0.005, -0.004, 0.01], (4, 6)), np.array(planes))
    a, b = _state(planes, [1e-3] * 4), _state(planes, [1e-3] * 4)
    guard, update = _policy(rule)
    update(a, _matches(4), Measurements(z, np.broadcast_to(R_PLANE, (4, 4, 4))))
    plain_engine = SlamEngine(make_rule(rule, rng=np.random.default_rng(0)), SE3Motion(), obs,
                              PlaneAugmentation(), sequential=False)
    plain_engine.update(b, [0, 1, 2, 3], z, np.broadcast_to(R_PLANE, (4, 4, 4)))
    assert guard.last_weak == 0
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


def test_a_match_that_disagrees_along_a_weak_direction_is_discarded_and_logged():
    """A wall measured with σ_d = 1 m (its normal to 1e-3) tells little about x (information ratio
    0.01) while it fixes pitch and yaw: a measurement 3.8 m off (χ² 14.3 on the 1 weak dof, above its
    0.999 gate 10.8, although inside the 3-dof association gate 16.3) is discarded with the reason; a
    consistent one is fused."""
    wall = np.array([-1.0, 0.0, 0.0, 5.0])
    obs = PlaneObservation()
    far = obs(np.array([3.8, 0, 0, 0, 0, 0]), wall)[None]
    R_far = np.diag([1e-6, 1e-6, 1e-6, 1.0])[None]
    state = _state([wall], [1e-3])
    guard, update = _policy()
    association = _matches(1)
    records = update(state, association, Measurements(far, R_far))
    assert records == [] and association.decisions[0].kind == "discard"
    assert "weakly observed" in association.decisions[0].reason
    np.testing.assert_array_equal(state.x[:6], np.zeros(6))
    near = obs(np.zeros(6), wall)[None]
    association = _matches(1)
    update(_state([wall], [1e-3]), association, Measurements(near, R_far))
    assert association.decisions[0].kind == "match"


def test_screening_rejects_at_the_gate_rate_when_the_models_hold():
    """Measurements drawn from the model's own innovation distribution are discarded at about
    1 − gate_probability: at most 5 binomial standard errors (and 3 draws) above 0.001 over 500 draws."""
    rng = np.random.default_rng(7)
    wall = np.array([-1.0, 0.0, 0.0, 5.0])
    obs = PlaneObservation()
    guard, _ = _policy()
    n, rejected = 500, 0
    R_weak = np.diag([1e-6, 1e-6, 1e-6, 0.5**2])[None]   # x weakly observed: ratio 0.04
    for _ in range(n):
        state = _state([wall], [0.05])
        truth_v = rng.multivariate_normal(np.zeros(6), state.P[:6, :6])
        truth_m = wall + rng.normal(0.0, 0.05, 4)
        z = obs(truth_v, truth_m)[None] + rng.multivariate_normal(np.zeros(4), R_weak[0])
        association = _matches(1)
        guard.screen(state, association, Measurements(z, R_weak))
        rejected += association.decisions[0].kind == "discard"
    p = 0.001
    assert rejected / n <= p + 5 * np.sqrt(p * (1 - p) / n) + 3.0 / n


def test_bad_settings_are_refused():
    with pytest.raises(ParameterError):
        DoNoHarm(PlaneObservation(), information_ratio=0.0)
    with pytest.raises(ParameterError):
        DoNoHarm(PlaneObservation(), gate_probability=1.0)
    assert chi2.ppf(0.999, 1) > 10
