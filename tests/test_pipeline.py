"""The planar SLAM pipeline on a tiny plane world (no extractor): accuracy, outputs, determinism."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline_world import sequence
from sigmaslam.datasets.trajectory import read_kitti, read_tum
from sigmaslam.pipeline import SlamSettings, run_planar_slam, write_comparison, write_run


@pytest.fixture(scope="module")
def loop():
    return sequence(40, seed=3)


@pytest.mark.parametrize("name", ["ekf", "ukf", "ckf", "rspkf"])
def test_every_filter_beats_odometry_by_a_clear_margin(loop, name):
    seq, truth = loop
    r = run_planar_slam(seq, name, ground_truth=truth)
    m = r.metrics
    odo_max = m["odometry_position_error"]["max"]
    assert odo_max > 2.0  # the biased odometry drifts by metres over the loop
    assert m["position_error"]["max"] < 0.25 * odo_max
    assert m["position_error"]["mean"] < 0.2
    assert m["rotation_error"]["max"] < m["odometry_rotation_error"]["max"]
    # the loop closes on the planes seen at the start: no wall is mapped twice
    assert len(r.landmarks) <= 21
    assert np.allclose(r.poses[0], seq[0].odometry_pose, atol=1e-9)  # starts at the first .pose


def _assert_plane_covariance(plane, cov):
    """The 4×4 ``[n, d]`` covariance of a plane on S² × R: rank 3, positive on the tangent space and
    null along the radial direction ``[n, 0]`` (to round-off: 16·ε·‖cov‖)."""
    lam = np.linalg.eigvalsh(cov)
    tol = 16 * np.finfo(float).eps * lam[-1]
    assert lam[0] >= -tol and lam[1] > tol
    assert np.linalg.norm(cov @ np.r_[plane[:3], 0.0]) <= tol


def test_unit_norm_kept_and_covariance_positive_definite(loop):
    seq, truth = loop
    r = run_planar_slam(seq[:15], "rspkf", ground_truth=truth[:15])
    for plane, cov in r.landmarks.values():
        assert np.isclose(np.linalg.norm(plane[:3]), 1.0, atol=1e-12)
        _assert_plane_covariance(plane, cov)
    kinds = {d["kind"] for d in r.decisions}
    assert "match" in kinds and "new" in kinds


def test_same_seed_same_result_and_seed_matters(loop):
    seq, truth = loop
    a = run_planar_slam(seq[:12], "rspkf", settings=SlamSettings(seed=5))
    b = run_planar_slam(seq[:12], "rspkf", settings=SlamSettings(seed=5))
    c = run_planar_slam(seq[:12], "rspkf", settings=SlamSettings(seed=6))
    assert np.array_equal(a.x_vehicle, b.x_vehicle)
    assert not np.array_equal(a.x_vehicle, c.x_vehicle)


def test_full_mode_and_euler_motion_run_and_agree_roughly(loop):
    seq, truth = loop
    part = run_planar_slam(seq[:10], "ckf", ground_truth=truth[:10])
    full = run_planar_slam(seq[:10], "ckf", settings=SlamSettings(mode="full"), ground_truth=truth[:10])
    euler = run_planar_slam(seq[:10], "ckf", settings=SlamSettings(motion="euler"), ground_truth=truth[:10])
    assert np.abs(part.x_vehicle - full.x_vehicle).max() < 0.02
    assert euler.metrics["position_error"]["max"] < 0.3


def test_write_run_and_comparison_folders(loop, tmp_path):
    seq, truth = loop
    r = run_planar_slam(seq[:8], "ekf", ground_truth=truth[:8])
    out = write_run(r, tmp_path / "run")
    for name in ["trajectory.tum", "trajectory.kitti", "odometry.tum", "groundtruth.tum", "map.json",
                 "metrics.json", "associations.jsonl", "run.json", "states.npz", "fig3_odometry_error.png",
                 "fig5_map.png", "fig6_position_error.png", "fig7_rotation_error.png"]:
        assert (out / name).is_file(), name
    t, poses = read_tum(out / "trajectory.tum")
    assert np.allclose(poses, r.poses, atol=1e-6) and np.allclose(t, r.timestamps)
    assert np.allclose(read_kitti(out / "trajectory.kitti"), r.poses, atol=1e-6)
    planes = json.loads((out / "map.json").read_text())["planes"]
    assert len(planes) == len(r.landmarks) and all(len(p["hull"]) >= 3 for p in planes)
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["position_error"]["per_scan"]) == 8
    assert set(metrics["timings_ms"]) >= {"filter", "predict", "associate", "update", "augment"}
    log = [json.loads(line) for line in (out / "associations.jsonl").read_text().splitlines()]
    assert len(log) == sum(len(s.planes) for s in seq[:8])
    assert all(d["landmark"] is not None for d in log)
    r2 = run_planar_slam(seq[:8], "rspkf", ground_truth=truth[:8])
    comp = write_comparison([r, r2], tmp_path / "cmp", figures=False)
    rows = json.loads((comp / "comparison.json").read_text())["rows"]
    assert [row["filter"] for row in rows] == ["ekf", "rspkf"]
    md = (comp / "comparison.md").read_text()
    assert "odometry only" in md and "rspkf" in md
    assert (comp / "ekf" / "trajectory.tum").is_file()


def test_an_odometry_slip_is_recovered_instead_of_remapping_the_world(loop):
    import dataclasses

    from sigmaslam.geometry import make_pose, rot_z

    seq, truth = loop
    slip = make_pose(rot_z(np.deg2rad(3.0)), [0.3, 0.0, 0.0])  # a 3° yaw and 0.3 m slip at scan 20
    T20 = seq[20].odometry_pose
    jump = T20 @ slip @ np.linalg.inv(T20)  # one slip in the increment into scan 20, none after
    slipped = [dataclasses.replace(s, odometry_pose=jump @ s.odometry_pose if k >= 20 else s.odometry_pose)
               for k, s in enumerate(seq)]
    r = run_planar_slam(slipped, "ckf", ground_truth=truth)
    at = [d for d in r.decisions if d["scan"] == 20]
    assert all(d["slip_recovery"] for d in at)
    assert sum(d["kind"] == "match" for d in at) >= 3
    assert r.metrics["position_error"]["max"] < 0.3
    assert len(r.landmarks) <= 21


def test_consistency_and_repairs_are_reported(loop, tmp_path):
    """NIS per scan with its χ² band and the covariance repairs go into run.json; a filter told its
    measurements are far more precise than they are is flagged as diverging, a sane one is not."""
    from dataclasses import replace

    from sigmaslam.pipeline.planar import NoiseSettings

    seq, truth = loop
    sane = run_planar_slam(seq, "rspkf", ground_truth=truth)
    assert not sane.consistency["diverged"]
    assert sane.covariance_health["checks"] > 0
    overconfident = SlamSettings(noise=replace(NoiseSettings(), measurement_inflation=0.02, normal_floor=1e-5,
                                               distance_floor=1e-4, level_normal_floor=1e-5))
    bad = run_planar_slam(seq, "ekf", settings=overconfident, ground_truth=truth)
    assert bad.consistency["diverged"] and bad.consistency["diverged_steps"]
    write_run(bad, tmp_path / "bad", figures=False)
    info = json.loads((tmp_path / "bad" / "run.json").read_text())
    assert info["consistency"]["diverged"] and info["summary"]["diverged"]
    assert "covariance_repairs" in info["summary"]
    from sigmaslam import __version__, compiled

    assert info["software"]["sigmaslam"] == __version__
    assert info["software"]["numerics"] == compiled.describe()
