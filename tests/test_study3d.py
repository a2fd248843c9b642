"""``sigmaslam study3d``: its regime transformations, its paired statistics and verdicts, resume,
the report of its folder and the CLI's refusals."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sigmaslam.benchmarks import study3d as s3d
from sigmaslam.benchmarks import world_runs
from sigmaslam.errors import ParameterError
from sigmaslam.geometry import make_pose, odometry_increments, so3_exp
from sigmaslam.pipeline import SlamSettings
from sigmaslam.pipeline.scans import ScanPlanes


def _route(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random-walk route of ``n`` poses (1 m steps, small turns)."""
    T = [np.eye(4)]
    for _ in range(n - 1):
        step = make_pose(so3_exp(rng.normal(0.0, 0.05, 3)), np.array([1.0, 0.0, 0.0]) + rng.normal(0, 0.1, 3))
        T.append(T[-1] @ step)
    return np.array(T)


def _errors(odometry: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    E = np.linalg.inv(odometry_increments(truth)) @ odometry_increments(odometry)
    return E[:, :3, 3], Rotation.from_matrix(E[:, :3, :3]).as_rotvec()


def _sequence(truth: np.ndarray, odometry: np.ndarray, planes_per_scan: int) -> list[ScanPlanes]:
    return [ScanPlanes(i, float(i), odometry[i], [f"plane-{i}-{j}" for j in range(planes_per_scan)], 0.0)
            for i in range(len(truth))]


def test_scaled_odometry_has_its_errors_scaled_relative_to_the_truth():
    rng = np.random.default_rng(3)
    truth = _route(40, rng)
    odo = s3d.heavy_odometry(truth, truth, seed=5)  # some biased heavy-tailed odometry of this route
    t1, w1 = _errors(odo, truth)
    for c in (3.0, 10.0):
        scaled = s3d.scale_odometry_errors(odo, truth, c)
        tc, wc = _errors(scaled, truth)
        # composing and inverting 4×4 rigid motions along the route: errors are round-off, ~1e-12
        np.testing.assert_allclose(tc, c * t1, atol=1e-9)
        np.testing.assert_allclose(wc, c * w1, atol=1e-9)
        np.testing.assert_array_equal(scaled[0], odo[0])
    np.testing.assert_allclose(s3d.scale_odometry_errors(odo, truth, 1.0), odo, atol=1e-9)


def test_odometry_regimes_change_only_the_odometry_and_q():
    rng = np.random.default_rng(4)
    truth = _route(12, rng)
    odo = s3d.heavy_odometry(truth, truth, seed=1)
    seq = _sequence(truth, odo, 3)
    out = s3d.apply_regime(s3d.REGIMES["odo10"], seq, truth, seed=0)
    assert [s.planes for s in out] == [s.planes for s in seq]
    np.testing.assert_allclose(_errors(np.array([s.odometry_pose for s in out]), truth)[0],
                               10 * _errors(odo, truth)[0], atol=1e-9)
    np.testing.assert_array_equal(seq[5].odometry_pose, odo[5])  # the input is left alone
    q = SlamSettings().noise.odometry_sigma
    got = s3d.REGIMES["odo10"].settings("ukf").noise.odometry_sigma
    assert got == pytest.approx(tuple(10 * v for v in q))
    # heavy: redrawn from the truth, seeded (the same for every filter), Q left at its default
    h1, h2 = (s3d.apply_regime(s3d.REGIMES["heavy"], seq, truth, seed=7) for _ in range(2))
    np.testing.assert_array_equal([s.odometry_pose for s in h1], [s.odometry_pose for s in h2])
    assert not np.allclose([s.odometry_pose for s in h1], odo)
    assert s3d.REGIMES["heavy"].settings("rspkf").noise == SlamSettings().noise


def test_outage_removes_the_planes_of_exactly_those_scans():
    truth = _route(60, np.random.default_rng(0))
    seq = _sequence(truth, truth, 4)
    for k in (10, 30):
        out = s3d.apply_regime(s3d.REGIMES[f"outage{k}"], seq, truth, seed=0)
        dark = list(s3d.outage_scans(60, k))
        assert dark == list(range(20, 20 + k))
        assert [i for i, s in enumerate(out) if not s.planes] == dark
        assert all(out[i].planes == seq[i].planes for i in range(60) if i not in dark)
        assert all(o.odometry_pose is s.odometry_pose for o, s in zip(out, seq))
    assert list(s3d.outage_scans(12, 30)) == list(range(4, 12))  # cut at the last scan


def test_sparse_map_keeps_a_seeded_subset_of_each_scan():
    truth = _route(50, np.random.default_rng(1))
    seq = _sequence(truth, truth, 20)
    a, b = (s3d.apply_regime(s3d.REGIMES["sparse25"], seq, truth, seed=2) for _ in range(2))
    assert [s.planes for s in a] == [s.planes for s in b]  # common random numbers across filters
    assert all(set(o.planes) <= set(s.planes) for o, s in zip(a, seq))
    kept = sum(len(s.planes) for s in a)
    n, f = 50 * 20, 0.25
    assert abs(kept - n * f) < 5 * np.sqrt(n * f * (1 - f))  # binomial, 5 standard deviations
    other = s3d.apply_regime(s3d.REGIMES["sparse25"], seq, truth, seed=3)
    assert [s.planes for s in other] != [s.planes for s in a]


def test_rspkf_only_regimes_share_the_other_filters_runs_with_base():
    assert {r for r, g in s3d.REGIMES.items() if g.rspkf_only} == {"nmax1", "nmax50", "adaptive"}
    assert s3d.source_regime("nmax1", "ukf") == "base" and s3d.source_regime("nmax1", "rspkf") == "nmax1"
    assert s3d.REGIMES["nmax1"].settings("ukf") == s3d.REGIMES["base"].settings("ukf")
    got = s3d.REGIMES["adaptive"].settings("rspkf")
    assert (got.n_max, got.n_min, got.eps) == (50, 5, 5e-3)
    assert s3d.REGIMES["base"].settings("rspkf") == SlamSettings()
    assert s3d.REGIMES["euler"].settings("ckf").motion == "euler"
    grid = s3d.StudyGrid(worlds=("hall",), seeds=(0, 1), filters=("ukf", "rspkf"), regimes=("base", "nmax1"))
    assert grid.n_runs() == 2 * (2 + 1)


def _rows(regime: str, diffs_ukf, diffs_ckf, base=1.0, world="campus"):
    rows = []
    for s, (du, dc) in enumerate(zip(diffs_ukf, diffs_ckf)):
        for f, v in (("rspkf", base), ("ukf", base - du), ("ckf", base - dc), ("ekf", base)):
            rows.append({"world": world, "seed": s, "regime": regime, "filter": f,
                         "position_error_mean": v, "position_error_max": 2 * v, "rotation_error_mean_deg": v,
                         "rotation_error_max_deg": v, "nees_time_average": 6.0, "nees_fraction_inside": 0.9,
                         "covariance_repairs": 0})
    return rows


def test_paired_statistics_and_verdicts_on_hand_made_numbers():
    stats = pytest.importorskip("scipy.stats")
    wins = [-0.30, -0.20, -0.25, -0.35]  # RSPKF − UKF per seed: all below 0
    mixed = [-0.1, 0.2, -0.05, 0.1]
    rows = _rows("odo10", wins, wins) + _rows("base", mixed, wins)
    grid = s3d.StudyGrid(worlds=("campus",), seeds=(0, 1, 2, 3), regimes=("base", "odo10"))
    summary = {s["regime"]: s for s in s3d.summarize(rows, grid)}
    p = next(p for p in summary["odo10"]["paired"]["position_error_mean"] if p["name_b"] == "ukf")
    d = np.array(wins)
    half = stats.t.ppf(0.975, 3) * d.std(ddof=1) / 2.0
    assert p["n"] == 4 and p["mean"] == pytest.approx(d.mean(), abs=1e-12)
    assert p["ci"][0] == pytest.approx(d.mean() - half, rel=1e-6)
    assert p["ci"][1] == pytest.approx(d.mean() + half, rel=1e-6)
    pm = next(p for p in summary["odo10"]["paired"]["position_error_max"] if p["name_b"] == "ukf")
    assert pm["mean"] == pytest.approx(2 * d.mean(), abs=1e-12)
    assert summary["odo10"]["verdict"].startswith("The paper's claim (RSPKF more accurate than UKF and CKF) "
                                                  "is supported here: RSPKF beats UKF")
    assert summary["odo10"]["rspkf_better"]
    assert "is not supported here" in summary["base"]["verdict"]
    assert "no significant difference between RSPKF and UKF" in summary["base"]["verdict"]
    assert not summary["base"]["rspkf_better"]
    finding = s3d.finding(list(summary.values()))
    rel = d.mean() / np.mean(1.0 - d)  # UKF's errors are 1 − d_i
    assert f"in: odo10 (RSPKF − UKF {d.mean():+.3g} m, {100 * rel:+.2g} % of UKF's error)" in finding
    assert "not supported" in s3d.finding([summary["base"]])
    assert summary["base"]["filters"]["ekf"]["runs"] == 4


def test_a_win_in_one_world_is_named_world_by_world_when_the_pooled_interval_hides_it(tmp_path):
    """Urban: RSPKF 0.3 m below UKF and CKF on every seed; campus: ±1 m noise. Pooled over both
    worlds the interval contains 0; the urban cell alone is below 0, and the table and the finding
    name it."""
    pytest.importorskip("scipy.stats")
    wins = [-0.30, -0.20, -0.25, -0.35]
    noise = [1.0, -1.0, 1.2, -0.8]
    rows = _rows("odo10", wins, wins, world="urban") + _rows("odo10", noise, noise, world="campus")
    grid = s3d.StudyGrid(worlds=("campus", "urban"), seeds=(0, 1, 2, 3), regimes=("odo10",))
    pooled = s3d.summarize(rows, grid)
    assert not pooled[0]["rspkf_better"]
    by_world = s3d.summarize_by_world(rows, grid)
    assert [s["rspkf_better"] for s in by_world["urban"]] == [True]
    assert [s["rspkf_better"] for s in by_world["campus"]] == [False]
    p = next(p for p in by_world["urban"][0]["paired"]["position_error_mean"] if p["name_b"] == "ukf")
    assert p["n"] == 4 and p["mean"] == pytest.approx(np.mean(wins), abs=1e-12)
    text = s3d.markdown(pooled, grid, by_world)
    assert "| urban | odo10 | 4 |" in text and text.count("| campus | odo10 | 4 |") == 1
    finding = s3d.finding(pooled, by_world)
    assert "the paper's claim is not supported here" in finding
    assert f"World by world, it is in: urban: odo10 (RSPKF − UKF {np.mean(wins):+.3g} m" in finding
    assert s3d.summarize_by_world(rows, replace(grid, worlds=("urban",))) == {}
    from sigmaslam.outputs import json_safe
    from sigmaslam.report.folders import study3d_report

    results = {"benchmark": "study3d", "grid": {"worlds": ["campus", "urban"], "seeds": [0, 1, 2, 3]},
               "summary": pooled, "by_world": by_world, "finding": finding}
    (tmp_path / "results.json").write_text(json.dumps(json_safe(results)), encoding="utf-8")
    tables = {t.title: t for t in study3d_report(tmp_path).tables}
    world = tables["Per world: RSPKF − UKF (d̄ and 95% interval)"]
    assert [(r[0], r[1], r[-1]) for r in world.rows] == [("campus", "odo10", "no"), ("urban", "odo10", "yes")]


def test_paired_figure_gives_the_differences_in_percent_of_ukf_per_world(tmp_path):
    """The bottom row of ``paired_rspkf_ukf.png``: d̄ and its interval × 100 / UKF's mean error, for
    the pooled pairs and for each world (here urban −0.275 m of UKF's 1.275 m, campus ≈ 0)."""
    pytest.importorskip("scipy.stats")
    pytest.importorskip("matplotlib")
    from sigmaslam.benchmarks import study3d_figures as figures

    wins = [-0.30, -0.20, -0.25, -0.35]
    rows = (_rows("odo10", wins, wins, world="urban")
            + _rows("odo10", [0.01, -0.01, 0.02, -0.02], [0.0] * 4, world="campus"))
    grid = s3d.StudyGrid(worlds=("campus", "urban"), seeds=(0, 1, 2, 3), regimes=("odo10",))
    by_world = s3d.summarize_by_world(rows, grid)
    x, mean, lo, hi = figures._paired(by_world["urban"], "position_error_mean", "ukf", relative=True)
    p = next(p for p in by_world["urban"][0]["paired"]["position_error_mean"] if p["name_b"] == "ukf")
    ukf_mean = np.mean(1.0 - np.array(wins))
    assert x == [0] and mean[0] == pytest.approx(100 * np.mean(wins) / ukf_mean, rel=1e-12)
    assert mean[0] - lo[0] == pytest.approx(100 * p["ci"][0] / ukf_mean, rel=1e-12)
    assert mean[0] + hi[0] == pytest.approx(100 * p["ci"][1] / ukf_mean, rel=1e-12)
    path = figures.paired_figure(s3d.summarize(rows, grid), tmp_path / "paired.png", by_world=by_world)
    assert path is not None and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_tiny_study_resumes_without_rerunning_and_reports(tmp_path, monkeypatch):
    from sigmaslam.report.folders import folder_kind, folder_report

    grid = s3d.StudyGrid(worlds=("hall",), seeds=(0,), filters=("ekf", "rspkf"), regimes=("base", "nmax1"),
                         n_scans=4)
    out = tmp_path / "study"
    text = s3d.run_study(grid, out, workers=1, figures=False)
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    rows = results["rows"]
    assert [(r["regime"], r["filter"]) for r in rows] == [("base", "ekf"), ("base", "rspkf"),
                                                          ("nmax1", "ekf"), ("nmax1", "rspkf")]
    assert rows[0]["folder"] == rows[2]["folder"] and rows[1]["folder"] != rows[3]["folder"]
    info = json.loads((out / rows[3]["folder"] / "run.json").read_text(encoding="utf-8"))
    assert info["settings"]["n_max"] == 1
    assert "| base | rspkf − ekf |" in text and results["benchmark"] == "study3d"

    def refuse(*args, **kwargs):
        raise AssertionError("a finished run was run again")

    monkeypatch.setattr(world_runs, "generate_world", refuse)
    monkeypatch.setattr(world_runs, "run_planar_slam", refuse)
    again = s3d.run_study(grid, out, workers=1, figures=False)
    assert json.loads((out / "results.json").read_text(encoding="utf-8"))["rows"] == rows
    assert again == text
    assert len(json.loads((out / "results.json").read_text(encoding="utf-8"))["sessions"]) == 2
    assert folder_kind(out) == "study3d"
    page = folder_report(out)
    assert page.tables and page.verdicts[0] == results["finding"]


def test_grid_checks_its_names():
    with pytest.raises(ParameterError, match="--regimes: unknown odo4"):
        s3d.StudyGrid(regimes=("base", "odo4"))
    with pytest.raises(ParameterError, match="--filters: the study compares rspkf"):
        s3d.StudyGrid(filters=("ukf", "ckf"))


@pytest.mark.parametrize("args, message", [
    (["--regimes", "base,warp"], "error: --regimes: unknown warp; choose from"),
    (["--filters", "ukf"], "error: --filters: the study compares rspkf with other filters; got ukf"),
    (["--seeds", "x"], "error: --seeds: 'x' is not a count, a range A-B or a comma list"),
    (["--scans", "many"], "error: --scans: 'many' is not a number of scans or 'all'"),
    (["--param", "extraction.window=3"], "error: study3d: the [extraction] settings do not apply"),
    (["--param", "filter.name='ukf'"], "error: study3d: filter.name is set by --filters"),
    (["--param", "map.merge_probability=2"], "error: --param: map: merge_probability must be in (0, 1)"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    from sigmaslam.cli.main import main

    assert main(["study3d", "--out", str(tmp_path / "new"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(message)
    assert not (tmp_path / "new").exists()


def test_cli_config_sets_the_settings_every_regime_starts_from(tmp_path):
    from sigmaslam.cli.main import main

    out = tmp_path / "study"
    args = ["study3d", "--worlds", "hall", "--seeds", "0-0", "--scans", "3", "--filters", "ekf,rspkf",
            "--regimes", "odo3", "--workers", "1", "--no-figures", "--out", str(out)]
    sigma = [0.1, 0.2, 0.3, 0.01, 0.02, 0.03]
    params = ["--param", "map.merge_probability=none", "--param", f"noise.odometry_sigma={sigma}"]
    assert main([*args, *params]) == 0
    for f in ("ekf", "rspkf"):
        info = json.loads((out / "runs/hall-seed0-3scans/odo3" / f / "run.json").read_text(encoding="utf-8"))
        assert info["settings"]["merge_probability"] is None and info["settings"]["filter"] == f
        assert info["settings"]["noise"]["odometry_sigma"] == pytest.approx([3 * v for v in sigma])  # odo3
    grid = json.loads((out / "results.json").read_text(encoding="utf-8"))["grid"]
    assert grid["settings"]["merge_probability"] is None


def test_cli_refuses_a_foreign_folder(tmp_path, capsys):
    from sigmaslam.cli.main import main

    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me", encoding="utf-8")
    assert main(["study3d", "--quick", "--out", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert "refusing to write into it" in err and "Traceback" not in err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
