"""Noise calibration of scan datasets (``sigmaslam calibrate DATASET``; docs/calibration.md).

The estimators are checked on residuals drawn with a known noise, the tolerances from their
standard errors; the command on a small synthetic hall (written by ``generate_world``).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from sigmaslam.cli.main import main
from sigmaslam.errors import ParameterError
from sigmaslam.eval.scan_calibration import (
    PlaneResiduals,
    fit_measurement_noise,
    normalized_residuals,
    odometry_noise,
)
from sigmaslam.geometry import state_to_pose
from sigmaslam.pipeline.metrics import odometry_errors

SIGMA = np.array([0.02, 0.006, 0.005, 0.0006, 0.0005, 0.002])


def _trajectory(n: int, rng: np.random.Generator, sigma, scale=(0.0,) * 6, bias=(0.0,) * 6,
                relative: float = 0.0, outliers: float = 0.0):
    """True poses and odometry poses whose per-step error ``u_odo − u_true`` is
    ``N(bias, (σ + scale‖δp‖)²)`` (and a fraction ``outliers`` of steps 30σ off), plus a relative
    longitudinal error ``relative``: returns ``truth, odometry, errors``."""
    steps = rng.uniform(0.2, 1.5, n)
    u_true = np.zeros((n, 6))
    u_true[:, 0] = steps
    u_true[:, 5] = rng.normal(0.0, 0.05, n)
    sd = np.asarray(sigma)[None] + np.asarray(scale)[None] * steps[:, None]
    eps = np.asarray(bias)[None] + sd * rng.standard_normal((n, 6))
    bad = rng.random(n) < outliers
    eps[bad] += 30.0 * sd[bad] * rng.choice([-1.0, 1.0], (int(bad.sum()), 6))
    eps[:, 0] += relative * steps
    u_odo = u_true + eps

    def chain(u):
        poses = [np.eye(4)]
        for T in state_to_pose(u):
            poses.append(poses[-1] @ T)
        return np.array(poses)

    truth, odo = chain(u_true), chain(u_odo)
    return truth, odo, odometry_errors(odo, truth)


def test_odometry_errors_of_the_chained_poses_are_the_injected_ones():
    rng = np.random.default_rng(1)
    truth, odo, e = _trajectory(50, rng, SIGMA)
    # e is u_odo − u_true again: the composition is exact up to round-off of ~1e-12
    u = odometry_errors(odo, truth)
    assert np.allclose(u, e)
    assert e.shape == (50, 6)


def test_odometry_sigma_is_within_its_standard_error_and_outliers_do_not_inflate_it():
    rng = np.random.default_rng(7)
    truth, odo, e = _trajectory(600, rng, SIGMA, outliers=0.05)
    fit = odometry_noise(e, odo, truth, fold_bias=False)
    for j in range(6):
        sc = fit.spread[j]
        assert abs(sc.sigma - SIGMA[j]) < 4.0 * sc.sigma_se, (j, sc.sigma, SIGMA[j], sc.sigma_se)
        # the plain std is inflated far beyond that bound by the 5 % of 30σ steps (√(1 + 0.05·900) ≈ 7)
        assert sc.std > SIGMA[j] + 10.0 * sc.sigma_se
        assert abs(sc.center) < 4.0 * fit.bias_se[j] + 4.0 * sc.sigma_se
        assert not fit.scale_used[j] or fit.slope_interval[j][0] <= 0.0 <= fit.slope_interval[j][1] or \
            abs(fit.scale[j]) < 0.1 * SIGMA[j]
        assert math.isclose(fit.sigma[j], sc.sigma) or fit.scale_used[j]


def test_bias_is_folded_in_and_a_relative_bias_is_found():
    rng = np.random.default_rng(3)
    bias = np.array([0.0, 0.004, 0.0, 0.0, 0.0, 0.001])
    truth, odo, e = _trajectory(500, rng, SIGMA, bias=bias, relative=0.025)
    fit = odometry_noise(e, odo, truth)
    for j in (1, 5):
        sc = fit.spread[j]
        assert abs(sc.center - bias[j]) < 4.0 * fit.bias_se[j]
        assert math.isclose(fit.sigma[j], math.hypot(sc.sigma, sc.center))
    assert abs(fit.relative_bias - 0.025) < 4.0 * fit.relative_bias_se
    assert fit.scale_like_bias
    truth, odo, e = _trajectory(500, np.random.default_rng(4), SIGMA)
    clean = odometry_noise(e, odo, truth)
    assert abs(clean.relative_bias) < 4.0 * clean.relative_bias_se


def test_growth_with_step_length_is_regressed():
    rng = np.random.default_rng(11)
    scale = np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.003])
    truth, odo, e = _trajectory(1500, rng, SIGMA, scale=scale, outliers=0.02)
    fit = odometry_noise(e, odo, truth, fold_bias=False)
    for j in (0, 5):
        lo, hi = fit.slope_interval[j]
        assert fit.scale_used[j]
        # the 95 % interval is ±1.96 SE: twice its half-width is about 4 SE
        assert abs(fit.scale[j] - scale[j]) < (hi - lo), (j, fit.scale[j], lo, hi)
        assert abs(fit.sigma[j] - SIGMA[j]) < (hi - lo) * 1.5  # the intercept at ‖δp‖ = 0


def test_too_few_steps_is_an_error():
    truth, odo, e = _trajectory(5, np.random.default_rng(0), SIGMA)
    with pytest.raises(ParameterError, match="at least 10"):
        odometry_noise(e, odo, truth)


def _planes(n: int, rng: np.random.Generator, a: float, f: float, outliers: float = 0.0) -> PlaneResiduals:
    """Residuals drawn from ``N(0, a² C + f² F)`` with random fit covariances C and diagonal floors F."""
    A = rng.standard_normal((n, 3, 3)) * np.array([1e-3, 1e-3, 1e-2])[None, :, None]
    scale = np.exp(rng.uniform(-2.0, 2.0, n))[:, None, None]  # the fit σ's vary by e^±2
    C = scale**2 * (A @ np.swapaxes(A, 1, 2) + 1e-8 * np.eye(3))
    F = np.einsum("ki,ij->kij", np.tile([3e-3**2, 3e-3**2, 1e-2**2], (n, 1)), np.eye(3))
    R = a**2 * C + f**2 * F
    e = (np.linalg.cholesky(R) @ rng.standard_normal((n, 3, 1)))[..., 0]
    bad = rng.random(n) < outliers
    e[bad] *= 30.0
    return PlaneResiduals(e, C, F, np.arange(n), np.zeros(n, dtype=bool), n)


def test_inflation_alone_matches_the_median_within_its_standard_error():
    rng = np.random.default_rng(5)
    res = _planes(3000, rng, 2.5, 1e-3)  # floors negligible: R ∝ a², the case of the SE formula
    res.floor *= 1e-3**2  # the floors as the filter has them (f = 1 is the drawn 1e-3)
    fit = fit_measurement_noise(res, 3.0, fit_floors=False)
    assert fit.inflation is not None
    assert abs(fit.inflation - 2.5) < 4.0 * fit.inflation_se, (fit.inflation, fit.inflation_se)
    assert abs(np.median(normalized_residuals(res, fit.inflation)) - stats.chi2.ppf(0.5, 3)) < 1e-3
    # 5 % of far outliers shift the median to the clean quantile 0.5/0.95: a known, small bias
    bad = _planes(3000, np.random.default_rng(5), 2.5, 1e-3, outliers=0.05)
    bad.floor *= 1e-3**2
    fit_bad = fit_measurement_noise(bad, 3.0, fit_floors=False)
    shift = math.sqrt(stats.chi2.ppf(0.5 / 0.95, 3) / stats.chi2.ppf(0.5, 3))
    assert abs(fit_bad.inflation - 2.5 * shift) < 4.0 * fit_bad.inflation_se
    assert fit_bad.inflation < 2.5 * 1.05  # a plain χ² mean would have grown ~√(1 + 0.05·900) ≈ 7×


def test_inflation_and_floor_factor_are_both_recovered():
    rng = np.random.default_rng(9)
    res = _planes(4000, rng, 1.5, 0.4)
    fit = fit_measurement_noise(res, 3.0, fit_floors=True)
    # the quartiles of 4000 draws have a relative SE of ~3 %; the factors follow to within ~10 %
    assert abs(math.log(fit.inflation / 1.5)) < 0.15, fit.inflation
    assert abs(math.log(fit.floor_factor / 0.4)) < 0.25, fit.floor_factor
    assert fit.inside_after == pytest.approx(0.95, abs=4.0 * math.sqrt(0.95 * 0.05 / 4000))


def test_floors_too_large_for_the_residuals_leave_the_inflation_unfitted():
    res = _planes(500, np.random.default_rng(2), 1.0, 0.01)
    fit = fit_measurement_noise(res, 3.0, fit_floors=False)  # the floors kept at f = 1: 100× too large
    assert fit.inflation is None and "floors" in fit.message
    with pytest.raises(ParameterError, match="at least"):
        fit_measurement_noise(_planes(5, np.random.default_rng(2), 1.0, 1.0), 3.0)


# ----------------------------------------------------------------------------- the command


@pytest.fixture(scope="module")
def hall(tmp_path_factory) -> Path:
    from sigmaslam.datasets.worlds import generate_world

    return generate_world("hall", tmp_path_factory.mktemp("hall") / "hall", 14, seed=3, workers=1)


def test_cli_truth_writes_a_file_run_reads(hall, tmp_path, capsys):
    out = tmp_path / "cal.toml"
    assert main(["calibrate", str(hall), "--out", str(out), "--no-evaluate"]) == 0
    assert "longitudinal relative odometry error" in capsys.readouterr().out
    text = out.read_text(encoding="utf-8")
    assert "odometry_sigma dx" in text and "quartiles of r²" in text  # both parts were estimated
    from sigmaslam import config as config_tree
    from sigmaslam.cli.configs import RunConfig

    tree = config_tree.load(RunConfig(), out, fmt="toml")
    assert tree.noise.odometry_sigma != RunConfig().noise.odometry_sigma
    from sigmaslam.benchmarks.calibrate3d import file_noise

    assert file_noise(out) == tree.noise  # the benchmark reads [noise] as run --config does
    assert main(["run", str(hall), "--config", str(out), "--filter", "ekf", "--workers", "0",
                 "--no-figures", "--max-scans", "4", "--out", str(tmp_path / "run")]) == 0
    assert (tmp_path / "run" / "metrics.json").is_file()


def test_cli_estimate_limits_what_is_written(hall, tmp_path, capsys):
    from sigmaslam import config as config_tree
    from sigmaslam.cli.configs import RunConfig

    default = RunConfig().noise
    trees = {}
    for part in ("odometry", "measurement"):
        out = tmp_path / f"{part}.toml"
        assert main(["calibrate", str(hall), "--estimate", part, "--no-evaluate", "--out", str(out)]) == 0
        trees[part] = config_tree.load(RunConfig(), out, fmt="toml").noise
    capsys.readouterr()
    odo, meas = trees["odometry"], trees["measurement"]
    assert odo.odometry_sigma != default.odometry_sigma
    assert odo.measurement_inflation == default.measurement_inflation
    assert meas.odometry_sigma == default.odometry_sigma
    assert meas.measurement_inflation != default.measurement_inflation


def test_cli_likelihood_fits_and_prints_before_after(hall, tmp_path, capsys):
    out = tmp_path / "ml.toml"
    assert main(["calibrate", str(hall), "--method", "likelihood", "--max-evaluations", "4",
                 "--fit-fraction", "0.8", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "4 filter runs" in text and "held-out log-likelihood" in text
    assert "vehicle NEES time average" in text
    assert out.is_file()


def test_cli_bad_input_is_a_one_line_error(hall, tmp_path, capsys):
    no_truth = tmp_path / "no-truth"
    shutil.copytree(hall, no_truth)
    (no_truth / "groundtruth.txt").unlink()
    cases = [
        (["calibrate", str(no_truth), "--method", "truth", "--out", str(tmp_path / "a.toml")],
         "ground-truth"),
        (["calibrate", str(hall), "--max-scans", "6", "--out", str(tmp_path / "b.toml")], "at least 11"),
        (["calibrate", str(hall), "--robot", "2", "--out", str(tmp_path / "c.toml")], "2D log"),
        (["calibrate", str(hall), "--out", str(tmp_path / "missing" / "d.toml")], "does not exist"),
    ]
    for args, text in cases:
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert text in err, (args, err)
        assert len(err.strip().splitlines()) == 1, err
        assert not Path(args[-1]).exists()
