"""The SLAM step: the paper's sequence once, driven the same way by every command."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from sigmaslam.errors import ParameterError
from sigmaslam.gaussian import make_rule
from sigmaslam.slam.association import (
    Association,
    Decision,
    GatedAssociator,
    KnownIds,
    jcbb,
    known,
    nearest_neighbour,
)
from sigmaslam.slam.engine import SlamEngine
from sigmaslam.slam.models2d import Bicycle, RangeBearing, RangeBearingInverse
from sigmaslam.slam.observations import Control, LandmarkKeys, Measurements
from sigmaslam.slam.state import SlamState
from sigmaslam.slam.step import STAGES, SlamStep, SlipRecovery, time_stages

Q = np.diag([0.3**2, np.deg2rad(3.0) ** 2])
R = np.diag([0.1**2, np.deg2rad(1.0) ** 2])
LANDMARKS = np.array([[10.0, 2.0], [5.0, -4.0], [12.0, 8.0], [-3.0, 6.0]])


def engine(rule: str = "ukf", seed: int = 0, mode: str = "partial") -> SlamEngine:
    return SlamEngine(make_rule(rule, rng=np.random.default_rng(seed)), Bicycle(wheelbase=4.0, dt=0.1),
                      RangeBearing(), RangeBearingInverse(), mode=mode)


def observe(x_v: np.ndarray, rng: np.random.Generator, ids: list[int]) -> np.ndarray:
    z = RangeBearing()(np.broadcast_to(x_v, (len(ids), 3)), LANDMARKS[ids])
    return z + rng.multivariate_normal(np.zeros(2), R, size=len(ids))


@pytest.mark.parametrize("rule", ["ekf", "ukf", "ckf", "rspkf"])
def test_step_equals_the_hand_wired_sequence(rule):
    """predict → update (known landmarks) → augment (new ones), bit for bit."""
    rng = np.random.default_rng(1)
    keys = LandmarkKeys()
    step = SlamStep(engine(rule), KnownIds(keys), keys)
    ref = engine(rule)
    a = SlamState.initial(np.zeros(3), 1e-4 * np.eye(3))
    b = a.copy()
    seen: list[int] = []
    for k in range(12):
        u = np.array([3.0, 0.05 * np.sin(k)])
        ids = [k % 4, (k + 1) % 4]
        z = observe(a.vehicle, rng, ids)
        out = step(a, [Control(u, Q)], Measurements(z, R, keys=ids))
        ref.predict(b, u, Q)
        old = [i for i, lid in enumerate(ids) if lid in seen]
        new = [i for i, lid in enumerate(ids) if lid not in seen]
        if old:
            ref.update(b, [seen.index(ids[i]) for i in old], z[old], R)
        if new:
            ref.augment(b, [len(seen) + n for n in range(len(new))], z[new], R)
            seen += [ids[i] for i in new]
        assert out.association.matches == [(i, seen.index(ids[i])) for i in old]
        assert out.new_ids == [seen.index(ids[i]) for i in new]
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.P, b.P)
    assert [keys.key_of(lid) for lid in a.landmark_ids] == seen


def test_step_without_measurements_only_predicts():
    step = SlamStep(engine(), KnownIds(LandmarkKeys()))
    s = SlamState.initial(np.zeros(3), 1e-4 * np.eye(3))
    ref, e = s.copy(), engine()
    u = np.array([2.0, 0.0])
    out = step(s, [Control(u, Q)] * 3, None)
    for _ in range(3):
        e.predict(ref, u, Q)
    assert out.association.decisions == [] and out.records == [] and np.isnan(out.nis)
    np.testing.assert_array_equal(s.x, ref.x)
    np.testing.assert_array_equal(s.P, ref.P)


def test_batched_step_equals_single_problems():
    """The Monte Carlo runner's lock-step batch: B problems in one state, each as if alone."""
    rng = np.random.default_rng(3)
    B = 3
    keys = LandmarkKeys()
    batched = SlamStep(engine("ckf"), KnownIds(keys), keys)
    state = SlamState.initial(np.zeros((B, 3)), np.tile(1e-4 * np.eye(3), (B, 1, 1)))
    singles = [(SlamStep(engine("ckf"), KnownIds(kb := LandmarkKeys()), kb),
                SlamState.initial(np.zeros(3), 1e-4 * np.eye(3))) for _ in range(B)]
    for k in range(6):
        u = np.array([[3.0, 0.02 * b] for b in range(B)])
        ids = [k % 4]
        z = np.stack([observe(state.x[b, :3], rng, ids) for b in range(B)])
        batched(state, [Control(u, Q)], Measurements(z, R, keys=ids))
        for b, (single, s) in enumerate(singles):
            single(s, [Control(u[b], Q)], Measurements(z[b], R, keys=ids))
    for b, (_, s) in enumerate(singles):
        np.testing.assert_allclose(state.x[b], s.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(state.P[b], s.P, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("method", ["nn", "jcbb"])
def test_data_driven_step_maps_each_landmark_once(method):
    rng = np.random.default_rng(5)
    step = SlamStep(engine("ukf"), GatedAssociator(method, RangeBearing().residual))
    s = SlamState.initial(np.zeros(3), 1e-6 * np.eye(3))
    for _ in range(8):
        z = observe(s.vehicle, rng, [0, 1, 2, 3])
        out = step(s, [Control(np.array([1.0, 0.0]), 1e-3 * Q)], Measurements(z, R))
        assert sorted(d.measurement for d in out.association.decisions) == [0, 1, 2, 3]
    assert s.n_landmarks == 4 and step.keys.keys == [None] * 4


@pytest.mark.parametrize("mode", ["partial", "full"])
def test_slip_recovery_redoes_the_prediction_from_the_undone_state(mode):
    """A lost step is predicted again from the undone prediction (O(n) rows in partial mode) with a
    wider Q: the result equals predicting an untouched copy with that Q, bit for bit."""
    rng = np.random.default_rng(7)
    e = engine("ukf", mode=mode)
    s = SlamState.initial(np.zeros(3), 1e-4 * np.eye(3))
    e.augment(s, [0, 1, 2], observe(s.vehicle, rng, [0, 1, 2]), R)
    before = s.copy()
    widths = []

    def locate(state, controls, measurements):
        widths.append(controls[0].Q)
        e.predict(state, controls[0].u, controls[0].Q)
        far = [Decision(i, "new", None, 50.0, "outside the chi2 gate") for i in range(2)]
        return Association(far if len(widths) == 1 else []), False

    recovering = SlipRecovery(inflation=10.0, min_failed=2).wrap(SimpleNamespace(engine=e), locate)
    u = np.array([3.0, 0.1])
    _, recovered = recovering(s, [Control(u, Q)], Measurements(np.zeros((2, 2)), R))
    assert recovered and len(widths) == 2
    np.testing.assert_array_equal(widths[1], Q * 100.0)
    e.predict(before, u, Q * 100.0)
    np.testing.assert_array_equal(s.x, before.x)
    np.testing.assert_array_equal(s.P, before.P)


def test_slip_recovery_keeps_a_step_that_is_not_lost():
    e = engine("ukf")
    matched = Association([Decision(0, "match", 0, 1.0), Decision(1, "match", 1, 2.0),
                           Decision(2, "new", None, 50.0, "outside")])
    policy = SlipRecovery(min_failed=1, partial=False)  # partial slips are retried: see below
    assert not policy.lost(matched)  # more matched than failed: not lost
    assert policy.lost(Association(matched.decisions[1:]))  # as many matched as failed: lost
    assert policy.lost(Association([Decision(1, "new", None, 50.0, "outside")]))
    assert not policy.lost(Association([Decision(0, "new", None, None, "no landmark in view")]))
    calls = []

    def locate(state, controls, measurements):
        calls.append(1)
        return matched, False

    s = SlamState.initial(np.zeros(3), 1e-4 * np.eye(3))
    _, recovered = policy.wrap(SimpleNamespace(engine=e), locate)(s, [Control(np.ones(2), Q)], None)
    assert not recovered and calls == [1]


def test_time_stages_times_every_stage():
    seconds: dict[str, float] = {}
    keys = LandmarkKeys()
    step = time_stages(SlamStep(engine(), KnownIds(keys), keys), seconds)
    s = SlamState.initial(np.zeros(3), 1e-4 * np.eye(3))
    z = observe(s.vehicle, np.random.default_rng(0), [0])
    step(s, [Control(np.array([1.0, 0.0]), Q)], Measurements(z, R, keys=[0]))
    assert set(seconds) == set(STAGES) and all(v >= 0.0 for v in seconds.values())


def test_known_association_needs_keys_and_discards_repeats():
    keys = LandmarkKeys()
    with pytest.raises(ParameterError, match="known association"):
        KnownIds(keys)(None, Measurements(np.zeros((1, 2)), R))
    keys.allocate(["a"])
    a = KnownIds(keys)(None, Measurements(np.zeros((3, 2)), R, keys=["a", "b", "a"]))
    assert [d.kind for d in a.decisions] == ["match", "new", "discard"]
    assert a.matches == [(0, 0)] and a.new == [1] and a.discarded == [2]


def test_every_strategy_decides_every_measurement_once():
    """One result type: each measurement gets exactly one decision, whatever the strategy."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        L, m = rng.integers(0, 5), rng.integers(1, 6)
        zhat = rng.normal(0, 2, (L, 2))
        A = rng.normal(0, 0.3, (2 * L, 2 * L))
        C = A @ A.T + 0.01 * np.eye(2 * L)
        z = rng.normal(0, 2, (m, 2))
        ids = list(range(100, 100 + L))
        for result in (nearest_neighbour(z, zhat, C, 0.1 * np.eye(2), landmark_ids=ids),
                       jcbb(z, zhat, C, 0.1 * np.eye(2), landmark_ids=ids),
                       known(list(rng.integers(0, 4, m)), [0, 1, 2][:L], ids[:3])):
            assert sorted(d.measurement for d in result.decisions) == list(range(m))
            lms = [lid for _, lid in result.matches]
            assert len(set(lms)) == len(lms) and set(lms) <= set(ids)


@pytest.mark.parametrize("better", [True, False])
def test_partial_slip_retry_is_kept_only_when_it_matches_more(better):
    """A partial slip (two planes miss their gates, three match): with ``partial`` the step is retried
    with the wider Q; the retry is kept when it matches more, else the first prediction (bit for bit)
    and association are restored."""
    rng = np.random.default_rng(8)
    e = engine("ukf")
    s = SlamState.initial(np.zeros(3), 1e-4 * np.eye(3))
    e.augment(s, [0, 1, 2], observe(s.vehicle, rng, [0, 1, 2]), R)
    first = [Decision(i, "match", i, 1.0) for i in range(3)] + [
        Decision(3 + i, "new", None, 50.0, "outside the chi2 gate") for i in range(2)]
    second = [Decision(i, "match", i, 1.0) for i in range(5 if better else 3)]
    calls = []

    def locate(state, controls, measurements):
        calls.append(controls[0].Q)
        e.predict(state, controls[0].u, controls[0].Q)
        return Association(first if len(calls) == 1 else second), False

    u = np.array([3.0, 0.1])
    assert not SlipRecovery(min_failed=2).lost(Association(first))
    reference = s.copy()
    e.predict(reference, u, Q)
    association, recovered = SlipRecovery(min_failed=2, partial=True).wrap(SimpleNamespace(engine=e), locate)(
        s, [Control(u, Q)], Measurements(np.zeros((5, 2)), R))
    assert len(calls) == 2 and recovered is better
    assert len(association.matches) == (5 if better else 3)
    if not better:
        np.testing.assert_array_equal(s.x, reference.x)
        np.testing.assert_array_equal(s.P, reference.P)
