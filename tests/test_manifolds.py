"""The manifold formulation (issue 13): the maps of SO(3) × R³ and S² × R, the models' tangent
Jacobians, and the engine's chart path against the vector formulation and against the maths.

Tolerances: a map made of a few dozen floating-point operations on numbers of order one errs by a
few dozen units of ε (:data:`MAP_TOL`); central differences of step ``h`` err by ``O(h²)`` plus
``O(ε/h)`` (:data:`FD_TOL` for ``h = 1e-6``: ~1e-10 of truncation and round-off, times a margin of
the second derivatives' size).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sigmaslam.filter import CovarianceHealth
from sigmaslam.gaussian import RULE_NAMES, make_rule
from sigmaslam.geometry import matrix_to_quaternion, matrix_to_rpy, quaternion_to_matrix, rpy_to_matrix
from sigmaslam.slam.engine import SlamEngine
from sigmaslam.slam.manifolds import (
    OrientedPlane,
    RotationTranslation,
    quaternion_exp,
    quaternion_log,
    so3_right_jacobian,
    sphere_exp,
    sphere_log,
)
from sigmaslam.slam.planes import (
    ManifoldMotion,
    ManifoldPlaneObservation,
    SE3Motion,
    make_plane_models,
    vehicle_rpy_state,
)
from sigmaslam.slam.state import SlamState

EPS = float(np.finfo(float).eps)
MAP_TOL = 64 * EPS
FD_TOL = 1e-7


def _unit(rng, n):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _poses(rng, n):
    q = Rotation.random(n, random_state=rng).as_quat()  # [x, y, z, w]
    q[q[:, 3] < 0] *= -1
    return np.column_stack([rng.normal(0, 5, (n, 3)), q])


def test_quaternion_maps_match_scipy():
    rng = np.random.default_rng(0)
    w = rng.standard_normal((200, 3))
    w *= rng.uniform(0, math.pi - 1e-3, (200, 1)) / np.linalg.norm(w, axis=1, keepdims=True)
    w[:5] *= 1e-9  # the series branch
    q = quaternion_exp(w)
    ref = Rotation.from_rotvec(w).as_quat()
    assert np.allclose(q * np.sign(q[:, 3:4]), ref * np.sign(ref[:, 3:4]), atol=MAP_TOL)
    assert np.allclose(quaternion_log(q), w, atol=MAP_TOL * 10)  # ‖w‖ up to π − 1e-3: κ ≤ 1/sin


def test_pose_retract_local_are_inverse():
    rng = np.random.default_rng(1)
    M = RotationTranslation()
    x = _poses(rng, 100)
    d = rng.standard_normal((100, 6))
    d[:, 3:] *= 2.5 / np.linalg.norm(d[:, 3:], axis=1, keepdims=True) * rng.uniform(0, 1, (100, 1))
    y = M.retract(x, d)
    assert np.allclose(np.linalg.norm(y[:, 3:], axis=1), 1.0, atol=MAP_TOL)
    assert np.allclose(M.local(y, x), d, atol=MAP_TOL * 10)
    # R(y) = R(x) Exp(δθ), p(y) = p(x) + δp
    Ry = quaternion_to_matrix(y[:, 3:])
    assert np.allclose(Ry, quaternion_to_matrix(x[:, 3:]) @ Rotation.from_rotvec(d[:, 3:]).as_matrix(),
                       atol=MAP_TOL)


def test_plane_retract_local_are_inverse():
    rng = np.random.default_rng(2)
    M = OrientedPlane()
    x = np.column_stack([_unit(rng, 100), rng.normal(0, 10, 100)])
    x[:10, :3] = [0.0, 0.0, 1.0]  # floors: the x-axis branch of the tangent basis
    d = rng.standard_normal((100, 3)) * [0.7, 0.7, 3.0]
    y = M.retract(x, d)
    assert np.allclose(np.linalg.norm(y[:, :3], axis=1), 1.0, atol=MAP_TOL)
    assert np.allclose(M.local(y, x), d, atol=MAP_TOL * 10)
    # the angle between the normals is the tangent step's length
    ang = np.arccos(np.clip(np.sum(x[:, :3] * y[:, :3], axis=1), -1, 1))
    assert np.allclose(ang, np.linalg.norm(d[:, :2], axis=1), atol=1e-7)


def test_sphere_log_is_inverse_of_exp_near_zero():
    n = np.array([0.0, 0.6, 0.8])
    v = np.array([1.0, 0.0, 0.0]) * 1e-9
    assert np.allclose(sphere_log(sphere_exp(n, v), n), v, atol=1e-22)


def test_transport_jacobians_against_finite_differences():
    rng = np.random.default_rng(3)
    h = 1e-6
    Mv = RotationTranslation()
    x = _poses(rng, 20)
    d = rng.normal(0, 0.3, (20, 6))
    J = Mv.transport(d)
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        col = (Mv.local(Mv.retract(x, d + e), Mv.retract(x, d))
               - Mv.local(Mv.retract(x, d - e), Mv.retract(x, d))) / (2 * h)
        assert np.allclose(J[:, :, j], col, atol=FD_TOL)
    # J_r against its definition Exp(w + ε) = Exp(w) Exp(J_r ε)
    w = rng.normal(0, 1, 3)
    eps = rng.normal(0, 1e-7, 3)
    lhs = Rotation.from_rotvec(w + eps).as_matrix()
    rhs = Rotation.from_rotvec(w).as_matrix() @ Rotation.from_rotvec(so3_right_jacobian(w) @ eps).as_matrix()
    assert np.allclose(lhs, rhs, atol=1e-13)


def test_plane_tangent_jacobian_against_central_differences():
    """The analytic ``ManifoldPlaneObservation.tangent_jacobian`` and the engine's chart differences."""
    rng = np.random.default_rng(4)
    obs = ManifoldPlaneObservation()
    engine = SlamEngine(make_rule("ekf"), ManifoldMotion(), obs, make_plane_models("manifold")[2])
    xv = _poses(rng, 1)[0]
    xm = np.column_stack([_unit(rng, 8), rng.normal(0, 10, 8)])
    XV = np.broadcast_to(xv, (8, 7))
    Hv, Hm = obs.tangent_jacobian(XV, xm)
    engine.observation = _WithoutJacobian(obs)
    Nv, Nm = engine._tangent_jacobians(XV, xm, obs(XV, xm))
    assert np.allclose(Hv, Nv, atol=FD_TOL * 100)  # ‖p‖ ≈ 10: second derivatives of that size
    assert np.allclose(Hm, Nm, atol=FD_TOL * 100)


class _WithoutJacobian:
    """An observation model without its analytic tangent Jacobian (the engine differences it)."""

    def __init__(self, obs):
        self._obs = obs

    def __call__(self, xv, xm):
        return self._obs(xv, xm)


def _planes_engine(rule_name: str, motion: str, seed: int = 0) -> SlamEngine:
    m, o, a = make_plane_models(motion)
    return SlamEngine(make_rule(rule_name, rng=np.random.default_rng(seed)), m, o, a)


def test_manifold_prediction_matches_the_vector_formulation_to_second_order():
    """One EKF prediction from the same Gaussian: the means agree exactly (the same composition) and
    the rpy covariance is the tangent one through ``E = ∂rpy(R̂ Exp(δθ))/∂δθ``, to O(σ) relative."""
    rpy = np.array([0.3, -0.4, 1.2])
    x_rpy = np.r_[1.0, 2.0, 0.5, rpy]
    M = RotationTranslation()
    x_q = M.from_rpy_state(x_rpy)
    sigma = 1e-4
    P_t = np.diag([sigma**2] * 6)
    # the same Gaussian in rpy coordinates: E P_t Eᵀ with E by central differences
    E = np.eye(6)
    for j in range(3, 6):
        e = np.zeros(6)
        e[j] = 1e-6
        E[:, j] = (vehicle_rpy_state(M.retract(x_q, e)) - vehicle_rpy_state(M.retract(x_q, -e)))[:] / 2e-6
    P_rpy = E @ P_t @ E.T
    u = np.r_[0.5, 0.1, 0.0, 0.05, -0.02, 0.3]
    Q = np.diag([1e-4] * 3 + [1e-6] * 3)
    s_q = SlamState.initial(x_q, P_t)
    s_r = SlamState.initial(x_rpy, P_rpy)
    _planes_engine("ekf", "manifold").predict(s_q, u, Q)
    _planes_engine("ekf", "se3").predict(s_r, u, Q)
    assert np.allclose(vehicle_rpy_state(s_q.vehicle), s_r.vehicle, atol=1e-12)
    x1 = s_q.vehicle
    E1 = np.eye(6)
    for j in range(3, 6):
        e = np.zeros(6)
        e[j] = 1e-6
        E1[:, j] = (vehicle_rpy_state(M.retract(x1, e)) - vehicle_rpy_state(M.retract(x1, -e))) / 2e-6
    mapped = E1 @ s_q.P @ E1.T
    scale = np.sqrt(np.outer(np.diag(s_r.P), np.diag(s_r.P)))
    assert np.all(np.abs(mapped - s_r.P) <= 1e-3 * scale + 1e-15)


@pytest.mark.usefixtures("backend")
@pytest.mark.parametrize("rule_name", RULE_NAMES)
def test_predictions_at_exact_gimbal_lock_need_no_repair(rule_name):
    """10⁴ predictions of random large rotations (50 problems in lock-step × 200 steps), every tenth
    one to pitch exactly ±90°, with three plane landmarks correlated to the pose: never a PSD repair
    in a prediction, ``P`` PSD to its round-off (λmin ≥ −4·n·ε·‖P‖, the bound derived in
    tests/test_stress_numerics.py), the quaternion of unit norm."""
    rng = np.random.default_rng(6)
    B = 50
    engine = _planes_engine(rule_name, "manifold", seed=7)
    health = CovarianceHealth()
    engine.health = health
    x0 = np.tile(ManifoldMotion.initial_mean(np.eye(4)), (B, 1))
    state = SlamState.initial(x0, np.tile(np.diag([1e-2] * 3 + [1e-3] * 3), (B, 1, 1)))
    M = RotationTranslation()
    for lid in range(3):
        z = np.column_stack([_unit(rng, B), rng.uniform(-10, 10, B)])[:, None, :]
        engine.augment(state, [lid], z, np.diag([1e-4, 1e-4, 1e-4, 1e-3]))
    Q = np.diag([1e-4] * 3 + [1e-5] * 3)
    worst = np.inf
    for k in range(200):
        u = np.column_stack([rng.normal(0, 1, (B, 3)), rng.uniform(-math.pi, math.pi, (B, 3)) * 0.5])
        if k % 10 == 0:  # to pitch exactly ±90°: ΔR = R_kᵀ R_target
            target = rpy_to_matrix(np.column_stack([rng.uniform(-3, 3, B),
                                                    np.where(rng.random(B) < 0.5, -1.0, 1.0) * math.pi / 2,
                                                    rng.uniform(-3, 3, B)]))
            u[:, 3:] = matrix_to_rpy(np.swapaxes(M.rotation(state.vehicle), -1, -2) @ target)
        engine.predict(state, u, Q)
        if k % 10 == 0:
            assert np.all(np.abs(np.abs(M.rotation(state.vehicle)[:, 2, 0]) - 1.0) < 1e-9)  # locked
        P = state.P
        assert np.isfinite(P).all() and np.isfinite(state.x).all()
        lam = np.linalg.eigvalsh(P)
        unit = P.shape[-1] * EPS * np.max(np.abs(lam), axis=-1)
        worst = min(worst, float(np.min(lam[:, 0] / unit)))
        assert np.all(np.abs(np.linalg.norm(state.vehicle[:, 3:], axis=-1) - 1.0) < MAP_TOL)
        if k % 20 == 19:  # keep the pose uncertainty bounded: a weak absolute fix now and then
            state.P[:, :6, :6] *= 0.5
            state.P[:, :6, 6:] *= math.sqrt(0.5)
            state.P[:, 6:, :6] *= math.sqrt(0.5)
    assert worst >= -4.0, f"λmin = {worst:.2f}·n·ε·‖P‖"
    assert health.by_operation.get("predict", 0) == 0, health.as_dict()


def test_plane_blocks_are_three_dimensional_and_unit():
    rng = np.random.default_rng(8)
    engine = _planes_engine("ukf", "manifold")
    state = SlamState.initial(ManifoldMotion.initial_mean(np.eye(4)), np.diag([1e-2] * 3 + [1e-3] * 3))
    z = np.array([[0.0, 0.0, 1.0, -1.5], [1.0, 0.0, 0.0, -4.0]])
    R = np.array([np.diag([1e-4, 1e-4, 1e-4, 1e-4])] * 2)
    engine.augment(state, [0, 1], z, R)
    assert state.tangent_dim == 6 + 3 + 3 and state.dim == 7 + 4 + 4
    for _ in range(20):
        engine.predict(state, np.r_[0.2, 0, 0, 0, 0, 0.05], np.diag([1e-4] * 3 + [1e-5] * 3))
        zhat = np.stack([engine.observation(state.vehicle, state.landmark(i)) for i in (0, 1)])
        noisy = zhat + rng.normal(0, 1e-3, zhat.shape)
        noisy[:, :3] /= np.linalg.norm(noisy[:, :3], axis=1, keepdims=True)
        engine.update(state, [0, 1], noisy, R)
    for lid in (0, 1):
        assert abs(np.linalg.norm(state.landmark(lid)[:3]) - 1.0) < MAP_TOL
        assert np.linalg.eigvalsh(state.landmark_cov(lid))[0] > 0  # full rank, no radial floor
    assert np.linalg.eigvalsh(state.P)[0] > 0


def test_manifold_and_vector_formulations_agree_on_a_small_problem():
    """The same noise-free plane measurements through both formulations: the poses agree to the
    second order of the (small) updates, and both recover the true pose."""
    rng = np.random.default_rng(9)
    planes = np.column_stack([_unit(rng, 6), rng.uniform(-8, 8, 6)])
    poses = []
    T = np.eye(4)
    for _ in range(15):
        dT = np.eye(4)
        dT[:3, :3] = rpy_to_matrix(rng.normal(0, 0.05, 3))
        dT[:3, 3] = rng.normal(0, 0.3, 3)
        T = T @ dT
        poses.append(T.copy())
    from sigmaslam.slam.planes import odometry_increment

    results = {}
    for motion in ("manifold", "se3"):
        engine = _planes_engine("ekf", motion)
        obs = engine.observation
        P0 = np.diag([1e-6] * 6)
        x0 = ManifoldMotion.initial_mean(np.eye(4)) if motion == "manifold" else np.zeros(6)
        state = SlamState.initial(x0, P0)
        Rm = np.diag([1e-6] * 4)
        prev = np.eye(4)
        for k, Tk in enumerate(poses):
            u = odometry_increment(prev, Tk)
            prev = Tk
            engine.predict(state, u, np.diag([1e-4] * 3 + [1e-5] * 3))
            xv_true = (ManifoldMotion.initial_mean(Tk) if motion == "manifold"
                       else np.r_[Tk[:3, 3], vehicle_rpy_state(ManifoldMotion.initial_mean(Tk))[3:]])
            z = obs(xv_true, planes)
            if k == 0:
                engine.augment(state, list(range(6)), z, np.broadcast_to(Rm, (6, 4, 4)))
            else:
                engine.update(state, list(range(6)), z, np.broadcast_to(Rm, (6, 4, 4)))
        results[motion] = vehicle_rpy_state(state.vehicle)
        truth = np.r_[poses[-1][:3, 3], vehicle_rpy_state(ManifoldMotion.initial_mean(poses[-1]))[3:]]
        assert np.allclose(results[motion], truth, atol=5e-3)
    assert np.allclose(results["manifold"], results["se3"], atol=5e-3)


def test_quaternion_round_trip_at_gimbal_lock_is_exact():
    """The stored rotation is the quaternion: at pitch exactly 90° nothing goes through Euler angles."""
    M = RotationTranslation()
    R = rpy_to_matrix(np.array([0.3, math.pi / 2, -1.1]))
    x = np.r_[0.0, 0.0, 0.0, matrix_to_quaternion(R)]
    for _ in range(1000):
        x = M.retract(x, np.r_[0, 0, 0, 1e-3, -2e-3, 0.5e-3])
        x = M.retract(x, np.r_[0, 0, 0, -1e-3, 2e-3, -0.5e-3])
    assert np.allclose(M.rotation(x), R, atol=1e-12)


def test_motion_of_the_mean_equals_the_se3_motion():
    rng = np.random.default_rng(10)
    x = np.column_stack([rng.normal(0, 3, (50, 3)), rng.uniform(-3, 3, (50, 3))])
    u = np.column_stack([rng.normal(0, 1, (50, 3)), rng.uniform(-1, 1, (50, 3))])
    a = vehicle_rpy_state(ManifoldMotion()(RotationTranslation.from_rpy_state(x), u))
    b = SE3Motion()(x, u)
    assert np.allclose(rpy_to_matrix(a[:, 3:]), rpy_to_matrix(b[:, 3:]), atol=MAP_TOL * 4)
    assert np.allclose(a[:, :3], b[:, :3], atol=1e-13)


def test_manifold_merge_matches_the_vector_merge():
    """Two landmarks that are one plane, merged on S² × R and on the 4-D planes from the same
    Gaussian (the tangent covariance embedded, plus the vector form's tiny radial floor): the kept
    planes agree to the second order of their difference (1e-2 here: 1e-4)."""
    from sigmaslam.slam.plane_merging import merge_planes

    rng = np.random.default_rng(11)
    n = np.array([0.6, 0.0, 0.8])
    planes = [np.r_[n, -3.0], np.r_[sphere_exp(n, np.array([0.0, 0.01, 0.0])), -3.01]]
    engines = {m: _planes_engine("ekf", m) for m in ("manifold", "se3")}
    A = rng.normal(0, 1, (12, 12))
    P_t = 1e-4 * (A @ A.T / 12 + np.eye(12))
    xv = ManifoldMotion.initial_mean(np.eye(4))
    s_m = SlamState.initial(xv, P_t[:6, :6])
    s_m.append(0, planes[0], P_t[6:9, 6:9], P_t[:6, 6:9])
    s_m.append(1, planes[1], P_t[9:, 9:], P_t[:9, 9:])
    Mp = OrientedPlane()
    T = np.zeros((14, 12))
    T[:6, :6] = np.eye(6)
    T[6:10, 6:9] = Mp.embedding(planes[0])
    T[10:, 9:] = Mp.embedding(planes[1])
    P_v = T @ P_t @ T.T + np.diag([0] * 6 + [1e-12] * 3 + [0] + [1e-12] * 3 + [0])
    s_v = SlamState.initial(np.zeros(6), P_v[:6, :6])
    s_v.append(0, planes[0], P_v[6:10, 6:10], P_v[:6, 6:10])
    s_v.append(1, planes[1], P_v[10:, 10:], P_v[:10, 10:])
    merge_planes(engines["manifold"], s_m, 0, 1)
    merge_planes(engines["se3"], s_v, 0, 1)
    assert s_m.n_landmarks == 1 and s_m.tangent_dim == 9
    assert abs(np.linalg.norm(s_m.landmark(0)[:3]) - 1.0) < MAP_TOL
    assert np.allclose(s_m.landmark(0), s_v.landmark(0), atol=1e-4)
    assert np.linalg.eigvalsh(s_m.P)[0] > 0


def test_reference_prior_from_the_manifold_tangent():
    """``[δp, δθ]`` → GTSAM's ``[ω, v]``: ``ω = δθ``, ``v = R̂ᵀ δp`` (checked on samples)."""
    from sigmaslam.reference.tangent import manifold_tangent_covariance

    rng = np.random.default_rng(12)
    T = np.eye(4)
    T[:3, :3] = rpy_to_matrix(np.array([0.2, -0.5, 2.0]))
    A = rng.normal(0, 1, (6, 6))
    C = A @ A.T
    d = rng.multivariate_normal(np.zeros(6), C, 200_000)
    xi = np.column_stack([d[:, 3:], d[:, :3] @ T[:3, :3]])
    # a sample covariance entry has a standard error ≤ max|C|·sqrt(2/n) ≈ 3.2e-3·max|C|: six of them
    assert np.allclose(np.cov(xi.T), manifold_tangent_covariance(T, C), atol=0.02 * np.abs(C).max())


def _scripted_run(engine: SlamEngine, state: SlamState, rng: np.random.Generator, steps: int,
                  batch: int | None) -> SlamState:
    """Predict, augment two planes, then update them for ``steps`` steps (per-problem inputs)."""
    lead = () if batch is None else (batch,)
    planes = np.array([[0.0, 0.0, 1.0, -1.5], [0.8, 0.6, 0.0, -4.0]])
    R = np.diag([1e-4, 1e-4, 1e-4, 1e-4])
    Q = np.diag([1e-4] * 3 + [1e-5] * 3)
    for k in range(steps):
        u = np.r_[0.3, 0.0, 0.0, 0.01, -0.02, 0.05] + rng.normal(0, 0.01, (*lead, 6))
        engine.predict(state, u, Q)
        z = engine.observation(state.vehicle[..., None, :], planes) + rng.normal(0, 1e-3, (*lead, 2, 4))
        z[..., :3] /= np.linalg.norm(z[..., :3], axis=-1, keepdims=True)
        if k == 0:
            engine.augment(state, [0, 1], z, R)
        else:
            engine.update(state, [0, 1], z, R)
    return state


@pytest.mark.parametrize("rule_name", ["ekf", "ukf"])
def test_batched_manifold_state_equals_separate_runs(rule_name):
    """Three problems in lock-step on the chart path give what three single runs give (the chart's
    per-point means are repeated for each problem's points)."""
    B = 3
    rng = np.random.default_rng(13)
    inputs = rng.integers(0, 2**31, B)
    x0 = ManifoldMotion.initial_mean(np.eye(4))
    P0 = np.diag([1e-3] * 3 + [1e-4] * 3)
    singles = []
    for b in range(B):
        s = SlamState.initial(x0, P0)
        engine = _planes_engine(rule_name, "manifold")
        singles.append(_scripted_run(engine, s, np.random.default_rng(inputs[b]), 6, None))
    batched = SlamState.initial(np.tile(x0, (B, 1)), np.tile(P0, (B, 1, 1)))

    class PerProblem:  # the batch's b-th row of every draw comes from the b-th single run's stream
        def __init__(self):
            self.rngs = [np.random.default_rng(i) for i in inputs]

        def normal(self, loc, scale, size):
            return np.stack([r.normal(loc, scale, size[1:]) for r in self.rngs])

    _scripted_run(_planes_engine(rule_name, "manifold"), batched, PerProblem(), 6, B)
    for b in range(B):
        assert np.allclose(batched.x[b], singles[b].x, atol=1e-12)
        assert np.allclose(batched.P[b], singles[b].P, atol=1e-15)


def test_full_and_partial_modes_agree_on_the_manifold():
    """The rule on the whole state and on the touched sub-state: the same EKF steps (the regression
    is exact for the linearization rule; both take the same central differences, whose truncation
    error is O(h²) = O(ε^(2/3)) ≈ 4e-11 relative: 1e-9 is 25 times that)."""
    states = {}
    for mode in ("partial", "full"):
        m, o, a = make_plane_models("manifold")
        engine = SlamEngine(make_rule("ekf"), m, o, a, mode=mode)
        s = SlamState.initial(ManifoldMotion.initial_mean(np.eye(4)), np.diag([1e-3] * 3 + [1e-4] * 3))
        states[mode] = _scripted_run(engine, s, np.random.default_rng(14), 6, None)
    assert np.allclose(states["full"].x, states["partial"].x, atol=1e-9)
    assert np.allclose(states["full"].P, states["partial"].P, atol=1e-9 * np.abs(states["partial"].P).max())


def test_plane_transport_is_the_jacobian_of_the_change_of_chart():
    """The closed form of ``OrientedPlane.transport`` against central differences of the maps
    (step 1e-6: truncation ~1e-12, round-off ~1e-10)."""
    rng = np.random.default_rng(15)
    M = OrientedPlane()
    x = np.column_stack([_unit(rng, 30), rng.normal(0, 5, 30)])
    x[:5, :3] = [0.0, 0.436, 0.9]  # right at the switch of the tangent basis
    x[:5, :3] /= np.linalg.norm(x[:5, :3], axis=1, keepdims=True)
    d = np.vstack([rng.normal(0, 0.3, (25, 3)), rng.normal(0, 1e-6, (5, 3))])
    J = M.transport(d, x)
    y = M.retract(x, d)
    h = 1e-6
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        col = (M.local(M.retract(x, d + e), y) - M.local(M.retract(x, d - e), y)) / (2 * h)
        assert np.allclose(J[:, :, j], col, atol=FD_TOL)


def test_scale_state_is_learned_from_the_planes():
    """An odometer that reads 2.5 % long, three orthogonal walls and the floor: the scale state of
    ``manifold-scale`` converges to 0.025 within four of its own posterior standard deviations, and
    with s = 0 the motion is that of ``manifold``."""
    from sigmaslam.slam.planes import ScaledManifoldMotion

    motion = ScaledManifoldMotion(walk=1e-4)
    x7 = ManifoldMotion.initial_mean(np.eye(4))
    u = np.r_[0.4, 0.1, 0.0, 0.0, 0.0, 0.05]
    assert np.allclose(motion(np.r_[x7, 0.0], u)[:7], ManifoldMotion()(x7, u), atol=MAP_TOL)
    m, o, a = make_plane_models("manifold-scale", 1e-4)
    engine = SlamEngine(make_rule("ukf"), m, o, a)
    state = SlamState.initial(m.initial_mean(np.eye(4)), np.diag([1e-6] * 3 + [1e-8] * 3 + [0.05**2]))
    planes = np.array([[1.0, 0.0, 0.0, -20.0], [0.0, 1.0, 0.0, -15.0], [0.0, 0.0, 1.0, 1.5],
                       [np.cos(0.3), np.sin(0.3), 0.0, 12.0]])
    rng = np.random.default_rng(16)
    T = np.eye(4)
    R = np.diag([1e-6] * 3 + [1e-4])
    for k in range(40):
        dT = np.eye(4)
        dT[:3, :3] = rpy_to_matrix(np.array([0.0, 0.0, 0.03]))
        dT[:3, 3] = [0.3, 0.0, 0.0]
        T = T @ dT
        u = np.r_[1.025 * dT[:3, 3], 0.0, 0.0, 0.03] + rng.normal(0, 1e-3, 6) * [1, 1, 1, 0.1, 0.1, 0.1]
        engine.predict(state, u, np.diag([1e-6] * 3 + [1e-8] * 3))
        z = o(ManifoldMotion.initial_mean(T), planes)
        z[:, 3] += rng.normal(0, 1e-2, 4)
        if k == 0:
            engine.augment(state, [0, 1, 2, 3], z, np.broadcast_to(R, (4, 4, 4)))
        else:
            engine.update(state, [0, 1, 2, 3], z, np.broadcast_to(R, (4, 4, 4)))
    s, sd = state.vehicle[7], math.sqrt(state.vehicle_cov[6, 6])
    print(f"s = {s:.4f} ± {sd:.4f}")
    assert sd < 0.01 and abs(s - 0.025) < 4 * sd, (s, sd)


def test_scale_noise_settings_reject_bad_values():
    from sigmaslam.errors import ParameterError
    from sigmaslam.pipeline.planar import NoiseSettings

    for bad in ({"odometry_scale_sigma": 0.0}, {"odometry_scale_sigma": -1.0},
                {"odometry_scale_walk": -1e-3}, {"odometry_scale_walk": float("nan")}):
        with pytest.raises(ParameterError, match="odometry_scale"):
            NoiseSettings(**bad)
