"""``sigmaslam demo`` end to end on a few scans of a freshly generated campus."""

from __future__ import annotations

import re

import pytest

from sigmaslam.cli.main import main

campus = pytest.importorskip("sigmaslam.datasets.campus")

EVIL = "<script>alert(1)</script>"


def test_demo_writes_one_self_contained_report(tmp_path, monkeypatch, capsys):
    root = campus.generate_campus(tmp_path / EVIL, n_scans=6, seed=0, workers=1)
    calls = []

    def fake_ensure(cache_dir=None):
        calls.append(cache_dir)
        return root

    monkeypatch.setattr(campus, "ensure_default_campus", fake_ensure)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--scans", "6", "--cache", str(tmp_path / "cache")]) == 0
    assert calls == [tmp_path / "cache"]
    printed = capsys.readouterr().out
    report = out / "report.html"
    assert f"report: {report.absolute()}" in printed
    text = report.read_text(encoding="utf-8")
    assert EVIL not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert len(re.findall(r"<script\b", text)) == 2
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:)?//", text)
    for name in ("EKF", "UKF", "CKF", "RSPKF", "odometry only"):
        assert f"<th scope='row'>{name}" in text
    assert text.count("data:image/png;base64,") >= 3
    assert (out / "runs" / "rspkf" / "trajectory.tum").is_file()
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # no half-written folders


def test_demo_rejects_unknown_filter(tmp_path, capsys):
    assert main(["demo", "--filters", "ukf,pf", "--out", str(tmp_path / "d")]) == 2
    assert "unknown filter" in capsys.readouterr().err
