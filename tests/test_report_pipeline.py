"""The report built from a real comparison folder written by the planar pipeline."""

from __future__ import annotations

import json
import re

import pytest

from pipeline_world import sequence
from sigmaslam.pipeline import SlamSettings, run_planar_slam, write_comparison
from sigmaslam.report.html import render_report
from sigmaslam.report.planar import planar_report

EVIL = "<script>alert(1)</script>"


@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    seq, truth = sequence(24, seed=5)
    results = [run_planar_slam(seq, name, settings=SlamSettings(seed=1), ground_truth=truth, description=EVIL)
               for name in ("ekf", "ukf", "ckf", "rspkf")]
    folder = tmp_path_factory.mktemp("runs") / EVIL
    write_comparison(results, folder)
    return results, folder


def test_report_table_matches_the_runs(comparison):
    results, folder = comparison
    report = planar_report(folder)
    names = [r.name for r in report.rows]
    assert names == ["EKF", "UKF", "CKF", "RSPKF", "odometry only"]
    for row, res in zip(report.rows, results):
        assert row.max_position == pytest.approx(res.metrics["position_error"]["max"])
        assert row.mean_rotation_deg == pytest.approx(res.metrics["rotation_error"]["mean_deg"])
        assert row.runtime_ms > 0
    odo = report.rows[-1]
    assert odo.max_position == pytest.approx(results[0].metrics["odometry_position_error"]["max"])
    assert odo.max_position > max(r.max_position for r in report.rows[:4])  # SLAM beats odometry here


def test_report_html_scene_and_escaping(comparison):
    results, folder = comparison
    text = render_report(planar_report(folder))
    assert EVIL not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert len(re.findall(r"<script\b", text)) == 2
    scene = json.loads(re.search(r"id='scene-data'>(.*?)</script>", text, re.S).group(1))
    rspkf = results[3]
    assert 0 < len(scene["planes"]) <= len(rspkf.landmarks)
    assert all(len(p["polygon"]) >= 3 and len(p["normal"]) == 3 for p in scene["planes"])
    paths = {t["name"]: t["points"] for t in scene["trajectories"]}
    assert set(paths) == {"ground truth", "odometry only", "EKF", "UKF", "CKF", "RSPKF"}
    assert paths["RSPKF"][-1] == pytest.approx(rspkf.poses[-1, :3, 3].tolist(), abs=1e-3)
    assert text.count("<img") >= 4  # fig5 + figs 6, 7, 3
