"""Noise calibration: robust scales, truth residuals, the density model of held commands, the
likelihood fit and ``sigmaslam calibrate`` (docs/calibration.md)."""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from tests.shared_data import shared_root

from sigmaslam.cli.main import main
from sigmaslam.datasets.log2d import Log2D, read_log2d
from sigmaslam.errors import ParameterError
from sigmaslam.eval.calibration import (
    calibrate_with_truth,
    control_residuals,
    mad_scale,
    observation_residuals,
    robust_scale,
    turn_rate_bias,
)
from sigmaslam.geometry import wrap_angle
from sigmaslam.pipeline.calibrate2d import calibrate_likelihood, slice_log
from sigmaslam.pipeline.slam2d import Slam2DSettings, run_slam2d
from sigmaslam.slam.models2d import held_command_covariance

EXAMPLE = Path(str(resources.files("sigmaslam") / "data" / "example2d.log"))
Q75 = stats.norm.ppf(0.75)


def _se_mad(sigma: float, n: int) -> float:
    """Asymptotic SE of 1.4826·MAD at N(0, σ²): the sample median of |x| has variance
    1/(4 n f(m)²) with f(m) = 2φ(q)/σ at m = qσ, q = Φ⁻¹(3/4); divided by q."""
    f = 2.0 * stats.norm.pdf(Q75) / sigma
    return 1.0 / (2.0 * f * math.sqrt(n)) / Q75


def _se_trimmed(sigma: float, n_in: int, c: float = 3.0) -> float:
    """SE of the truncation-corrected σ from the moments of the truncated normal (scipy)."""
    tn = stats.truncnorm(-c, c)
    m2, m4 = tn.moment(2), tn.moment(4)
    return sigma * math.sqrt(m4 - m2**2) / (2.0 * m2 * math.sqrt(n_in))


def _contaminated(rng, n: int, sigma: float, eps: float) -> tuple[np.ndarray, int]:
    """N(0, σ²) with a fraction eps of symmetric outliers at 20-100 σ."""
    x = rng.normal(0.0, sigma, n)
    k = round(eps * n)
    idx = rng.choice(n, k, replace=False)
    x[idx] = rng.choice([-1.0, 1.0], k) * rng.uniform(20.0, 100.0, k) * sigma
    return x, k


# ----------------------------------------------------------------------------- robust scales


def test_mad_and_trimmed_recover_sigma_of_clean_normal_data():
    rng = np.random.default_rng(1)
    n, sigma = 20000, 0.2
    x = rng.normal(0.3, sigma, n)
    center, s_mad = mad_scale(x)
    assert abs(s_mad - sigma) < 4 * _se_mad(sigma, n)
    assert abs(center - 0.3) < 4 * 1.2533 * sigma / math.sqrt(n)  # SE of the median: √(π/2) σ/√n
    r = robust_scale(x, "trimmed")
    assert abs(r.sigma - sigma) < 4 * _se_trimmed(sigma, r.n)
    assert abs(r.center - 0.3) < 4 * sigma / math.sqrt(n)
    assert r.n_outliers <= 3  # P(|z| > 5) = 5.7e-7 per sample
    assert robust_scale(x, "mad").sigma_se == pytest.approx(_se_mad(r.sigma, n), rel=0.05)


def test_trimmed_scale_ignores_planted_outliers_and_mad_has_its_known_bias():
    rng = np.random.default_rng(2)
    n, sigma, eps = 20000, 0.05, 0.05
    x, k = _contaminated(rng, n, sigma, eps)
    r = robust_scale(x, "trimmed")
    n_in = n - k
    assert abs(r.sigma - sigma) < 4 * _se_trimmed(sigma, n_in)
    assert r.std > 5 * sigma  # the plain std is ruined
    # outliers beyond 5σ: exactly the planted ones (the normal tail adds ~n·5.7e-7)
    assert abs(r.outlier_fraction - eps) < 4 * math.sqrt(eps * (1 - eps) / n)
    # the MAD: with a fraction eps of far outliers the median of |x| solves (1 − eps)(2Φ(m/σ) − 1) = 1/2
    m = stats.norm.ppf(0.5 * (1 + 0.5 / (1 - eps))) * sigma
    expected = m / Q75
    f = (1 - eps) * 2 * stats.norm.pdf(m / sigma) / sigma  # density of |x| at m
    se = 1.0 / (2 * f * math.sqrt(n)) / Q75
    _, s_mad = mad_scale(x)
    assert abs(s_mad - expected) < 4 * se
    assert expected > sigma * 1.05  # the bias the trimmed estimator removes


def test_robust_scale_refuses_too_few_values_and_unknown_methods():
    with pytest.raises(ParameterError, match="at least 3"):
        robust_scale([1.0, np.nan, 2.0])
    with pytest.raises(ParameterError, match="unknown robust scale"):
        robust_scale([1.0, 2.0, 3.0], "huber")


# ----------------------------------------------------------------------------- truth residuals


def _synthetic_vw_log(rng, duration=3000.0, rate=50.0, density=(0.02, 0.01), bias=(0.01, -0.002),
                      outlier_windows=0.02, window=1.0) -> Log2D:
    """A unicycle driving smooth random commands; the logged commands are the true ones minus
    ``bias`` plus white noise of the given density (per sample σ = density/√Δt), and in a fraction
    of the windows one sample carries a slip of 40 window-σ."""
    dt = 1.0 / rate
    n = int(duration * rate)
    t = np.arange(n) * dt
    v = 0.3 + 0.2 * np.sin(2 * np.pi * t / 37.0)
    w = 0.3 * np.sin(2 * np.pi * t / 23.0) + 0.1 * np.sin(2 * np.pi * t / 5.0)
    heading = np.concatenate([[0.0], np.cumsum(w * dt)])
    mid = heading[:-1] + 0.5 * w * dt
    x = np.concatenate([[0.0], np.cumsum(v * dt * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(v * dt * np.sin(mid))])
    noise = rng.normal(size=(n, 2)) * (np.asarray(density) / math.sqrt(dt))
    u = np.column_stack([v, w]) - np.asarray(bias) + noise
    per_window = round(window * rate)
    windows = rng.choice(n // per_window, int(outlier_windows * (n // per_window)), replace=False)
    sigma_e = np.asarray(density) / math.sqrt(window)
    u[windows * per_window + per_window // 2] += 40.0 * sigma_e * window / dt
    tt = np.arange(n + 1) * dt
    return Log2D(source="synthetic", odometry_kind="vw", odometry_t=t, odometry_u=u, truth_t=tt,
                 truth_pose=np.column_stack([x, y, wrap_angle(heading)]))


def test_control_density_and_bias_are_recovered_from_the_truth():
    rng = np.random.default_rng(3)
    density, bias, window = (0.02, 0.01), (0.01, -0.002), 1.0
    log = _synthetic_vw_log(rng, density=density, bias=bias, window=window)
    res, counts = control_residuals(log, window)
    assert counts["left_out_standing"] == 0 and counts["left_out_truth"] == 0
    for j in range(2):
        r = robust_scale(res[:, j])
        # the window mean of white noise of density q has σ_e = q/√T; the estimate is √T·σ̂_e
        se = math.sqrt(window) * _se_trimmed(density[j] / math.sqrt(window), int(0.98 * r.n))
        assert abs(r.sigma * math.sqrt(window) - density[j]) < 4 * se
        assert abs(r.center - bias[j]) < 4 * density[j] / math.sqrt(window) / math.sqrt(r.n)
        assert abs(r.outlier_fraction - 0.02) < 4 * math.sqrt(0.02 * 0.98 / r.n)


def test_observation_sigma_from_the_example_log_with_planted_outliers():
    log = read_log2d(EXAMPLE)
    true_sigma = (0.15, math.radians(1.0))  # the generator's (sigmaslam.data.make_example2d)
    res, counts = observation_residuals(log)
    assert res.shape[0] == counts["observations"] == 600
    for j in range(2):
        r = robust_scale(res[:, j])
        assert abs(r.sigma - true_sigma[j]) < 4 * _se_trimmed(true_sigma[j], r.n)
    rng = np.random.default_rng(4)
    z = log.observation_z.copy()
    bad = rng.choice(len(z), 30, replace=False)  # 5 %: misread ranges 3-6 m off
    z[bad, 0] += rng.uniform(3.0, 6.0, 30)
    dirty = dataclasses.replace(log, observation_z=z)
    r = robust_scale(observation_residuals(dirty)[0][:, 0])
    assert abs(r.sigma - true_sigma[0]) < 4 * _se_trimmed(true_sigma[0], 570)
    assert r.n_outliers == 30 and r.std > 0.5


def test_calibrate_with_truth_on_the_example_log_recovers_the_generator_noise():
    log = read_log2d(EXAMPLE)
    cal = calibrate_with_truth(log, window=1.0)
    true_density = (0.1 * math.sqrt(0.1), 0.02 * math.sqrt(0.1))  # per-record noise held 0.1 s
    n = cal.details["control"]["v"]["n"]
    for j, name in enumerate(("v", "w")):
        se = _se_trimmed(true_density[j], n)  # already in density units: window 1 s
        assert abs(cal.control[j] - true_density[j]) < 4 * se, name
    assert cal.control_unit == "density" and len(cal.explanation) == 5
    assert cal.explanation[-1].startswith("turn-rate bias prior")
    assert set(cal.details["whiteness_density_by_window"]) >= {"0.5", "1", "2"}


def test_truth_calibration_errors():
    log = read_log2d(EXAMPLE)
    with pytest.raises(ParameterError, match="needs TRUTH"):
        calibrate_with_truth(dataclasses.replace(log, truth_t=np.zeros(0), truth_pose=np.zeros((0, 3))))
    with pytest.raises(ParameterError, match="only 0 usable odometry residuals"):
        calibrate_with_truth(log, window=500.0)
    with pytest.raises(ParameterError, match="LANDMARK"):
        calibrate_with_truth(dataclasses.replace(log, landmarks={}))
    with pytest.raises(ParameterError, match="ODOM_VW and ODOM_DELTA"):
        calibrate_with_truth(dataclasses.replace(log, odometry_kind="steer"))


def test_delta_increments_against_the_truth():
    rng = np.random.default_rng(5)
    log = read_log2d(EXAMPLE)
    p = log.truth_pose
    d = p[1:, :2] - p[:-1, :2]
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    inc = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                           wrap_angle(np.diff(p[:, 2]))])
    sigma = np.array([0.02, 0.005, 0.003])
    u = np.vstack([np.zeros((1, 3)), inc + rng.normal(size=inc.shape) * sigma])
    dlog = dataclasses.replace(log, odometry_kind="delta", odometry_t=log.truth_t, odometry_u=u)
    res, _ = control_residuals(dlog, 1.0)
    for j in range(3):
        r = robust_scale(-res[:, j])
        assert abs(r.sigma - sigma[j]) < 4 * _se_trimmed(sigma[j], r.n)


# ----------------------------------------------------------------------------- density model


def test_held_command_covariance_scales_with_the_step():
    Q = held_command_covariance([0.1, 0.02], 0.05)
    np.testing.assert_allclose(np.diag(Q), [0.01 / 0.05, 0.0004 / 0.05], rtol=1e-15)
    np.testing.assert_allclose(held_command_covariance([0.1, 0.02], 0.05, "step"), np.diag([0.01, 0.0004]),
                               rtol=1e-15)
    with pytest.raises(ParameterError, match="control unit"):
        held_command_covariance([0.1, 0.02], 0.05, "second")


@pytest.mark.parametrize("filter_name", ["ekf", "rspkf"])
def test_example_log_gives_the_same_filter_for_any_max_dt(filter_name):
    """Bound: the midpoint unicycle's global position error is at most v·ω²·h²·T/24 (local error
    v ω² h³/24 per step): 1.5 m/s · 0.36 rad²/s² · 0.01 s² · 85 s / 24 = 0.019 m at the coarsest
    h = 0.1 s; the covariance of a step differs by O((ω h)²) = 0.0036 relative. With the older
    per-step reading the same σ gives trajectories 0.1-0.3 m and σ 25-50 % apart."""
    log = read_log2d(EXAMPLE)
    runs = {dt: run_slam2d(log, Slam2DSettings(filter=filter_name, max_dt=dt)) for dt in (0.1, 0.05, 0.02)}
    old = (0.1, 0.02)  # the log's NOISE control before the density model: per 0.1 s step
    steps = {dt: run_slam2d(log, Slam2DSettings(filter=filter_name, max_dt=dt, control_unit="step",
                                                control_noise=old)) for dt in (0.1, 0.02)}
    for dt in (0.05, 0.02):
        a, b = runs[dt], runs[0.1]
        assert np.hypot(*(a.poses[:, :2] - b.poses[:, :2]).T).max() < 0.019
        assert np.abs(wrap_angle(a.poses[:, 2] - b.poses[:, 2])).max() < 0.0036
        ratio = np.sqrt(a.covariances[:, [0, 1, 2], [0, 1, 2]] / b.covariances[:, [0, 1, 2], [0, 1, 2]])
        assert np.abs(ratio - 1).max() < 0.0036
    # at max_dt 0.1 (the log's own 10 Hz) the density is the older per-step value, to round-off
    np.testing.assert_allclose(steps[0.1].poses, runs[0.1].poses, atol=1e-6)  # NOISE: 10 digits
    a, b = steps[0.02], steps[0.1]
    assert np.hypot(*(a.poses[:, :2] - b.poses[:, :2]).T).max() > 0.05


# ----------------------------------------------------------------------------- likelihood


def test_likelihood_fit_moves_a_wrong_start_towards_the_generator_noise():
    log = slice_log(read_log2d(EXAMPLE), 40.0)
    start = Slam2DSettings(filter="ekf", control_noise=(0.0632, 0.0126), observation_noise=(0.45, 0.05))
    values = []
    cal = calibrate_likelihood(log, start, fit_fraction=0.7, max_evaluations=25,
                               progress=lambda k, v: values.append(v))
    assert len(values) == cal.details["evaluations"] <= 26
    assert cal.details["fit_negative_log_likelihood"] < values[0]  # the start is the first evaluation
    # the observation σ started 3× too large: the fit brings them closer to 0.15 m, 1°
    assert abs(math.log(cal.observation[0] / 0.15)) < abs(math.log(0.45 / 0.15))
    assert abs(math.log(cal.observation[1] / math.radians(1))) < abs(math.log(0.05 / math.radians(1)))
    with pytest.raises(ParameterError, match="fitted fraction"):
        calibrate_likelihood(log, start, fit_fraction=1.0)


# ----------------------------------------------------------------------------- CLI


def test_cli_round_trip_calibrate_then_slam2d(tmp_path, capsys):
    cfg = tmp_path / "cal.toml"
    assert main(["calibrate", str(EXAMPLE), "--out", str(cfg)]) == 0
    text = capsys.readouterr().out
    assert "NIS inside" in text and "before" in text and "after" in text
    body = cfg.read_text()
    assert body.startswith("# slam2d configuration written by") and "method: truth" in body
    out = tmp_path / "run"
    assert main(["slam2d", str(EXAMPLE), "--config", str(cfg), "--filter", "ekf", "--no-figures",
                 "--out", str(out)]) == 0
    settings = json.loads((out / "settings.json").read_text())
    cal = calibrate_with_truth(read_log2d(EXAMPLE))
    np.testing.assert_allclose(settings["control_noise"], cal.control, rtol=1e-12)
    np.testing.assert_allclose(settings["observation_noise"], cal.observation, rtol=1e-12)
    assert settings["control_unit"] == "density"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ate_rmse"] < 0.3


def test_cli_odometry_bias_switches_the_state_on_with_the_calibrated_prior(tmp_path, capsys):
    cfg = tmp_path / "bias.toml"
    assert main(["calibrate", str(EXAMPLE), "--out", str(cfg), "--odometry-bias", "--no-evaluate"]) == 0
    assert "turn-rate bias prior" in capsys.readouterr().out
    out = tmp_path / "run"
    assert main(["slam2d", str(EXAMPLE), "--config", str(cfg), "--filter", "ekf", "--no-figures",
                 "--out", str(out)]) == 0
    settings = json.loads((out / "settings.json").read_text())
    b = calibrate_with_truth(read_log2d(EXAMPLE)).details["turn_rate_bias"]
    assert settings["turn_rate_bias"] is True
    np.testing.assert_allclose([settings[f"turn_rate_bias_{k}"] for k in ("mean", "sigma", "density")],
                               [b["mean"], b["sigma"], b["density"]], rtol=1e-12)


def test_cli_likelihood_method_writes_a_config(tmp_path, capsys):
    cfg = tmp_path / "ml.toml"
    assert main(["calibrate", str(EXAMPLE), "--method", "likelihood", "--max-evaluations", "3",
                 "--out", str(cfg)]) == 0
    assert "held-out log-likelihood" in capsys.readouterr().out
    assert "method: likelihood" in cfg.read_text()


@pytest.mark.parametrize("args, message", [
    (["missing.log"], "no such file"),
    ([str(EXAMPLE), "--window", "500"], "usable odometry residuals"),
    ([str(EXAMPLE), "--filter", "kalman"], "unknown filter"),
    ([str(EXAMPLE), "--param", "noise.control=[1]", "--method", "likelihood"], "control noise needs 2"),
])
def test_cli_errors_are_one_line_with_status_2(tmp_path, capsys, args, message):
    assert main(["calibrate", *args, "--out", str(tmp_path / "x.toml"), "--no-evaluate"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "x.toml").exists()


def test_cli_refuses_a_folder_as_out_and_a_likelihood_without_start(tmp_path, capsys):
    assert main(["calibrate", str(EXAMPLE), "--out", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    bare = tmp_path / "bare.log"
    bare.write_text("\n".join(line for line in EXAMPLE.read_text().splitlines()
                              if not line.startswith(("NOISE", "TRUTH", "LANDMARK"))) + "\n")
    assert main(["calibrate", str(bare), "--out", str(tmp_path / "y.toml")]) == 2
    assert "scales starting values" in capsys.readouterr().err


# ----------------------------------------------------------------------------- real data

MRCLAM = shared_root() / "data" / "utias-mrclam-ds7"


@pytest.mark.realdata
@pytest.mark.skipif(not (MRCLAM / "Barcodes.dat").is_file(), reason="../shared/data/utias-mrclam-ds7 absent")
def test_real_mrclam_robot2_slice_calibrates():
    from sigmaslam.datasets.mrclam import read_mrclam

    full = read_mrclam(MRCLAM, 2)
    log = slice_log(full, float(full.truth_t[0]) + 300.0)
    cal = calibrate_with_truth(log)
    obs = cal.details["observation"]
    for name in ("range", "bearing"):
        # sightings have outliers: the robust σ is below the plain std and few are beyond 5σ
        assert obs[name]["sigma"] < obs[name]["std"] and obs[name]["outlier_fraction"] < 0.05
    assert all(v > 0 and math.isfinite(v) for v in (*cal.control, *cal.observation))
    assert cal.details["control_counts"]["windows"] >= 250


def test_turn_rate_bias_prior_and_random_walk_from_the_truth():
    """A constant bias and white command error: the prior mean is the bias (command − truth) within
    4 of its standard errors, the Allan fit finds the white density and no random walk beyond the
    noise of the longest τ's Allan variance (relative SE 1/√(2(N − 1)) of N non-overlapping τ)."""
    rng = np.random.default_rng(5)
    density, bias = (0.02, 0.01), (0.01, -0.002)
    log = _synthetic_vw_log(rng, density=density, bias=bias, outlier_windows=0.0)
    b = turn_rate_bias(log, 1.0)
    assert abs(b["mean"] - (-bias[1])) <= 4.0 * b["mean_se"]
    span = log.truth_t[-1] - log.truth_t[0]
    tau = max(float(t) for t in b["allan"])
    rel = 1.0 / math.sqrt(2.0 * (span // tau - 1))
    assert abs(b["white_density"] - density[1]) <= 4.0 * rel * density[1]
    assert b["density"] ** 2 * tau / 3.0 <= 4.0 * 2.0 * rel * density[1] ** 2 / tau
    # the window σ of the mean error is the white density over √T
    assert abs(b["sigma"] - density[1]) <= 4.0 * _se_trimmed(density[1], 3000)
