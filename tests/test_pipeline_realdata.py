"""All four filters on the three real 3DTK indoor scans (skipped when ../shared is absent)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shared_data import indoor_scans
from sigmaslam.cli.main import main
from sigmaslam.datasets.uos import UosDataset
from sigmaslam.pipeline import run_filters


def _indoor() -> Path | None:
    return indoor_scans()


pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(_indoor() is None, reason="../shared/data/3dtk-indoor not available"),
]


def test_all_four_filters_run_on_the_real_scans():
    ds = UosDataset(_indoor())
    results = run_filters(ds, ["ekf", "ukf", "ckf", "rspkf"])
    odo = ds.odometry_poses
    for r in results:
        assert len(r.scans) == 3
        assert np.allclose(r.poses[0], odo[0])  # starts at the first .pose
        # the robot drove about 1.6 m and 1.8 m forward: the estimate stays near the odometry
        step = np.linalg.norm(np.diff(r.poses[:, :3, 3], axis=0), axis=1)
        assert np.all((step > 1.3) & (step < 2.2)), step
        assert np.abs(r.poses[:, :3, 3] - odo[:, :3, 3]).max() < 0.3
        matched = {d["scan"] for d in r.decisions if d["kind"] == "match"}
        assert matched == {1, 2}  # planes of the first scan are found again in the next two
        for plane, cov in r.landmarks.values():  # on S² × R: rank 3, null along [n, 0]
            assert np.isclose(np.linalg.norm(plane[:3]), 1.0)
            lam = np.linalg.eigvalsh(cov)
            assert lam[0] >= -16 * np.finfo(float).eps * lam[-1] and lam[1] > 0


def test_cli_run_with_all_filters_writes_the_comparison(tmp_path):
    out = tmp_path / "real"
    code = main(["run", str(_indoor()), "--filters", "all", "--out", str(out), "--no-figures"])
    assert code == 0
    rows = json.loads((out / "comparison.json").read_text())["rows"]
    assert [r["filter"] for r in rows] == ["rspkf", "ukf", "ckf", "ekf"]
    assert all(r["n_scans"] == 3 for r in rows)
    assert (out / "rspkf" / "trajectory.tum").is_file() and (out / "ekf" / "map.json").is_file()
    assert not (out / "rspkf" / "metrics.json").exists()  # no ground truth for these scans
