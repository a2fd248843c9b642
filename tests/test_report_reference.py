"""The report's batch-reference table: read from each filter's metrics.json, escaped, omitted when absent."""

import json

from sigmaslam.report.html import Report, TextTable, render_report
from sigmaslam.report.planar import reference_table


def _metrics(folder, name, with_reference=True):
    (folder / name).mkdir(parents=True)
    ref = {
        "filter_ms_per_scan": 12.5,
        "filter_errors": {"position_error": {"mean": 0.2, "max": 0.5},
                          "rotation_error": {"mean_deg": 0.4}},
        "filter_association": {
            "batch": {"position_error": {"mean": 0.1, "max": 0.25}, "rotation_error": {"mean_deg": 0.3},
                      "ms_per_step": 1.5},
            "ratio_filter_to_batch": {"position_mean": 2.0, "position_max": 2.0},
            "isam2": {"ms_per_step": 3.25},
        },
        "true_association": {"batch": {"position_error": {"mean": 0.05, "max": 0.125}}},
    }
    data = {"reference": ref} if with_reference else {}
    (folder / name / "metrics.json").write_text(json.dumps(data), encoding="utf-8")


def test_reference_table_rows_and_numbers(tmp_path):
    _metrics(tmp_path, "ukf")
    _metrics(tmp_path, "rspkf")
    _metrics(tmp_path, "ekf", with_reference=False)
    table = reference_table(tmp_path, ["ekf", "ukf", "rspkf"])
    assert [r[0] for r in table.rows] == ["UKF", "RSPKF"]
    row = table.rows[1]
    assert row[1] == "0.200 / 0.500" and row[2] == "0.100 / 0.250" and row[3] == "2.00 / 2.00"
    assert row[4] == "0.050 / 0.125" and row[-1] == "3.25"


def test_reference_table_absent_and_escaped(tmp_path):
    _metrics(tmp_path, "ekf", with_reference=False)
    assert reference_table(tmp_path, ["ekf"]) is None
    html = render_report(Report(title="t", tables=[TextTable("<b>x</b>", ["<i>"], [["<script>"]])]))
    assert "<script>" not in html.split("<main>", 1)[1].split("<script", 1)[0]
    assert "&lt;b&gt;x&lt;/b&gt;" in html and "&lt;script&gt;" in html
