"""The robust (M-estimator) option of the batch reference: outliers, clean data, run folders, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from sigmaslam.cli.main import main
from sigmaslam.datasets.log2d import Log2D
from sigmaslam.errors import ParameterError
from sigmaslam.reference.smoother import RobustKernel

SIGMA_ODO = (0.02, 0.02, 0.01)
SIGMA_OBS = (0.05, 0.01)


def _log(n=60, seed=0, outlier_fraction=0.0):
    """A loop of ``n`` ODOM_DELTA steps among 10 landmarks, noise SIGMA_*; a share of the
    observations replaced by gross errors (range + 2…5 m, bearing ± 0.3…1 rad)."""
    rng = np.random.default_rng(seed)
    lm = {str(i + 1): np.array(p, float) for i, p in enumerate(
        [(4, 3), (8, -2), (12, 4), (6, 9), (0, 8), (-3, 4), (10, 10), (14, -3), (2, -4), (7, 4)])}
    x = np.zeros(3)
    truth, obs_t, obs_z, obs_id, odo = [], [], [], [], []
    for k in range(n):
        u = np.array([0.6, 0.0, 2 * np.pi / n])
        c, s = np.cos(x[2]), np.sin(x[2])
        x = np.array([x[0] + c * u[0] - s * u[1], x[1] + s * u[0] + c * u[1], x[2] + u[2]])
        t = float(k + 1)
        odo.append(u + rng.normal(0, SIGMA_ODO))
        truth.append(x.copy())
        for lid, p in lm.items():
            d = p - x[:2]
            r = np.hypot(*d)
            if r < 9:
                b = np.angle(np.exp(1j * (np.arctan2(d[1], d[0]) - x[2])))
                z = np.array([r, b]) + rng.normal(0, SIGMA_OBS)
                if rng.random() < outlier_fraction:
                    z += [rng.uniform(2, 5), rng.choice([-1, 1]) * rng.uniform(0.3, 1.0)]
                obs_t.append(t)
                obs_id.append(lid)
                obs_z.append(z)
    return Log2D(source="mem", odometry_kind="delta", odometry_t=np.arange(1.0, n + 1),
                 odometry_u=np.array(odo),
                 observation_t=np.array(obs_t), observation_z=np.array(obs_z), observation_id=obs_id,
                 truth_t=np.r_[0.0, np.arange(1.0, n + 1)], truth_pose=np.vstack([np.zeros(3), truth]),
                 landmarks=lm, noise={"control": SIGMA_ODO, "observation": SIGMA_OBS,
                                      "initial": (1e-4, 1e-4, 1e-4)})


def _problem(log):
    from sigmaslam.reference.log2d import log_problem

    times = np.unique(np.concatenate([log.odometry_t, log.observation_t, log.truth_t]))
    settings = {"control_noise": SIGMA_ODO, "observation_noise": SIGMA_OBS, "initial_noise": (1e-4,) * 3,
                "association": "known"}
    # initial values: dead reckoning (the truth pose at t = 0 is a time stamp without motion)
    x, init = log.truth_pose[0].copy(), []
    for t in times:
        for u in log.odometry_u[log.odometry_t == t]:
            c, s = np.cos(x[2]), np.sin(x[2])
            x = np.array([x[0] + c * u[0] - s * u[1], x[1] + s * u[0] + c * u[1], x[2] + u[2]])
        init.append(x)
    return log_problem(log, settings, times, np.array(init))


def _truth_rows(problem, log):
    idx = np.searchsorted(problem.times, log.truth_t) + 1
    return idx


def _marginal_sd(problem, poses, landmarks):
    """Posterior standard deviations (x, y of every pose) of the Gaussian problem at ``poses``."""
    import gtsam

    from sigmaslam.reference.smoother import _factors_2d, _graph, _pose2

    by_pose, names, index = _factors_2d(gtsam, problem)
    values = gtsam.Values()
    for k, x in enumerate(poses):
        values.insert(gtsam.symbol_shorthand.X(k), _pose2(gtsam, x))
    for n in names:
        values.insert(gtsam.symbol_shorthand.L(index[n]), np.asarray(landmarks[n], dtype=float))
    marg = gtsam.Marginals(_graph(gtsam, by_pose), values)
    # a Pose2's tangent is [x, y, θ] in the pose's own frame: rotate x, y to the world frame
    sd = []
    for k, x in enumerate(poses):
        C = marg.marginalCovariance(gtsam.symbol_shorthand.X(k))[:2, :2]
        c, s = np.cos(x[2]), np.sin(x[2])
        Rk = np.array([[c, -s], [s, c]])
        sd.append(np.sqrt(np.diag(Rk @ C @ Rk.T)))
    return np.array(sd)


def huber_efficiency_2d(k: float) -> float:
    """Asymptotic efficiency at the normal of the radial Huber M-estimator of a 2-D location
    (the norm r of a whitened 2-D residual is Rayleigh): ``B²/A`` with ``A = E[ψ(r)²]/2 = P(r ≤ k)``
    and ``B = E[ψ'(r) + ψ(r)/r]/2 = P(r ≤ k) + ½ k √(2π) (1 − Φ(k))``."""
    p_in = 1.0 - np.exp(-0.5 * k * k)
    b = p_in + 0.5 * k * np.sqrt(2 * np.pi) * stats.norm.sf(k)
    return float(b * b / p_in)


def test_huber_efficiency_of_the_2d_norm_matches_monte_carlo():
    """The closed form against a simulated location estimate (sample of 200 000 residuals)."""
    from scipy import optimize

    k = 1.345
    eff = huber_efficiency_2d(k)
    rng = np.random.default_rng(0)
    est = []
    for _ in range(400):
        e = rng.normal(size=(200, 2))

        def grad(m, e=e):
            d = e - m
            r = np.linalg.norm(d, axis=1)
            w = np.minimum(1.0, k / np.maximum(r, 1e-12))
            return (w[:, None] * d).sum(0)

        est.append(optimize.root(grad, e.mean(0)).x)
    var = np.var(np.array(est), axis=0).mean() * 200  # n·Var of the estimate; LS has 1
    se = var * np.sqrt(2.0 / (2 * 400))  # SE of a variance from 800 values
    assert abs(1.0 / eff - var) <= 4 * se
    assert 0.9 < eff < 0.95


def test_robust_kernel_checks_its_arguments():
    assert RobustKernel().threshold == 1.345
    assert RobustKernel("tukey").threshold == pytest.approx(4.6851)
    assert RobustKernel("cauchy", 3.0).to_dict() == {"kind": "cauchy", "k": 3.0}
    with pytest.raises(ParameterError):
        RobustKernel("l1")
    with pytest.raises(ParameterError):
        RobustKernel("huber", -1.0)


def test_huber_smoother_resists_outliers_the_gaussian_one_does_not():
    """10 % gross outliers: the Gaussian smoother is pulled many posterior σ off the truth, the
    Huber one stays within the band of the clean solution."""
    pytest.importorskip("gtsam")
    from sigmaslam.reference.smoother import solve_2d

    log = _log(outlier_fraction=0.10, seed=1)
    problem = _problem(log)
    idx = _truth_rows(problem, log)
    gauss = solve_2d(problem, "batch")
    huber = solve_2d(problem, "batch", robust=RobustKernel("huber"))
    clean = solve_2d(_problem(_log(outlier_fraction=0.0, seed=1)), "batch")
    sd = _marginal_sd(problem, clean.poses, clean.landmarks)[idx]
    truth = log.truth_pose[:, :2]
    z_gauss = np.abs(gauss.poses[idx, :2] - truth) / sd
    z_huber = np.abs(huber.poses[idx, :2] - truth) / sd
    assert z_gauss.max() > 6.0  # the outliers matter (else the test could not fail)
    assert z_huber.max() < 4.5  # a consistent estimate: every coordinate inside ±4.5 σ
    rms = [np.sqrt(np.mean(np.sum((p.poses[idx, :2] - truth) ** 2, axis=1))) for p in (gauss, huber)]
    assert rms[1] < rms[0]


def test_huber_and_gaussian_smoothers_agree_on_clean_data():
    """No outliers: x_H − x_LS has variance ≈ (1/eff − 1) Var(x_LS) (the least-squares estimate is
    efficient, so the difference of the two is uncorrelated with it); every coordinate within 4.5 of
    those standard deviations."""
    pytest.importorskip("gtsam")
    from sigmaslam.reference.smoother import solve_2d

    log = _log(outlier_fraction=0.0, seed=2)
    problem = _problem(log)
    idx = _truth_rows(problem, log)
    gauss = solve_2d(problem, "batch")
    huber = solve_2d(problem, "batch", robust=RobustKernel("huber", 1.345))
    sd = _marginal_sd(problem, gauss.poses, gauss.landmarks)[idx]
    scale = np.sqrt(1.0 / huber_efficiency_2d(1.345) - 1.0)
    d = np.abs(huber.poses[idx, :2] - gauss.poses[idx, :2])
    assert np.all(d <= 4.5 * scale * sd)
    assert d.max() > 0  # the kernel is active (some residuals beyond k)


def test_reference_cli_robust_option_writes_its_own_folder(tmp_path, capsys):
    pytest.importorskip("gtsam")
    from sigmaslam.datasets.log2d import write_log2d

    log = _log(n=30, outlier_fraction=0.05, seed=3)
    path = tmp_path / "loop.log"
    log.source = str(path)
    write_log2d(path, log)
    out = tmp_path / "run"
    assert main(["slam2d", str(path), "--filter", "ekf", "--out", str(out), "--no-figures"]) == 0
    assert main(["reference", str(out)]) == 0
    assert main(["reference", str(out), "--robust", "huber", "--robust-k", "2.0"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["reference_huber"]["robust"] == {"kind": "huber", "k": 2.0}
    assert metrics["reference"]["robust"] is None
    assert (out / "reference_huber" / "trajectory.tum").is_file()
    assert (out / "reference" / "map.json").is_file()
    capsys.readouterr()
    assert main(["reference", str(out), "--robust-k", "2.0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "--robust" in err and "Traceback" not in err


def test_realdata_bench_skips_without_the_data(tmp_path, monkeypatch):
    from sigmaslam.benchmarks import realdata

    monkeypatch.setenv(realdata.DATA_ENV, str(tmp_path))
    assert realdata.mrclam_folder() is None
    assert "skipped" in realdata.run(quick=True)


def test_realdata_table_checks_each_line_of_the_acceptance():
    from sigmaslam.benchmarks import realdata

    def run(ate, inside, diverged=False):
        return {"ate": ate, "nees": 3.0, "nis_inside": inside, "diverged": diverged, "seconds": 1.0}

    def smoother(ate):
        return {"ate": ate, "seconds": 1.0, "iterations": 3}

    rows = [{"robot": 1, "n_steps": 10, "rspkf": run(0.40, 0.93), "ekf": run(0.5, 0.9),
             "rspkf_jcbb": run(0.45, 0.93), "smoother": smoother(0.42), "smoother_a_priori": smoother(0.38)},
            {"robot": 3, "n_steps": 10, "rspkf": run(0.50, 0.85, True), "ekf": run(0.5, 0.9),
             "rspkf_jcbb": run(0.60, 0.9), "smoother": smoother(0.40), "smoother_a_priori": smoother(0.60)}]
    from sigmaslam.pipeline.slam2d import Slam2DSettings

    noise = Slam2DSettings(control_noise=(0.01, 0.02), observation_noise=(0.1, 0.01))
    text = realdata.markdown(rows, noise, "t")
    verdicts = [line for line in text.splitlines() if line.startswith(("| 1 |", "| 3 |"))][-2:]
    # 0.40 ≤ 0.42, 0.40 > 0.38, 0.45 ≤ 1.15·0.40, 93 %, silent
    assert verdicts[0] == "| 1 | yes | **no** | yes | yes | yes |"
    # 1.25, 0.83, 1.2, 85 %, fired
    assert verdicts[1] == "| 3 | **no** | yes | **no** | **no** | **no** |"
    assert "| 1 | 10 | 0.400 | 0.420 | 0.95 | 0.380 | 1.05 |" in text
