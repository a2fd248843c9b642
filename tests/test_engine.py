"""The generic SLAM engine: partial vs full mode, sequential vs stacked, batch, growth."""

import numpy as np
import pytest

from sigmaslam.gaussian import Cubature, Linearization, StochasticIntegration, Unscented
from sigmaslam.slam.engine import SlamEngine
from sigmaslam.slam.state import SlamState


class LinearMotion:
    """x_v⁺ = A x_v + B u (3-state vehicle, 2 controls)."""

    state_size, control_size, angle_indices = 3, 2, ()
    A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.2], [0.05, 0.0, 0.9]])
    B = np.array([[0.5, 0.0], [0.0, 1.0], [0.2, 0.3]])

    def __call__(self, xv, u):
        return xv @ self.A.T + u @ self.B.T


class LinearObservation:
    """z = x_m − C x_v (2D point landmark relative to a linear function of the vehicle)."""

    landmark_size, measurement_size = 2, 2
    C = np.array([[1.0, 0.0, 0.1], [0.0, 1.0, -0.2]])

    def __call__(self, xv, xm):
        return xm - xv @ self.C.T


class LinearAugmentation:
    landmark_size, measurement_size = 2, 2

    def __call__(self, xv, z):
        return z + xv @ LinearObservation.C.T


def rules():
    return [Linearization(), Unscented(kappa=1.0), Cubature(),
            StochasticIntegration(rng=np.random.default_rng(1))]


def run(engine, steps=6, seed=0, batch=None):
    rng = np.random.default_rng(seed)
    x0 = np.array([0.1, -0.2, 0.3])
    P0 = np.diag([0.01, 0.02, 0.03])
    if batch:
        x0, P0 = np.tile(x0, (batch, 1)), np.tile(P0, (batch, 1, 1))
    st = SlamState.initial(x0, P0)
    Q, R = np.diag([0.1, 0.05]), np.diag([0.2, 0.3])
    lid = 0
    lead = (batch,) if batch else ()
    for _ in range(steps):
        engine.predict(st, rng.standard_normal((*lead, 2)), Q, additive_noise=0.01 * np.eye(3))
        seen = st.landmark_ids[-3:]
        if seen:
            engine.update(st, seen, rng.standard_normal((*lead, len(seen), 2)), R)
        engine.augment(st, [lid, lid + 1], rng.standard_normal((*lead, 2, 2)), R)
        lid += 2
    return st


@pytest.mark.parametrize("rule", rules(), ids=repr)
def test_partial_and_full_modes_agree_on_linear_models(rule):
    m = (LinearMotion(), LinearObservation(), LinearAugmentation())
    a = run(SlamEngine(rule, *m, mode="partial"))
    b = run(SlamEngine(rule, *m, mode="full"))
    tol = 1e-8 if isinstance(rule, Linearization) else 1e-10
    assert a.dim == b.dim == 3 + 2 * 12
    np.testing.assert_allclose(a.x, b.x, atol=tol)
    np.testing.assert_allclose(a.P, b.P, atol=tol)


def test_sequential_and_stacked_updates_agree_on_linear_models():
    m = (LinearMotion(), LinearObservation(), LinearAugmentation())
    a = run(SlamEngine(Cubature(), *m, sequential=True))
    b = run(SlamEngine(Cubature(), *m, sequential=False))
    np.testing.assert_allclose(a.x, b.x, atol=1e-10)
    np.testing.assert_allclose(a.P, b.P, atol=1e-10)


def test_batched_state_matches_single_runs():
    m = (LinearMotion(), LinearObservation(), LinearAugmentation())
    batch = run(SlamEngine(Cubature(), *m), batch=3, seed=5)
    # With a batch the random inputs differ per member; replay member 0 alone with the same draws.
    rng = np.random.default_rng(5)
    single = SlamState.initial(np.array([0.1, -0.2, 0.3]), np.diag([0.01, 0.02, 0.03]))
    eng = SlamEngine(Cubature(), *m)
    lid = 0
    for _ in range(6):
        u = rng.standard_normal((3, 2))
        eng.predict(single, u[0], np.diag([0.1, 0.05]), additive_noise=0.01 * np.eye(3))
        seen = single.landmark_ids[-3:]
        if seen:
            z = rng.standard_normal((3, len(seen), 2))
            eng.update(single, seen, z[0], np.diag([0.2, 0.3]))
        z = rng.standard_normal((3, 2, 2))
        eng.augment(single, [lid, lid + 1], z[0], np.diag([0.2, 0.3]))
        lid += 2
    np.testing.assert_allclose(batch.x[0], single.x, atol=1e-10)
    np.testing.assert_allclose(batch.P[0], single.P, atol=1e-10)


def test_state_growth_keeps_landmark_blocks_and_removal():
    st = SlamState.initial(np.zeros(3), np.eye(3))
    for i in range(40):  # beyond the initial capacity
        st.append(100 + i, np.full(2, i), np.eye(2) * (i + 1), np.zeros((st.dim, 2)))
    assert st.dim == 83 and st.n_landmarks == 40
    np.testing.assert_array_equal(st.landmark(139), [39, 39])
    assert st.landmark_cov(120)[0, 0] == 21
    st.remove(105)
    assert not st.has(105) and st.dim == 81
    np.testing.assert_array_equal(st.landmark(139), [39, 39])
    np.testing.assert_array_equal(st.indices([106])[-2:], [13, 14])


def test_predict_observations_matches_linear_covariance():
    m = (LinearMotion(), LinearObservation(), LinearAugmentation())
    st = run(SlamEngine(Cubature(), *m), steps=2)
    eng = SlamEngine(Linearization(), *m)
    ids = st.landmark_ids[:3]
    zhat, C = eng.predict_observations(st, ids)
    Cm = LinearObservation.C
    H = np.zeros((6, st.dim))
    for j, lid in enumerate(ids):
        H[2 * j : 2 * j + 2, :3] = -Cm
        sl = st.landmark_slice(lid)
        H[2 * j : 2 * j + 2, sl] = np.eye(2)
    np.testing.assert_allclose(C, H @ st.P @ H.T, atol=1e-8)
    np.testing.assert_allclose(zhat.ravel(), H @ st.x, atol=1e-12)
