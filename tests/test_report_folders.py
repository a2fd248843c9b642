"""``sigmaslam report`` on every kind of result folder, and the command line's habits."""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sigmaslam.cli.main import COMMANDS, main
from sigmaslam.eval.plots import figure_to_png, plot_error_over_time
from sigmaslam.report.folders import folder_kind, folder_report
from sigmaslam.report.html import render_report
from test_report import fake_comparison

SRC = Path(__file__).resolve().parents[1] / "src"


def _png() -> bytes:
    return figure_to_png(plot_error_over_time({"ekf": [1.0, 2.0]}), dpi=20)


def fake_sim2d(root: Path) -> Path:
    """A sim2d folder in the layout of sigmaslam.sim.study.write_study (summary.json and figures)."""
    root.mkdir(parents=True)
    filters = {}
    for i, name in enumerate(("ekf", "ukf", "rspkf")):
        filters[name] = {"runs": 20, "position_error": {"curve_mean": 1.0 + 0.1 * i, "curve_max": 2.0},
                         "heading_error_deg": {"curve_mean": 0.5, "curve_max": 1.5},
                         "nees": {"time_average": 3.1, "fraction_inside_95": 0.9, "band": [2.2, 3.9],
                                  "dof": 3},
                         "seconds_per_run_step": 2e-5}
    paired = [
        {"name_a": "rspkf", "name_b": "ekf", "mean": -0.25, "ci": [-0.4, -0.1], "std": 0.3, "n": 20,
         "confidence": 0.95, "a_better_fraction": 0.8, "verdict": "rspkf lower"},
        {"name_a": "rspkf", "name_b": "ukf", "mean": 0.01, "ci": [-0.05, 0.07], "std": 0.1, "n": 20,
         "confidence": 0.95, "a_better_fraction": 0.45, "verdict": "no significant difference"},
    ]
    summary = {"settings": {"filters": list(filters), "runs": 20, "seed": 3, "mode": "partial",
                            "association": "known", "map": {"name": "<map>", "landmarks": [[0, 0]] * 7,
                                                            "waypoints": [[0, 0]] * 4}},
               "steps": 100, "filters": filters, "paired": paired, "confidence": 0.95,
               "verdict": "The paper's claim (RSPKF more accurate than UKF and CKF) is not supported here: "
                          "no significant difference between RSPKF and UKF."}
    (root / "summary.json").write_text(json.dumps(summary))
    for name in ("fig1_position_error.png", "fig4_paired_difference.png"):
        (root / name).write_bytes(_png())
    return root


def fake_slam2d(root: Path, truth: bool = True) -> Path:
    """A slam2d folder in the layout of sigmaslam.pipeline.slam2d_outputs.write_slam2d_outputs."""
    (root / "figures").mkdir(parents=True)
    (root / "trajectory.tum").write_text("0 0 0 0 0 0 0 1\n")
    (root / "settings.json").write_text(json.dumps({"log": "walk.log", "filter": "ukf", "runtime_s": 0.5,
                                                    "n_steps": 250, "software": {"numpy": "x"}}))
    (root / "health.json").write_text(json.dumps({
        "covariance_health": {"checks": 100, "repairs": 2},
        "consistency": {"fraction_outside": 0.04, "n_steps_with_update": 50, "diverged": False,
                        "diverged_steps": []}}))
    if truth:
        (root / "metrics.json").write_text(json.dumps({
            "ate_rmse": 0.31, "final_position_error": 0.2,
            "position_error": {"mean": 0.25, "max": 0.61}, "heading_error": {"mean": 0.01, "max": 0.03},
            "nees": {"time_average": 2.9, "fraction_inside": 0.93, "band": [0.216, 9.35]}}))
    (root / "figures" / "map.png").write_bytes(_png())
    return root


def _text(html_text: str) -> str:
    return re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", html_text))


def test_sim2d_folder_report_has_the_paired_differences_cis_and_verdict(tmp_path):
    folder = fake_sim2d(tmp_path / "sim")
    assert folder_kind(folder) == "sim2d"
    text = render_report(folder_report(folder))
    plain = _text(text)
    assert "RSPKF − EKF" in plain and "-0.25" in plain and "-0.4 … -0.1" in plain
    assert "RSPKF lower (the interval excludes 0)" in plain
    assert "RSPKF no significant difference (the interval contains 0)" in plain
    assert "The paper's claim" in text.replace("&#x27;", "'") and "not supported" in plain
    assert "&lt;map&gt;" in text and "<map>" not in text  # escaped
    assert text.count("<img") == 2
    for name in ("EKF", "UKF", "RSPKF"):
        assert f"<th scope='row'>{name}" in text
    assert "RMSE" not in plain  # the study has no RMSE column


def test_slam2d_folder_report_with_and_without_truth(tmp_path):
    folder = fake_slam2d(tmp_path / "s2d")
    assert folder_kind(folder) == "slam2d"
    text = render_report(folder_report(folder))
    plain = _text(text)
    assert "<th scope='row'>UKF" in text and "0.61" in plain and "ATE RMSE [m]" in plain
    assert "2 covariance repairs in 100 checks" in plain and "no divergence flagged" in plain
    assert "2 ms" not in plain and "filter time per step [ms]" in plain
    assert "software" not in plain and text.count("<img") == 1
    bare = fake_slam2d(tmp_path / "bare", truth=False)
    assert "no TRUTH records" in render_report(folder_report(bare))


def test_single_run_folder_report(tmp_path):
    comp = fake_comparison(tmp_path / "c", dataset="d", filters=("ukf",))
    run = comp / "ukf"
    (run / "run.json").write_text(json.dumps({"filter": "ukf", "dataset": "d", "settings": {"mode": "full"},
                                              "summary": json.loads((comp / "comparison.json").read_text())
                                              ["rows"][0]}))
    assert folder_kind(run) == "run"
    report = folder_report(run)
    assert [r.name for r in report.rows] == ["UKF", "odometry only"]
    text = render_report(report)
    assert "planar SLAM with UKF" in text and "fig5" not in text
    assert [t["name"] for t in report.scene["trajectories"]] == ["ground truth", "odometry only", "UKF"]
    assert "class='best'" not in text  # one filter is not "best" of anything


def test_equal_filters_are_a_tie_not_all_best_and_settings_per_filter(tmp_path):
    folder = fake_comparison(tmp_path / "tie", dataset="d", filters=("ekf", "ukf", "ckf", "rspkf"))
    comp = json.loads((folder / "comparison.json").read_text())
    for row in comp["rows"]:
        row["position_max_m"], row["position_mean_m"] = 0.9, 0.3
    (folder / "comparison.json").write_text(json.dumps(comp))
    (folder / "rspkf" / "run.json").write_text(json.dumps({"filter": "rspkf", "settings": {"filter": "rspkf",
                                                                                           "n_max": 10}}))
    report = folder_report(folder)
    text = render_report(report)
    assert "class='best'" not in text
    assert any(v.startswith("Tie: EKF, UKF, CKF, RSPKF have the same maximum position error") for v in
               report.verdicts)
    # the settings table has a column per filter and marks the rows that differ
    assert list(report.settings_by_filter) == ["EKF", "UKF", "CKF", "RSPKF"]
    assert "<tr class='differs'><th scope='row'>filter</th><td>ekf</td><td>ukf</td>" in text
    assert "slam.filter" not in text
    # the viewer gives each filter its own dash pattern
    dashes = [t.get("dash") for t in report.scene["trajectories"]
              if t["name"] in ("EKF", "UKF", "CKF", "RSPKF")]
    assert len({json.dumps(d) for d in dashes}) == 4
    # every table scrolls inside its box instead of widening the page
    assert text.count("<table") == text.count("<div class='scroll'><table")


def test_report_command_on_each_kind_and_bad_folders(tmp_path, capsys):
    for folder in (fake_sim2d(tmp_path / "sim"), fake_slam2d(tmp_path / "s2d")):
        assert main(["report", str(folder)]) == 0
        assert (folder / "report.html").is_file()
    capsys.readouterr()
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "summary.json").write_text("{not json")
    assert main(["report", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "summary.json" in err[0]


def test_unwritable_out_is_one_line_and_exit_2(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    folder = fake_sim2d(tmp_path / "sim")
    assert main(["report", str(folder), "--out", str(blocker / "sub" / "r.html")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {blocker}") and "Traceback" not in err[0]
    assert main(["synth", "--scans", "1", "--out", str(blocker / "world")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and str(blocker) in err[0]
    # a run is refused before it starts, not after its scans
    assert main(["run", str(tmp_path), "--out", str(blocker / "a" / "b")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {blocker}: is not a folder, so {blocker / 'a' / 'b'} cannot be created"]


def test_folders_and_files_follow_the_umask(tmp_path):
    from sigmaslam.outputs import atomic_output_dir, atomic_write_text

    old = os.umask(0o027)
    try:
        with atomic_output_dir(tmp_path / "out") as tmp:
            (tmp / "a.txt").write_text("a")
        atomic_write_text(tmp_path / "cfg.toml", "x = 1\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == 0o750
    assert stat.S_IMODE((tmp_path / "cfg.toml").stat().st_mode) == 0o640


def test_filter_and_filters_together_is_an_error(tmp_path, capsys):
    assert main(["run", str(tmp_path), "--filter", "ukf", "--filters", "ekf,rspkf", "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "--filter ukf and --filters ekf,rspkf given together" in err
    assert not (tmp_path / "o").exists()


def test_every_help_has_an_example_and_python_m_works(capsys):
    for name in [None, *COMMANDS]:
        assert main(([name] if name else []) + ["--help"]) == 0
        out = capsys.readouterr().out
        assert re.search(r"^\s*Examples?:\s*$", out, re.M), f"{name or 'sigmaslam'} --help has no example"
        example = out.split("Example", 1)[1]
        assert "sigmaslam" in example
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    done = subprocess.run([sys.executable, "-m", "sigmaslam", "--help"], capture_output=True, text=True,
                          env=env, timeout=60)
    assert done.returncode == 0 and "Usage: sigmaslam" in done.stdout
    assert (SRC / "sigmaslam" / "py.typed").is_file()


def test_only_the_process_entry_freezes_the_heap_at_exit(monkeypatch, capsys):
    """``main()`` from ``sys.argv`` (the script, ``python -m``) freezes the heap before the process
    ends, whatever the exit status; ``main(argv)`` (a caller that goes on, e.g. these tests) never."""
    import gc

    frozen = []
    monkeypatch.setattr(gc, "freeze", lambda: frozen.append(True))
    monkeypatch.setattr(sys, "argv", ["sigmaslam", "--help"])
    assert main() == 0 and frozen == [True]
    monkeypatch.setattr(sys, "argv", ["sigmaslam", "no-such-command"])
    assert main() == 2 and frozen == [True, True]
    assert main(["--help"]) == 0 and main(["no-such-command"]) == 2 and frozen == [True, True]
    capsys.readouterr()


def test_progress_rate_is_not_infinite():
    from sigmaslam.cli.run import _progress_bar

    bar, progress = _progress_bar()
    progress("synth", 1, 10)  # the first report, right after the first scan
    progress("synth", 2, 10)
    task = bar.tasks[0]
    assert task.fields["rate"] == ""  # no rate from an interval too short to time
    assert np.isfinite(task.completed)


def test_figures_drawn_by_the_pool_are_the_ones_drawn_in_process(tmp_path):
    from pipeline_world import sequence
    from sigmaslam.pipeline import SlamSettings, run_planar_slam, write_comparison
    from sigmaslam.pipeline.figure_pool import FigurePool

    seq, truth = sequence(5, seed=2)
    results = [run_planar_slam(seq, name, settings=SlamSettings(seed=1), ground_truth=truth)
               for name in ("ekf", "ukf")]
    write_comparison(results, tmp_path / "cmp-here")  # run folders and joint figures
    with FigurePool(2) as pool:
        write_comparison(results, tmp_path / "cmp-pool", pool=pool)
    for a, b in (("cmp-here", "cmp-pool"),):
        pngs = sorted(p.relative_to(tmp_path / a) for p in (tmp_path / a).rglob("*.png"))
        assert len(pngs) >= 4
        assert pngs == sorted(p.relative_to(tmp_path / b) for p in (tmp_path / b).rglob("*.png"))
        for rel in pngs:
            assert (tmp_path / a / rel).read_bytes() == (tmp_path / b / rel).read_bytes(), rel


def test_figure_shares_balance_the_known_costs():
    """Fig. 3 (cost 3) goes alone to one child and the three others to the second, not Figs 5 and 7
    against Figs 6 and 3 as a round robin would; each share keeps the jobs' order; one process
    takes everything, and there are never more shares than jobs."""
    from sigmaslam.pipeline import figures
    from sigmaslam.pipeline.figure_pool import balanced_shares

    jobs = [(figures.figure_map, (), "fig5"), (figures.figure_errors, (), "fig6"),
            (figures.figure_errors, (), "fig7"), (figures.figure_odometry_error, (), "fig3")]
    got = [[name for _, _, name in share] for share in balanced_shares(jobs, 2)]
    assert sorted(got) == [["fig3"], ["fig5", "fig6", "fig7"]]
    assert [[n for _, _, n in s] for s in balanced_shares(jobs, 1)] == [["fig5", "fig6", "fig7", "fig3"]]
    assert len(balanced_shares(jobs[:1], 4)) == 1 and balanced_shares([], 2) == []


def _broken_figure():
    raise ValueError("no such data")


def test_a_figure_that_cannot_be_drawn_is_an_error_not_a_missing_file(tmp_path):
    from sigmaslam.pipeline.figure_pool import FigurePool

    with FigurePool(1) as pool:
        batch = pool.start([(_broken_figure, (), tmp_path / "x.png")])
        with pytest.raises(RuntimeError, match="no such data"):
            batch.wait()
        ok = pool.start([])  # the pool still serves after a failed batch
        ok.wait()
