"""The HTML report: self-contained, escaped, with table, figures and the inline 3D scene."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from sigmaslam.datasets.trajectory import write_tum
from sigmaslam.errors import InputError
from sigmaslam.eval.plots import figure_to_png, plot_error_over_time
from sigmaslam.geometry import make_pose, rot_z
from sigmaslam.report.html import Figure, Report, TableRow, render_report, safe_json, write_report
from sigmaslam.report.planar import planar_report

EVIL = "<script>alert(1)</script>"


def _poses(n: int, offset: float = 0.0) -> np.ndarray:
    t = np.stack([np.linspace(0, 10, n) + offset, np.sin(np.linspace(0, 3, n)), np.zeros(n)], axis=1)
    return make_pose(rot_z(np.linspace(0, 1, n)), t)


def fake_comparison(root, dataset: str = EVIL, filters=("ukf", "ckf", "rspkf")):
    """A comparison folder in the layout of sigmaslam.pipeline.write_comparison."""
    root.mkdir(parents=True)
    png = figure_to_png(plot_error_over_time({"rspkf": [1.0, 2.0]}), dpi=30)
    rows = []
    for i, name in enumerate(filters):
        sub = root / name
        sub.mkdir()
        n = 20
        write_tum(sub / "trajectory.tum", _poses(n, 0.1 * i))
        write_tum(sub / "groundtruth.tum", _poses(n))
        write_tum(sub / "odometry.tum", _poses(n, 1.0))
        planes = [{"id": 0, "normal": [0.0, 0.0, 1.0], "d": 0.0,
                   "hull": [[0, -2, 0], [10, -2, 0], [10, 2, 0], [0, 2, 0]]},
                  {"id": 1, "normal": [0.0, 1.0, 0.0], "d": -2.0,
                   "hull": [[0, 2, 0], [10, 2, 0], [10, 2, 2.5], [0, 2, 2.5]]}]
        (sub / "map.json").write_text(json.dumps({"planes": planes}))
        (sub / "run.json").write_text(json.dumps({"filter": name, "dataset": dataset,
                                                  "settings": {"filter": name, "note": "<b>bold</b>"}}))
        (sub / "metrics.json").write_text(json.dumps({
            "odometry_position_error": {"mean": 2.0, "max": 5.0, "rmse": 2.5},
            "odometry_rotation_error": {"mean": 0.05, "max": 0.1, "rmse": 0.06}}))
        (sub / "fig5_map.png").write_bytes(png)
        rows.append({"filter": name, "mode": "partial", "n_scans": n, "n_landmarks": 2,
                     "filter_ms_per_scan": 3.0 + i, "position_mean_m": 0.3 - 0.05 * i,
                     "position_max_m": 0.9 - 0.1 * i, "position_rmse_m": 0.35, "rotation_mean_deg": 0.5,
                     "rotation_max_deg": 1.5, "odometry_position_max_m": 5.0,
                     "odometry_position_mean_m": 2.0, "nees_mean": 7.5})
    (root / "comparison.json").write_text(json.dumps({"dataset": dataset, "rows": rows}))
    (root / "fig6_position_error.png").write_bytes(png)
    (root / "fig7_rotation_error.png").write_bytes(png)
    return root


def _scene(html_text: str) -> dict:
    m = re.search(r"<script type='application/json' id='scene-data'>(.*?)</script>", html_text, re.S)
    assert m is not None
    return json.loads(m.group(1))


def test_safe_json_cannot_close_the_script_element():
    text = safe_json({"name": EVIL, "x": float("nan"), "a&b": "</script><!--"})
    assert "<" not in text and ">" not in text and "&" not in text
    back = json.loads(text)
    assert back == {"name": EVIL, "x": None, "a&b": "</script><!--"}


def test_planar_report_from_a_comparison_folder_is_escaped_and_self_contained(tmp_path):
    folder = fake_comparison(tmp_path / EVIL)
    report = planar_report(folder)
    out = write_report(tmp_path / "report.html", report)
    text = out.read_text(encoding="utf-8")
    # the only <script> elements are the viewer and the scene data; no injected markup survives
    assert EVIL not in text and "<b>bold</b>" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text and "&lt;b&gt;bold&lt;/b&gt;" in text
    assert len(re.findall(r"<script\b", text)) == 2
    # offline: no external URL is referenced
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:)?//", text)
    assert "data:image/png;base64," in text and text.count("<img") == 3  # fig5, fig6, fig7
    scene = _scene(text)
    assert len(scene["planes"]) == 2 and scene["map_filter"] == "rspkf"
    names = [t["name"] for t in scene["trajectories"]]
    assert names == ["ground truth", "odometry only", "UKF", "CKF", "RSPKF"]
    assert len(scene["trajectories"][0]["points"]) == 20
    # table: every filter, the baseline with ratios, the paper's numbers beside
    for name in ("UKF", "CKF", "RSPKF", "odometry only"):
        assert f"<th scope='row'>{name}" in text
    assert "≈ 6.5" in text and "≈ 4" in text and "real Hannover set" in text
    assert "0.14×" in text  # RSPKF max 0.7 m vs odometry 5 m
    assert "RSPKF maximum position error 0.700 m vs UKF 0.900 m: lower" in text
    assert "class='best'>0.7<" in text


def test_report_without_scene_or_rows_and_numbers_formatting(tmp_path):
    r = Report(title="t <1>", rows=[TableRow("a", 1.23456, float("nan"))],
               figures=[Figure("cap & more", b"\x89PNG")], settings={"x": {"y": 1}})
    text = render_report(r)
    assert "<title>t &lt;1&gt;</title>" in text and "cap &amp; more" in text
    assert "<td>1.23</td>" in text and "<td>–</td>" in text
    assert "x.y" in text and "scene-data" not in text


def test_missing_folder_is_a_user_error(tmp_path):
    with pytest.raises(InputError, match=r"comparison\.json"):
        planar_report(tmp_path)


def test_report_of_a_run_without_ground_truth(tmp_path):
    folder = fake_comparison(tmp_path / "notruth", dataset="plain", filters=("ekf", "rspkf"))
    comp = json.loads((folder / "comparison.json").read_text())
    for row in comp["rows"]:
        for key in [k for k in row if k.startswith(("position", "rotation", "odometry", "nees"))]:
            del row[key]
    (folder / "comparison.json").write_text(json.dumps(comp))
    for sub in ("ekf", "rspkf"):
        (folder / sub / "groundtruth.tum").unlink()
    report = planar_report(folder)
    assert [r.name for r in report.rows] == ["EKF", "RSPKF"] and report.baseline is None
    assert report.verdicts == []
    text = render_report(report)
    assert "<td>–</td>" in text
    assert [t["name"] for t in _scene(text)["trajectories"]] == ["odometry only", "EKF", "RSPKF"]


def test_report_command(tmp_path, capsys):
    from sigmaslam.cli.main import main

    folder = fake_comparison(tmp_path / "runs")
    assert main(["report", str(folder), "--title", "T <x>"]) == 0
    path = folder / "report.html"
    assert f"report: {path.absolute()}" in capsys.readouterr().out
    assert "<h1>T &lt;x&gt;</h1>" in path.read_text(encoding="utf-8")
    assert main(["report", str(tmp_path)]) == 2
    assert "not a sigmaslam result folder" in capsys.readouterr().err
