"""The batch reference on a short synthetic campus run: at least as accurate as the filters."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sigmaslam.cli.main import main

gtsam = pytest.importorskip("gtsam")

N_SCANS = 16


@pytest.fixture(scope="module")
def campus_runs(tmp_path_factory):
    from sigmaslam.datasets import open_dataset
    from sigmaslam.datasets.campus import generate_campus
    from sigmaslam.pipeline import run_filters, write_comparison

    root = tmp_path_factory.mktemp("reference_campus")
    data = generate_campus(root / "campus", n_scans=N_SCANS, seed=0, workers=1)
    results = run_filters(open_dataset(data), ["ekf", "rspkf"], description=str(data))
    out = write_comparison(results, root / "runs", figures=False)
    assert main(["reference", str(out), "--incremental", "--true-association"]) == 0
    return data, out


@pytest.mark.parametrize("name", ["ekf", "rspkf"])
def test_reference_is_at_least_as_accurate_as_the_filter(campus_runs, name):
    _, out = campus_runs
    run = out / name
    ref = json.loads((run / "metrics.json").read_text())["reference"]
    fe = ref["filter_errors"]["position_error"]
    fa, ta = ref["filter_association"], ref["true_association"]
    assert fa["batch"]["position_error"]["mean"] <= fe["mean"]
    assert fa["batch"]["position_error"]["max"] <= fe["max"]
    assert ta["batch"]["position_error"]["mean"] <= fe["mean"]
    assert fa["ratio_filter_to_batch"]["position_mean"] >= 1.0
    # iSAM2 solves the same problem: its final estimate is the batch one (to a millimetre)
    assert abs(fa["isam2"]["position_error"]["mean"] - fa["batch"]["position_error"]["mean"]) < 1e-3
    assert len(fa["isam2"]["step_ms"]["per_step"]) == N_SCANS
    assert fa["n_plane_factors"] > N_SCANS and ta["n_plane_factors"] > N_SCANS
    for f in ("trajectory.tum", "map.json", "trajectory_isam2.tum", "trajectory_isam2_online.tum",
              "trajectory_true_association.tum", "map_true_association.json", "reference.json"):
        assert (run / "reference" / f).is_file(), f
    assert not [p for p in run.iterdir() if p.name.startswith(".")]  # nothing half-written left behind


def test_reextracted_planes_give_the_logged_measurements(campus_runs, tmp_path):
    """An association log without z/R (older runs): the planes are extracted again and joined."""
    import shutil

    from sigmaslam.datasets.trajectory import read_tum
    from sigmaslam.reference import planar_reference

    data, out = campus_runs
    run = tmp_path / "ekf"
    shutil.copytree(out / "ekf", run)
    rows = [json.loads(line) for line in (run / "associations.jsonl").read_text().splitlines()]
    stripped = [{k: v for k, v in r.items() if k not in ("z", "R", "centroid")} for r in rows]
    (run / "associations.jsonl").write_text("".join(json.dumps(r) + "\n" for r in stripped))
    planar_reference(run, dataset=data)
    a = read_tum(run / "reference" / "trajectory.tum")[1]
    b = read_tum(out / "ekf" / "reference" / "trajectory.tum")[1]
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_a_log_that_does_not_match_the_dataset_is_an_input_error(campus_runs, tmp_path, capsys):
    import shutil

    _, out = campus_runs
    run = tmp_path / "ekf"
    shutil.copytree(out / "ekf", run)
    rows = [json.loads(line) for line in (run / "associations.jsonl").read_text().splitlines()]
    rows[3]["measurement"] = 99
    (run / "associations.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    before = (run / "metrics.json").read_text()
    assert main(["reference", str(run)]) == 2
    err = capsys.readouterr().err
    assert "associations.jsonl:4:" in err and "measurement 99" in err
    assert (run / "metrics.json").read_text() == before
