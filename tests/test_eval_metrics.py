"""Closed-form checks of sigmaslam.eval.metrics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from sigmaslam.errors import ParameterError
from sigmaslam.eval import metrics as M
from sigmaslam.geometry import make_pose, rot_x, rot_z, rpy_to_matrix


def test_position_and_rotation_error_norms():
    p_true = np.zeros((3, 3))
    p_est = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 2.0, 2.0]])
    np.testing.assert_allclose(M.position_error_norm(p_est, p_true), [5.0, 0.0, 3.0])
    angles = np.array([0.0, 0.3, -2.0, np.pi])
    R_true = rpy_to_matrix(np.array([0.1, -0.2, 0.7]))
    R_est = R_true @ rot_x(angles)  # error about the body x axis
    np.testing.assert_allclose(M.rotation_error_norm(R_est, R_true), np.abs(angles), atol=1e-7)
    # batched over runs: (M, T, 3, 3)
    batch = np.broadcast_to(R_est, (2, 4, 3, 3))
    assert M.rotation_error_norm(batch, R_true).shape == (2, 4)


def test_heading_error_and_state_error_wrap():
    assert M.heading_error(np.pi - 0.1, -np.pi + 0.1) == pytest.approx(0.2)
    e = M.state_error([1.0, 2.0, 3.1], [0.0, 0.0, -3.1], angle_indices=[2])
    np.testing.assert_allclose(e, [1.0, 2.0, 6.2 - 2 * np.pi])


def test_error_statistics():
    s = M.error_statistics([3.0, 4.0, np.nan, 0.0])
    assert s.mean == pytest.approx(7 / 3)
    assert s.max == 4.0
    assert s.rmse == pytest.approx(np.sqrt(25 / 3))
    assert s.n == 3
    assert s.final == 0.0


def _random_trajectory(rng, n=30):
    rpy = rng.normal(scale=0.5, size=(n, 3))
    t = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    return make_pose(rpy_to_matrix(rpy), t)


def test_ape_zero_for_identical_and_alignment_removes_rigid_offset():
    rng = np.random.default_rng(1)
    T = _random_trajectory(rng)
    ape = M.absolute_pose_error(T, T)
    assert np.max(ape.translation) < 1e-12 and np.max(ape.rotation) < 1e-6
    G = make_pose(rpy_to_matrix(np.array([0.2, -0.1, 1.0])), np.array([5.0, -3.0, 2.0]))
    T_off = G @ T
    raw = M.absolute_pose_error(T_off, T)
    assert raw.translation_stats.mean > 1.0
    aligned = M.absolute_pose_error(T_off, T, align="se3")
    assert aligned.translation_stats.max < 1e-9
    assert aligned.rotation_stats.max < 1e-6
    np.testing.assert_allclose(aligned.alignment, np.linalg.inv(G), atol=1e-9)
    # scaled trajectory: only sim3 recovers it
    T_s = T.copy()
    T_s[:, :3, 3] *= 2.5
    assert M.absolute_pose_error(T_s, T, align="se3").translation_stats.max > 0.1
    sim = M.absolute_pose_error(T_s, T, align="sim3")
    assert sim.scale == pytest.approx(0.4)
    assert sim.translation_stats.max < 1e-9


def test_ape_constant_translation_offset():
    rng = np.random.default_rng(2)
    T = _random_trajectory(rng)
    T_est = T.copy()
    T_est[:, :3, 3] += [0.3, 0.4, 0.0]
    ape = M.absolute_pose_error(T_est, T)
    np.testing.assert_allclose(ape.translation, 0.5)
    assert ape.to_dict()["translation"]["rmse"] == pytest.approx(0.5)
    batched = M.absolute_pose_error(np.stack([T_est, T]), np.stack([T, T]))
    assert batched.translation.shape == (2, 30) and np.allclose(batched.translation[1], 0.0)
    with pytest.raises(ParameterError):
        M.absolute_pose_error(np.stack([T_est, T]), np.stack([T, T]), align="se3")


def test_rpe_ignores_global_offset_and_sees_drift():
    rng = np.random.default_rng(3)
    T = _random_trajectory(rng)
    G = make_pose(rot_z(0.7), np.array([1.0, 2.0, 3.0]))
    rpe = M.relative_pose_error(G @ T, T, delta=2)
    assert rpe.translation.shape == (28,)
    assert np.max(rpe.translation) < 1e-9 and np.max(rpe.rotation) < 1e-6
    # a per-step heading drift of 0.01 rad shows as 0.01·Δ rotation error per Δ steps
    n = 20
    truth = M.planar_pose(np.stack([np.arange(n), np.zeros(n), np.zeros(n)], axis=1))
    est = M.planar_pose(np.stack([np.arange(n), np.zeros(n), 0.01 * np.arange(n)], axis=1))
    np.testing.assert_allclose(M.relative_pose_error(est, truth, delta=3).rotation, 0.03, atol=1e-9)
    with pytest.raises(ParameterError):
        M.relative_pose_error(est, truth, delta=n)


def test_nees_closed_form_and_chi2_distribution():
    P = np.diag([4.0, 1.0])
    assert M.nees([2.0, 1.0], [0.0, 0.0], P) == pytest.approx(2.0)
    # wrapped angle component
    assert M.nees([0.0, np.pi - 0.05], [0.0, -np.pi + 0.05], np.diag([1.0, 0.01]),
                  angle_indices=[1]) == pytest.approx(1.0)
    # consistent samples: mean NEES ≈ dof, fraction inside single-run band ≈ 95%
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 3))
    C = A @ A.T + 3 * np.eye(3)
    e = rng.multivariate_normal(np.zeros(3), C, size=20000)
    v = M.nees(e, np.zeros(3), C)
    assert v.mean() == pytest.approx(3.0, rel=0.03)
    assert M.fraction_inside(v, M.chi2_band(3)) == pytest.approx(0.95, abs=0.01)
    # batched covariances
    Ps = np.stack([np.eye(2), 4 * np.eye(2)])
    np.testing.assert_allclose(M.nees(np.ones((2, 2)), np.zeros(2), Ps), [2.0, 0.5])
    with pytest.raises(ParameterError):
        M.nees([1.0, 0.0], [0.0, 0.0], np.diag([1.0, -1.0]))
    # singular steps → NaN on request, the others still computed
    Ps = np.stack([np.zeros((2, 2)), 4 * np.eye(2), np.diag([1.0, 0.0])])
    v = M.nees(np.ones((3, 2)), np.zeros(2), Ps, singular="nan")
    assert np.isnan(v[0]) and v[1] == pytest.approx(0.5) and np.isnan(v[2])


def test_chi2_band_values():
    lo, hi = M.chi2_band(2)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 2)) and hi == pytest.approx(7.3778, abs=1e-4)
    lo50, hi50 = M.chi2_band(3, n_runs=50)
    assert lo50 == pytest.approx(stats.chi2.ppf(0.025, 150) / 50)
    assert lo50 < 3.0 < hi50 and hi50 - lo50 < hi - lo


def test_nees_summary_multi_run():
    rng = np.random.default_rng(5)
    v = rng.chisquare(2, size=(50, 400))
    s = M.nees_summary(v, dof=2)
    assert s.n_runs == 50 and s.per_step.shape == (400,)
    assert s.time_average == pytest.approx(2.0, rel=0.03)
    assert s.fraction_inside > 0.9
    # overconfident filter: NEES 3x too large → almost never inside
    bad = M.nees_summary(3 * v, dof=2)
    assert bad.fraction_inside < 0.05
    d = s.to_dict()
    assert d["band"] == list(s.band) and "per_step" not in d


def test_nis_matches_nees_form():
    S = np.array([[2.0, 0.5], [0.5, 1.0]])
    nu = np.array([0.3, -0.7])
    assert M.nis(nu, S) == pytest.approx(nu @ np.linalg.solve(S, nu))


def test_paired_difference_ci_and_verdict():
    rng = np.random.default_rng(6)
    common = rng.normal(size=200) * 5.0          # shared run-to-run variation
    a = common + 1.0 + 0.1 * rng.normal(size=200)
    b = common + 1.2 + 0.1 * rng.normal(size=200)
    r = M.paired_difference(a, b, names=("rspkf", "ukf"))
    assert r.ci[0] < -0.2 + 0.05 and r.ci[1] < 0.0
    assert r.verdict == "rspkf lower"
    d = a - b
    half = stats.t.ppf(0.975, 199) * d.std(ddof=1) / np.sqrt(200)
    assert r.ci[1] - r.mean == pytest.approx(half)
    assert "rspkf − ukf" in r.sentence("m")
    same = M.paired_difference(a, a + 0.1 * rng.normal(size=200))
    assert same.verdict == "no significant difference" or abs(same.mean) < 0.05
    assert M.paired_difference(b, a, names=("x", "y")).verdict == "y lower"
    with pytest.raises(ParameterError):
        M.paired_difference([1.0, 2.0], [1.0])
