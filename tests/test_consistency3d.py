"""The ``consistency3d`` benchmark harness: its NEES band, its rows, its summaries, resume and the CLI."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from sigmaslam.benchmarks import consistency3d as c3d
from sigmaslam.benchmarks import world_runs
from sigmaslam.choices import MOTIONS
from sigmaslam.errors import ParameterError
from sigmaslam.pipeline import SlamSettings


def test_band_is_the_two_sided_chi2_quantiles_of_six_dof():
    stats = pytest.importorskip("scipy.stats")
    lo, hi = c3d.nees_band()
    want = stats.chi2.ppf([0.025, 0.975], 6)
    # both sides invert the same regularized incomplete gamma function: agreement to round-off
    assert lo == pytest.approx(want[0], rel=1e-10)
    assert hi == pytest.approx(want[1], rel=1e-10)


def test_nees_numbers_skip_the_anchor_and_count_undefined_as_outside():
    band = (1.0, 10.0)
    # scan 0 (the anchor) is skipped; of the other 5: two inside, one below, one above, one undefined
    got = c3d.nees_numbers([0.0, 2.0, 0.5, 9.0, 11.0, None], band)
    assert got == {"n_scans": 5, "fraction_inside": 2 / 5, "fraction_below": 1 / 5, "fraction_above": 1 / 5,
                   "time_average": (2.0 + 0.5 + 9.0 + 11.0) / 4, "undefined": 1}
    assert c3d.nees_numbers([float("nan")] * 3, band)["fraction_inside"] == 0.0


def test_seeds_lists_and_counts():
    assert c3d.parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert c3d.parse_seeds("5") == (0, 1, 2, 3, 4)  # a single number is a count
    assert c3d.parse_seeds("3,7-8") == (3, 7, 8)
    assert c3d.parse_seeds("7-7") == (7,)
    zero = r"a count must be ≥ 1, got 0 \(seed 0 alone: 0-0\)"
    for bad, why in (("4-2", "empty range '4-2'"), ("a", "'a' is not a count"),
                     ("1,x", "'1,x' is not a count"), ("0", zero)):
        with pytest.raises(ParameterError, match=f"--seeds: {why}"):
            c3d.parse_seeds(bad)


def test_grid_defaults_to_every_motion_choice_and_checks_names():
    # a motion added to choices.MOTIONS is in the default grid and accepted without a change here
    assert c3d.Grid().motions == tuple(MOTIONS)
    with pytest.raises(ParameterError, match="--motions: unknown nope"):
        c3d.Grid(motions=("se3", "nope"))
    with pytest.raises(ParameterError, match="--worlds"):
        c3d.Grid(worlds=("mars",))
    with pytest.raises(ParameterError, match="names one twice"):
        c3d.Grid(filters=("ekf", "ekf"))


def test_runs_use_the_settings_of_sigmaslam_run():
    """The harness runs ``SlamSettings()`` with only filter and motion set: the defaults of
    ``sigmaslam run`` (its configuration's ``slam_settings()``), which the CLI layer owns."""
    from sigmaslam.cli.configs import RunConfig

    config = RunConfig()
    assert config.slam_settings() == SlamSettings()
    assert config.sensor.model == "dataset"  # the extractor then uses each scan's declared sensor noise


def _row(world, filt, motion, seed, pos_max):
    return {"world": world, "filter": filt, "motion": motion, "seed": seed, "passes": False,
            "position_error_max": pos_max, **{k: 1.0 for k in c3d.SUMMARY_KEYS if k != "position_error_max"}}


def test_paired_difference_interval_by_hand():
    grid = c3d.Grid(worlds=("hall",), seeds=(0, 1, 2), filters=("ekf",), motions=("se3", "euler"))
    a, b = [1.1, 1.2, 1.6], [1.0, 1.0, 1.0]
    rows = [_row("hall", "ekf", "se3", s, v) for s, v in enumerate(a)]
    rows += [_row("hall", "ekf", "euler", s, v) for s, v in enumerate(b)]
    summary, paired = c3d.summarize(rows, grid)
    # d = (0.1, 0.2, 0.6): mean 0.3, s² = (0.04 + 0.01 + 0.09) / 2 = 0.07, t_{2, 0.975} = 4.302653 (tables)
    half = 4.302653 * math.sqrt(0.07) / math.sqrt(3)
    (p,) = paired
    assert (p["a"], p["b"], p["n"]) == ("se3", "euler", 3)
    assert p["mean"] == pytest.approx(0.3, abs=1e-12)
    assert p["ci"][0] == pytest.approx(0.3 - half, rel=1e-6)  # the table's t value has 7 digits
    assert p["ci"][1] == pytest.approx(0.3 + half, rel=1e-6)
    s = {e["motion"]: e for e in summary}
    assert s["se3"]["position_error_max"] == {"mean": pytest.approx(1.3), "min": 1.1, "max": 1.6, "n": 3}


def test_tiny_grid_rows_are_consistent_and_resume_reads_them(tmp_path, monkeypatch):
    grid = c3d.Grid(worlds=("hall",), seeds=(0,), filters=("ekf",), motions=("se3", "euler"), n_scans=4)
    out = tmp_path / "bench"
    text = c3d.run_grid(grid, out, workers=1)
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    rows = results["rows"]
    assert [(r["filter"], r["motion"]) for r in rows] == [("ekf", "se3"), ("ekf", "euler")]
    lo, hi = results["band"]
    for r in rows:
        metrics = json.loads((out / r["folder"] / "metrics.json").read_text(encoding="utf-8"))
        eps = np.array(metrics["nees"]["per_scan"][1:], dtype=float)
        assert r["n_scans"] == 4 and r["nees_scans"] == 3
        assert 0.0 <= r["nees_fraction_inside"] <= 1.0
        assert r["nees_fraction_inside"] == np.mean((eps >= lo) & (eps <= hi))
        assert r["nees_time_average"] == pytest.approx(np.mean(eps), rel=1e-12)
        assert r["position_error_max"] >= r["position_error_mean"] >= 0.0
        assert r["scans_per_cpu_second"] > r["scans_per_cpu_second_end_to_end"] > 0.0
        assert f"| hall | 0 | ekf | {r['motion']} | 4 |" in text
    assert results["paired"][0]["n"] == 1 and results["paired"][0]["ci"] == [None, None]  # one seed
    assert (out / "table.md").read_text(encoding="utf-8").endswith(text.split("\n\n", 1)[1])

    def refuse(*args, **kwargs):
        raise AssertionError("a finished run was run again")

    monkeypatch.setattr(world_runs, "generate_world", refuse)
    monkeypatch.setattr(world_runs, "run_planar_slam", refuse)
    again = c3d.run_grid(grid, out, workers=1)
    assert json.loads((out / "results.json").read_text(encoding="utf-8"))["rows"] == rows
    assert again.split("\n", 1)[1] == text.split("\n", 1)[1]
    # a run made with other settings (as after a default changed) is not reused
    info_file = out / rows[1]["folder"] / "run.json"
    info = json.loads(info_file.read_text(encoding="utf-8"))
    info["settings"]["n_max"] += 1
    info_file.write_text(json.dumps(info), encoding="utf-8")
    with pytest.raises(AssertionError, match="run again"):
        c3d.run_grid(grid, out, workers=1)


def test_cli_refuses_a_foreign_folder_and_bad_names(tmp_path, capsys):
    from sigmaslam.cli.main import main

    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me", encoding="utf-8")
    assert main(["bench", "consistency3d", "--out", str(foreign), "--worlds", "hall", "--scans", "3"]) == 2
    err = capsys.readouterr().err
    assert "refusing to write into it" in err and "Traceback" not in err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    assert main(["bench", "consistency3d", "--out", str(tmp_path / "new"), "--worlds", "hall,mars"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "error: --worlds: unknown mars; choose from campus, urban, hall"
    assert not (tmp_path / "new").exists()


def test_a_world_can_start_from_a_configuration_file(tmp_path, capsys):
    """``--config WORLD=FILE``: that world's runs use the file's settings (filter and motion still
    set per run); a world not in the grid, or an item without ``=``, is a one-line error."""
    from sigmaslam.cli.main import main

    base = replace(SlamSettings(), noise=replace(SlamSettings().noise, measurement_inflation=1.5))
    grid = c3d.Grid(worlds=("hall",), bases=(("hall", base),))
    s = c3d.run_settings("ekf", "se3", grid.base("hall"))
    assert (s.filter, s.motion, s.noise.measurement_inflation) == ("ekf", "se3", 1.5)
    assert c3d.run_settings("ekf", "se3", grid.base("campus")) == replace(SlamSettings(), filter="ekf",
                                                                          motion="se3")
    with pytest.raises(ParameterError, match="--config"):
        c3d.Grid(worlds=("hall",), bases=(("urban", base),))
    assert main(["bench", "consistency3d", "--out", str(tmp_path / "c"), "--worlds", "hall",
                 "--config", "hall"]) == 2
    assert "expected WORLD=FILE" in capsys.readouterr().err
    assert main(["bench", "consistency3d", "--out", str(tmp_path / "c"), "--worlds", "hall",
                 "--config", f"hall={tmp_path / 'missing.toml'}"]) == 2
    assert "missing.toml" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
