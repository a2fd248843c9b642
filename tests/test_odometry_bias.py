"""Odometry bias states of the 2D vehicle (docs/calibration.md, "Odometry bias")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sigmaslam.datasets.log2d import Log2D
from sigmaslam.errors import ParameterError
from sigmaslam.geometry import wrap_angle
from sigmaslam.pipeline.slam2d import Slam2DSettings, run_slam2d
from sigmaslam.slam import models2d


def test_biased_unicycle_reduces_to_the_unicycle_and_its_jacobian_matches_differences():
    rng = np.random.default_rng(0)
    for speed_scale in (False, True):
        m = models2d.BiasedUnicycle(dt=0.2, speed_scale=speed_scale)
        nv, nu = m.state_size, m.control_size
        xv = rng.normal(size=(5, nv))
        u = rng.normal(size=(5, nu))
        # zero bias, zero scale error, zero walk: the plain unicycle; the bias rows carry over
        x0, u0 = xv.copy(), u.copy()
        x0[:, 3:] = 0.0
        u0[:, 2:] = 0.0
        np.testing.assert_allclose(m(x0, u0)[:, :3], models2d.Unicycle(0.2)(x0[:, :3], u0[:, :2]), atol=1e-15)
        # ω_true = ω_cmd − b_ω, v_true = (1 + s_v) v_cmd
        shifted = u0.copy()
        shifted[:, 1] -= xv[:, 3]
        if speed_scale:
            shifted[:, 0] *= 1.0 + xv[:, 4]
        np.testing.assert_allclose(m(xv, u0)[:, :3], models2d.Unicycle(0.2)(xv[:, :3], shifted[:, :2]),
                                   atol=1e-15)
        np.testing.assert_allclose(m(xv, u)[:, 3:], xv[:, 3:] + u[:, 2:], atol=1e-15)
        Jx, Ju = m.jacobian(xv, u)
        h = 1e-6
        for j in range(nv):
            d = np.zeros(nv)
            d[j] = h
            np.testing.assert_allclose(Jx[:, :, j], (m(xv + d, u) - m(xv - d, u)) / (2 * h), atol=1e-8)
        for j in range(nu):
            d = np.zeros(nu)
            d[j] = h
            np.testing.assert_allclose(Ju[:, :, j], (m(xv, u + d) - m(xv, u - d)) / (2 * h), atol=1e-8)


def test_a_standing_robot_is_not_turned_by_the_bias():
    xv = np.array([1.0, 2.0, 0.5, 0.2, 0.1])
    u = np.array([0.0, 0.0, 0.01, -0.02])
    m = models2d.BiasedUnicycle(dt=0.5, speed_scale=True, moving=False)
    np.testing.assert_allclose(m(xv, u), [1.0, 2.0, 0.5, 0.21, 0.08])
    Jx, _ = m.jacobian(xv, u)
    np.testing.assert_array_equal(Jx, np.eye(5))


def test_control_covariance_adds_the_random_walk_of_the_step():
    m = models2d.BiasedUnicycle(dt=0.05)
    Q = m.control_covariance((0.1, 0.02), 1e-3)
    np.testing.assert_allclose(np.diag(Q), [0.01 / 0.05, 0.0004 / 0.05, 1e-6 * 0.05])
    with pytest.raises(ParameterError):
        m.control_covariance((0.1, 0.02), (1e-3, 1e-3))


def test_landmark_models_ignore_the_bias_rows():
    xv3 = np.array([1.0, -2.0, 0.3])
    xv4 = np.array([1.0, -2.0, 0.3, 0.7])
    xm = np.array([4.0, 2.0])
    rb, inv = models2d.RangeBearing(), models2d.RangeBearingInverse()
    np.testing.assert_array_equal(rb(xv4, xm), rb(xv3, xm))
    Hv4, Hm4 = rb.jacobian(xv4, xm)
    Hv3, _ = rb.jacobian(xv3, xm)
    assert Hv4.shape == (2, 4)
    np.testing.assert_array_equal(Hv4[:, :3], Hv3)
    np.testing.assert_array_equal(Hv4[:, 3], 0.0)
    z = rb(xv3, xm)
    Gv4, _ = inv.jacobian(xv4, z)
    assert Gv4.shape == (2, 4) and np.all(Gv4[:, 3] == 0.0)


def _biased_log(rng, bias: float, density=(0.02, 0.01), sigma_z=(0.05, 0.005), duration=60.0,
                rate=10.0) -> Log2D:
    """A unicycle on a circle-and-weave path among 16 landmarks; the logged turn rate is the true one
    plus ``bias`` (so ω_true = ω_cmd − b_ω with b_ω = ``bias``) plus white noise of the given density,
    exactly the filter's model with a constant bias; range-bearing sightings at 2 Hz within 12 m."""
    dt = 1.0 / rate
    n = int(duration * rate)
    t = np.arange(n) * dt
    v = np.full(n, 1.0)
    w = 0.1 + 0.15 * np.sin(2 * np.pi * t / 30.0)
    heading = np.concatenate([[0.0], np.cumsum(w * dt)])
    mid = heading[:-1] + 0.5 * w * dt
    x = np.concatenate([[0.0], np.cumsum(v * dt * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(v * dt * np.sin(mid))])
    u = np.column_stack([v, w + bias]) + rng.normal(size=(n, 2)) * (np.asarray(density) / math.sqrt(dt))
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    lms = np.column_stack([x.mean() + 12 * np.cos(ang), y.mean() + 12 * np.sin(ang)])
    landmarks = {f"L{i}": p for i, p in enumerate(lms)}
    obs_t, obs_z, obs_id = [], [], []
    every = round(rate / 2)
    for k in range(every, n + 1, every):
        d = lms - np.array([x[k], y[k]])
        r = np.hypot(d[:, 0], d[:, 1])
        for i in np.flatnonzero(r < 12.0):
            b = wrap_angle(math.atan2(d[i, 1], d[i, 0]) - heading[k])
            obs_t.append(k * dt)
            obs_z.append([r[i] + sigma_z[0] * rng.normal(), wrap_angle(b + sigma_z[1] * rng.normal())])
            obs_id.append(f"L{i}")
    tt = np.arange(n + 1) * dt
    return Log2D(source="synthetic-bias", odometry_kind="vw", odometry_t=t, odometry_u=u,
                 observation_t=np.array(obs_t), observation_z=np.array(obs_z), observation_id=obs_id,
                 truth_t=tt, truth_pose=np.column_stack([x, y, wrap_angle(heading)]), landmarks=landmarks,
                 noise={"control": density, "observation": sigma_z})


@pytest.mark.parametrize("rule", ["ekf", "ukf", "ckf", "rspkf"])
def test_an_injected_turn_rate_bias_is_recovered_within_its_standard_error(rule):
    bias = 0.03  # rad/s: 1.7 °/s
    log = _biased_log(np.random.default_rng(11), bias)
    settings = Slam2DSettings(filter=rule, association="known", turn_rate_bias=True,
                              turn_rate_bias_sigma=0.05, turn_rate_bias_density=1e-6, max_dt=0.1)
    res = run_slam2d(log, settings)
    assert res.poses.shape == (res.times.size, 3) and res.bias.shape == (res.times.size, 1)
    est, sd = float(res.bias[-1, 0]), float(res.bias_sigma[-1, 0])
    # the data follow the filter's model with a constant bias: the estimate's error is N(0, σ̂²) for a
    # consistent filter; 4σ̂ is a two-sided 6e-5 tail. σ̂ must resolve the bias (else the check is empty).
    assert sd < bias / 10
    assert abs(est - bias) <= 4.0 * sd, (est, sd)
    # and the prior's σ shrank from 0.05 to what the sightings determine
    assert res.bias_sigma[0, 0] > 10 * sd


def test_bias_settings_are_checked():
    log = _biased_log(np.random.default_rng(1), 0.0, duration=5.0)
    with pytest.raises(ParameterError, match="speed_scale needs turn_rate_bias"):
        run_slam2d(log, Slam2DSettings(speed_scale=True))
    with pytest.raises(ParameterError, match="turn_rate_bias"):
        run_slam2d(log, Slam2DSettings(turn_rate_bias=True, turn_rate_bias_sigma=-1.0))
    delta = Log2D(source="d", odometry_kind="delta", odometry_t=np.array([0.0, 1.0]),
                  odometry_u=np.zeros((2, 3)), noise={"control": (0.1, 0.1, 0.1), "observation": (0.1, 0.1)})
    with pytest.raises(ParameterError, match="ODOM_VW"):
        run_slam2d(delta, Slam2DSettings(turn_rate_bias=True))
