"""Numerical stress of the filter core and the SLAM engine (issue 7, part 2).

Thousands of random predict / update / augment steps for every rule (ekf, ukf, ckf, rspkf) with
ill-conditioned covariances (condition numbers up to 1e12), near-singular plane measurement
covariances (4×4 of rank 3 plus a tiny floor), headings and bearings at ±π and pitch within 1e-7 rad
of ±90°. After every step: no NaN or Inf, the covariance symmetric and positive semi-definite
within a relative tolerance, plane normals of unit length; repairs are counted with
:class:`~sigmaslam.filter.CovarianceHealth`. The totals are printed (run with ``-s``) for
docs/reliability.md.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sigmaslam.filter import CovarianceHealth, augment, predict, update
from sigmaslam.gaussian import RULE_NAMES, make_rule
from sigmaslam.geometry import matrix_to_rpy, rpy_to_matrix, wrap_angle
from sigmaslam.slam.engine import SlamEngine
from sigmaslam.slam.manifolds import RotationTranslation
from sigmaslam.slam.models2d import Bicycle, RangeBearing, RangeBearingInverse
from sigmaslam.slam.planes import (
    AdditiveEulerMotion,
    ManifoldMotion,
    ManifoldPlaneAugmentation,
    ManifoldPlaneObservation,
    PlaneAugmentation,
    PlaneObservation,
    SE3Motion,
    plane_measurement_noise,
    vehicle_rpy_state,
)
from sigmaslam.slam.state import SlamState

#: every test runs with the compiled kernels and with the numpy reference
pytestmark = pytest.mark.usefixtures("backend")

#: PSD tolerance, from round-off: an operation's output entries are inner products of length m ≤ n
#: whose error is at most m·ε times the product of magnitudes, and by Cauchy-Schwarz those are
#: bounded by the largest covariance M the operation read or wrote; that error moves an eigenvalue
#: by at most n·ε·M, and numpy's symmetric eigensolver (backward stable) errs by as much again,
#: doubled for the symmetrization: λmin ≥ −4·n·ε·M. After an update or an augmentation M is the
#: largest ‖P‖ of the current cycle of operations (predict, update, augment): an update that
#: removes most of the variance (cancellation) leaves round-off of its input's size, and an
#: augmentation keeps its input as a principal block. After a prediction M is the predicted
#: covariance itself: the filter adds the regression's carried round-off to the predicted block
#: (``filter._roundoff_margin``), so even a gain that contracts a huge prior variance (the EKF
#: leaving gimbal lock: 1.7e8 → 1.8e-3) must give a result PSD to its own round-off.
PSD_FACTOR = 4.0
EPS = float(np.finfo(float).eps)
#: symmetry tolerance relative to the largest entry
SYM_RTOL = 1e-12
#: checks per cycle of operations (predict, update, augment) that the reference scale M spans
CYCLE = 3


class Tally:
    """Per-test counters: steps checked, worst λmin / (n·ε·M) seen (the tolerance is PSD_FACTOR)."""

    def __init__(self) -> None:
        self.steps = 0
        self.worst = np.inf
        self.recent: list[float] = []

    def reset(self) -> None:
        """A new, independent covariance follows: forget the scales of the previous ones."""
        self.recent = []

    def check(self, x: np.ndarray, P: np.ndarray, what: str) -> None:
        assert np.isfinite(x).all(), f"{what}: state has NaN/Inf"
        assert np.isfinite(P).all(), f"{what}: covariance has NaN/Inf"
        scale = np.max(np.abs(P), axis=(-2, -1), keepdims=True)
        asym = np.max(np.abs(P - np.swapaxes(P, -1, -2)) / np.maximum(scale, 1e-300))
        assert asym <= SYM_RTOL, f"{what}: covariance not symmetric ({asym:.2e})"
        lam = np.linalg.eigvalsh(P)
        top = float(np.max(np.abs(lam)))
        if what.split()[1] == "predict":  # a new cycle: the prediction answers for its own scale
            self.recent = []
        self.recent = [*self.recent[-(CYCLE - 1):], top]
        unit = P.shape[-1] * EPS * max(self.recent)
        rel = float(np.min(lam[..., 0])) / max(unit, 1e-300)
        assert rel >= -PSD_FACTOR, (f"{what}: covariance not PSD (λmin = {rel:.2f}·n·ε·M, "
                                    f"λmin/λmax = {np.min(lam[..., 0]) / max(top, 1e-300):.2e})")
        self.worst = min(self.worst, rel)
        self.steps += 1


def ill_conditioned(rng: np.random.Generator, n: int, cond: float, scale: float = 1.0) -> np.ndarray:
    """A random SPD matrix with eigenvalues log-spaced from ``scale`` down to ``scale / cond``."""
    Q, R = np.linalg.qr(rng.standard_normal((n, n)))
    Q = Q * np.sign(np.diag(R))
    lam = scale * np.logspace(0.0, -math.log10(cond), n)
    P = (Q * lam) @ Q.T
    return 0.5 * (P + P.T)


def rank3_plane_covariance(rng: np.random.Generator, n: np.ndarray, sigma: float = 0.01,
                           tiny: float = 1e-14) -> np.ndarray:
    """A least-squares-fit-like 4×4 ``[n, d]`` covariance: rank 3 (tangent to the sphere) + ``tiny·I``."""
    t = np.linalg.svd(np.eye(3) - np.outer(n, n))[0][:, :2]  # tangent basis
    c = rng.uniform(-5, 5, 3)
    lam = sigma**2 * np.array([1.0 / rng.uniform(10, 1e4), 1.0 / rng.uniform(10, 1e4)])
    Cn = (t * lam) @ t.T
    C = np.zeros((4, 4))
    C[:3, :3] = Cn
    C[:3, 3] = C[3, :3] = -Cn @ c
    C[3, 3] = sigma**2 / 500 + c @ Cn @ c
    return C + tiny * np.eye(4)


def _report(name: str, tally: Tally, health: CovarianceHealth) -> None:
    print(f"\n[stress] {name}: {tally.steps} steps checked, health {health.as_dict()}, "
          f"worst λmin/(n·ε·M) {tally.worst:.2e}")


# --------------------------------------------------------------------------------------------
# the filter core on its own: random ill-conditioned Gaussians through nonlinear models
# --------------------------------------------------------------------------------------------

def _process(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """A smooth nonlinear process over any dimension (rotation-like coupling plus a control)."""
    y = x.copy()
    y[..., 0] = x[..., 0] + np.cos(x[..., -1]) * u[..., 0]
    y[..., 1:] = x[..., 1:] + 0.1 * np.sin(x[..., :-1]) + u[..., 1:2]
    return y


def _measure(x: np.ndarray) -> np.ndarray:
    return np.stack([np.hypot(x[..., 0], x[..., 1]) + 1.0, np.arctan2(x[..., 1], x[..., 0] + 3.0)], axis=-1)


def _wrap_second(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.asarray(a, dtype=float) - b
    d[..., 1] = wrap_angle(d[..., 1])
    return d


def _augment(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    return np.stack([x[..., 0] + z[..., 0] * np.cos(z[..., 1]), x[..., 1] + z[..., 0] * np.sin(z[..., 1])],
                    axis=-1)


@pytest.mark.parametrize("rule_name", RULE_NAMES)
def test_stress_filter_core_ill_conditioned(rule_name):
    """400 random problems × (predict, update, augment) with condition numbers up to 1e12."""
    rng = np.random.default_rng(7)
    rule = make_rule(rule_name, rng=np.random.default_rng(8))
    health = CovarianceHealth()
    tally = Tally()
    for trial in range(400):
        tally.reset()
        n = int(rng.integers(2, 9))
        cond = 10.0 ** rng.uniform(0, 12)
        x = rng.normal(0, 1, n)
        P = ill_conditioned(rng, n, cond, scale=10.0 ** rng.uniform(-4, 2))
        Q = ill_conditioned(rng, 2, 10.0 ** rng.uniform(0, 12), scale=10.0 ** rng.uniform(-6, 0))
        predict(rule, x, P, _process, u=rng.normal(0, 1, 2), Q=Q, health=health,
                indices=None if trial % 2 else np.arange(min(n, 3)))
        tally.check(x, P, f"{rule_name} predict #{trial}")
        R = ill_conditioned(rng, 2, 10.0 ** rng.uniform(0, 12), scale=10.0 ** rng.uniform(-8, 0))
        z = _measure(x) + rng.normal(0, 1, 2) * np.sqrt(np.diag(R))
        z[1] = wrap_angle(z[1] + (math.pi if trial % 5 == 0 else 0.0))  # bearings at ±π
        update(rule, x, P, _measure, z, R, residual=_wrap_second, health=health,
               indices=None if trial % 3 else np.arange(2), joseph=trial % 4 == 0)
        tally.check(x, P, f"{rule_name} update #{trial}")
        x, P = augment(rule, x, P, _augment, np.array([rng.uniform(0.1, 30), rng.uniform(-math.pi, math.pi)]),
                       R, indices=np.arange(2), health=health)
        tally.check(x, P, f"{rule_name} augment #{trial}")
    _report(f"core/{rule_name}", tally, health)
    assert tally.steps == 1200
    if rule_name in ("ekf", "ckf"):
        assert health.repairs == 0  # positive weights: nothing to repair


# --------------------------------------------------------------------------------------------
# 2D SLAM: bicycle + range-bearing, headings and bearings at ±π
# --------------------------------------------------------------------------------------------

def _slam2d_run(rule_name: str, steps: int, seed: int, batch: int | None = None,
                mode: str = "partial") -> tuple[Tally, CovarianceHealth]:
    rng = np.random.default_rng(seed)
    rule = make_rule(rule_name, rng=np.random.default_rng(seed + 1))
    obs = RangeBearing()
    engine = SlamEngine(rule, Bicycle(), obs, RangeBearingInverse(), mode=mode)
    x0 = np.array([0.0, 0.0, math.pi - 1e-12])
    P0 = ill_conditioned(rng, 3, 1e12, scale=1e-2)
    lead = () if batch is None else (batch,)
    if batch:
        x0, P0 = np.tile(x0, (batch, 1)), np.tile(P0, (batch, 1, 1))
    state = SlamState.initial(x0, P0)
    tally = Tally()
    Q_choices = [np.diag([1.0, math.radians(1.0) ** 2]), np.diag([1e-12, 1e-12]),
                 ill_conditioned(rng, 2, 1e12, scale=1.0)]
    R_choices = [np.diag([1.0, math.radians(1.0) ** 2]), np.diag([1e2, 1e-10]),
                 ill_conditioned(rng, 2, 1e12, scale=1e-2)]
    next_id = 0
    for k in range(steps):
        u = np.stack([rng.uniform(0, 5, lead), rng.uniform(-0.6, 0.6, lead)], axis=-1)
        engine.predict(state, u, Q_choices[k % 3])
        tally.check(state.x, state.P, f"{rule_name} predict #{k}")
        R = R_choices[(k // 3) % 3]
        ids = state.landmark_ids
        if ids:
            seen = [ids[i] for i in rng.choice(len(ids), size=min(3, len(ids)), replace=False)]
            zhat = np.stack([obs(state.vehicle, state.landmark(lid)) for lid in seen], axis=-2)
            noise = rng.standard_normal(zhat.shape) * np.sqrt(np.diag(R))
            if k % 17 == 0:
                noise[..., 0] += 50.0  # an outlier
            z = zhat + noise
            z[..., 0] = np.abs(z[..., 0])
            z[..., 1] = wrap_angle(z[..., 1])
            engine.update(state, seen, z, R, sequential=bool(k % 2))
            tally.check(state.x, state.P, f"{rule_name} update #{k}")
        if len(ids) < 12 and k % 4 == 0:
            bearing = math.pi - 1e-9 if k % 8 == 0 else -math.pi + 1e-9  # behind the vehicle, at ±π
            z = np.broadcast_to([rng.uniform(1, 30), bearing], (*lead, 1, 2))
            engine.augment(state, [next_id], z, R)
            next_id += 1
            tally.check(state.x, state.P, f"{rule_name} augment #{k}")
        assert np.all(np.abs(state.vehicle[..., 2]) <= math.pi)
    return tally, engine.health


@pytest.mark.parametrize("rule_name", ["ekf", "ukf", "ckf", "rspkf"])
def test_stress_slam2d_angles_at_pi(rule_name):
    tally, health = _slam2d_run(rule_name, steps=600, seed=11)
    _report(f"slam2d/{rule_name}", tally, health)
    assert tally.steps >= 1200


def test_ekf_update_indefinite_innovation_covariance():
    """A prior that is PSD only up to round-off and an SPD, ill-conditioned R: S = P_zz + R is then
    slightly indefinite; the update lifts it to a relative floor, counts the repair, and stays finite."""
    from sigmaslam.gaussian import Linearization
    from sigmaslam.linalg import is_psd

    c, s = math.cos(0.3), math.sin(0.3)
    V = np.array([[c, -s], [s, c]])
    P = V @ np.diag([-1e-13, 1e-2]) @ V.T  # λmin/λmax = -1e-11: what round-off leaves after updates
    R = V @ np.diag([1e-14, 1e-2]) @ V.T  # SPD, condition number 1e12
    assert is_psd(P)
    x = np.zeros(2)
    health = CovarianceHealth()
    update(Linearization(), x, P, lambda X: X, np.zeros(2), R, health=health)
    assert np.isfinite(P).all()
    assert health.repairs == 1 and health.by_operation == {"innovation": 1}


@pytest.mark.slow
@pytest.mark.parametrize("rule_name", RULE_NAMES)
def test_stress_slam2d_full_state_mode(rule_name):
    """The paper's literal formulation: the rule on the whole state at every step."""
    tally, health = _slam2d_run(rule_name, steps=300, seed=13, mode="full")
    _report(f"slam2d-full/{rule_name}", tally, health)
    assert tally.steps >= 600


@pytest.mark.slow
def test_stress_slam2d_batched_rspkf():
    """The Monte Carlo layout: 8 problems in lock-step, the stochastic rule (negative weights)."""
    tally, health = _slam2d_run("rspkf", steps=300, seed=12, batch=8)
    _report("slam2d-batch8/rspkf", tally, health)
    assert tally.steps > 600
    assert health.checks > 0


# --------------------------------------------------------------------------------------------
# planar SLAM: pitch near ±90°, near-singular plane covariances
# --------------------------------------------------------------------------------------------

def _random_planes(rng: np.random.Generator, count: int) -> np.ndarray:
    n = rng.standard_normal((count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return np.column_stack([n, rng.uniform(-20, 20, count)])


def _planes_run(rule_name: str, motion, steps: int, seed: int, lock: float = 1e-7
                ) -> tuple[Tally, CovarianceHealth]:
    """``lock``: how close to pitch ±90° the pose is swung every tenth step (0: exactly, which only
    the manifold formulation represents; the vector ones stay 1e-7 rad away)."""
    rng = np.random.default_rng(seed)
    rule = make_rule(rule_name, rng=np.random.default_rng(seed + 1))
    manifold = isinstance(motion, ManifoldMotion)
    obs = ManifoldPlaneObservation() if manifold else PlaneObservation()
    engine = SlamEngine(rule, motion, obs, ManifoldPlaneAugmentation() if manifold else PlaneAugmentation(),
                        mode="partial")
    half = math.pi / 2
    x0 = np.array([0.0, 0.0, 0.0, math.pi - 1e-12, half - lock, -math.pi + 1e-12])  # gimbal lock
    if manifold:
        x0 = RotationTranslation.from_rpy_state(x0)
    state = SlamState.initial(x0, ill_conditioned(rng, 6, 1e12, scale=1e-2))
    world = _random_planes(rng, 10)
    tally = Tally()
    tally.norm_drift = 0.0
    Q_choices = [np.diag([1e-4] * 3 + [1e-6] * 3), ill_conditioned(rng, 6, 1e12, scale=1e-3),
                 np.diag([1e-12] * 6)]
    for k in range(steps):
        u = np.concatenate([rng.normal(0, 0.5, 3), rng.normal(0, 0.05, 3)])
        if k % 10 == 0:  # swing the pitch back to within `lock` rad of ±90°
            rpy = vehicle_rpy_state(state.vehicle)[3:6].copy()
            target = np.array([rpy[0], math.copysign(half - lock, rpy[1]), rpy[2]])
            if isinstance(motion, SE3Motion | ManifoldMotion):  # R_k = R_{k-1} ΔR → ΔR = R_{k-1}ᵀ R_target
                u[3:6] = matrix_to_rpy(rpy_to_matrix(rpy).T @ rpy_to_matrix(target))
            else:  # eq 30 adds the angles
                u[3:6] = target - rpy
        engine.predict(state, u, Q_choices[k % 3])
        tally.check(state.x, state.P, f"{rule_name} predict #{k}")
        if k % 10 == 0:
            assert abs(abs(vehicle_rpy_state(state.vehicle)[4]) - half) < 0.05
        ids = state.landmark_ids
        if ids:
            seen = [ids[i] for i in rng.choice(len(ids), size=min(3, len(ids)), replace=False)]
            zs, Rs = [], []
            for lid in seen:
                zhat = obs(state.vehicle, state.landmark(lid))
                C = rank3_plane_covariance(rng, zhat[:3] / np.linalg.norm(zhat[:3]))
                R = C if k % 2 else plane_measurement_noise(C)  # raw rank 3 + 1e-14, or with the floors
                z = rng.multivariate_normal(zhat, C + 1e-12 * np.eye(4))
                zs.append(z)
                Rs.append(R)
            sequential = bool(k % 3)
            engine.update(state, seen, np.array(zs), np.array(Rs), sequential=sequential)
            tally.check(state.x, state.P, f"{rule_name} update #{k}")
            # the engine restores ‖n‖ = 1 on the landmarks of the last update it made
            for lid in seen[-1:] if sequential else seen:
                assert abs(np.linalg.norm(state.landmark(lid)[:3]) - 1.0) < 1e-12
        if len(ids) < len(world) and k % 3 == 0:
            lid = len(ids)
            z = obs(state.vehicle, world[lid])
            C = rank3_plane_covariance(rng, z[:3] / np.linalg.norm(z[:3]))
            engine.augment(state, [lid], z[None, :], C[None] if k % 2 else plane_measurement_noise(C)[None])
            tally.check(state.x, state.P, f"{rule_name} augment #{k}")
            assert abs(np.linalg.norm(state.landmark(lid)[:3]) - 1.0) < 1e-12
        for lid in state.landmark_ids:  # the others drift only through their correlations
            drift = abs(np.linalg.norm(state.landmark(lid)[:3]) - 1.0)
            tally.norm_drift = max(tally.norm_drift, drift)
            assert drift < 1e-3
    return tally, engine.health


@pytest.mark.parametrize("rule_name", RULE_NAMES)
def test_stress_planes_pitch_near_90(rule_name):
    tally, health = _planes_run(rule_name, SE3Motion(), steps=300, seed=21)
    _report(f"planes-se3/{rule_name}", tally, health)
    print(f"[stress] planes-se3/{rule_name}: largest |‖n‖ − 1| of the landmarks not updated "
          f"{tally.norm_drift:.1e}")
    assert tally.steps > 600


@pytest.mark.parametrize("rule_name", RULE_NAMES)
def test_stress_planes_manifold_exact_gimbal_lock(rule_name):
    """The manifold formulation (the default) with the pitch swung to exactly ±90° every tenth step;
    the landmark blocks are 3×3 on S² × R (no radial floor, no renormalization)."""
    tally, health = _planes_run(rule_name, ManifoldMotion(), steps=300, seed=23, lock=0.0)
    _report(f"planes-manifold/{rule_name}", tally, health)
    assert tally.steps > 600
    assert health.by_operation.get("predict", 0) == 0


@pytest.mark.slow
@pytest.mark.parametrize("rule_name", RULE_NAMES)
def test_stress_planes_additive_euler(rule_name):
    tally, health = _planes_run(rule_name, AdditiveEulerMotion(), steps=200, seed=22)
    _report(f"planes-euler/{rule_name}", tally, health)
    assert tally.steps > 400
