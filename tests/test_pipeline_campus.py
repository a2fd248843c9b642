"""End to end on a short synthetic campus sequence: scans → planes → SLAM, every filter beats odometry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sigmaslam.cli.main import main
from sigmaslam.datasets.campus import generate_campus
from sigmaslam.datasets.uos import UosDataset
from sigmaslam.pipeline import run_filters

N_SCANS = 40


@pytest.fixture(scope="module")
def campus(tmp_path_factory):
    return generate_campus(tmp_path_factory.mktemp("campus") / "campus", n_scans=N_SCANS, seed=7)


@pytest.fixture(scope="module")
def results(campus):
    return run_filters(UosDataset(campus), ["ekf", "ukf", "ckf", "rspkf"])


@pytest.mark.slow
@pytest.mark.parametrize("i", range(4))
def test_every_filter_beats_odometry_on_the_campus(results, i):
    r = results[i]
    m = r.metrics
    odo = m["odometry_position_error"]
    assert odo["max"] > 0.3  # the campus odometry drifts (scale and yaw bias, slips)
    assert m["position_error"]["mean"] < 0.35 * odo["mean"], r.filter
    assert m["position_error"]["max"] < 0.4 * odo["max"], r.filter
    assert m["position_error"]["final"] < 0.35 * odo["final"], r.filter
    assert m["rotation_error"]["mean"] < m["odometry_rotation_error"]["mean"], r.filter
    assert np.isfinite(m["nees"]["time_average"])
    assert len(r.landmarks) >= 5


@pytest.mark.slow
def test_cli_run_on_the_campus_writes_metrics(campus, tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(campus), "--filter", "ckf", "--out", str(out), "--max-scans", "12"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_scans"] == 12
    assert len(metrics["timings_ms"]["filter"]["per_scan"]) == 12
    for name in ["fig3_odometry_error.png", "fig5_map.png", "fig6_position_error.png",
                 "fig7_rotation_error.png", "trajectory.tum", "trajectory.kitti", "groundtruth.tum",
                 "map.json", "associations.jsonl"]:
        assert (out / name).is_file(), name
