"""The synthetic campus: ray casting, world, route, odometry drift, files, determinism, the synth command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sigmaslam.cli.main import main
from sigmaslam.datasets import campus
from sigmaslam.datasets.campus import campus_poses, generate_campus
from sigmaslam.datasets.campus_world import CLUTTER_ID0, build_world
from sigmaslam.datasets.laser import RotatingScanner
from sigmaslam.datasets.raycast import NO_HIT, RayGrid, Scene, cast_rays
from sigmaslam.datasets.uos import UosDataset
from sigmaslam.geometry import pose_to_state, rotation_angle


@pytest.fixture(scope="module")
def world():
    return build_world(0)


@pytest.fixture(scope="module")
def short_campus(tmp_path_factory):
    out = tmp_path_factory.mktemp("campus") / "c4"
    return generate_campus(out, n_scans=4, seed=0, workers=1, labels=True)


def _toy_scene() -> Scene:
    return Scene(
        plane_n=np.array([[0.0, 0.0, 1.0]]), plane_d=np.array([1.0]), plane_xlo=np.array([-np.inf]),
        plane_xhi=np.array([np.inf]), plane_labels=np.array([7]),
        box_center=np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 10.0]]), box_half=np.array([[1.0, 1.0, 1.0]] * 2),
        box_yaw=np.array([0.0, np.pi / 4]), box_labels=np.array([np.arange(6) + 10, np.arange(6) + 20]),
        cyl_center=np.array([[0.0, 5.0]]), cyl_radius=np.array([0.5]), cyl_z=np.array([[-1.0, 1.0]]),
        cyl_labels=np.array([30]),
        ell_center=np.array([[0.0, -5.0, 0.0], [3.0, 0.0, 0.0]]),
        ell_axes=np.array([[1.0, 2.0, 1.0], [0.2] * 3]),
        ell_yaw=np.array([0.0, 0.0]), ell_labels=np.array([40, 41]),
    )


def test_ray_casting_nearest_hit_and_labels():
    u = np.array([[1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, -1], [0, 0, 1], [-1, 0, 0],
                  [0, 0.6, 0.8], [0.0, 0.0, 1.0]], dtype=float)
    u[-1] = [np.sin(0.1), 0.0, np.cos(0.1)]
    t, lab = cast_rays(_toy_scene(), np.zeros(3), u, 30.0)
    # +x: the small sphere at x=3 occludes the box face at x=4
    assert lab.tolist() == [41, 30, 40, 7, 24, NO_HIT, NO_HIT, 24]  # upward rays enter the -z face
    np.testing.assert_allclose(t[:5], [2.8, 4.5, 3.0, 1.0, 9.0])
    # beyond the top of the cylinder (z = 1) the ray at 53° elevation misses it
    t2, lab2 = cast_rays(_toy_scene(), np.array([10.0, 0.0, 0.0]), np.array([[-1.0, 0.0, 0.0]]), 30.0)
    assert lab2.tolist() == [11] and t2[0] == pytest.approx(4.0)  # the box's +x face
    t3, lab3 = cast_rays(_toy_scene(), np.zeros(3), np.array([[1.0, 0.0, 0.0]]), 2.0)
    assert lab3.tolist() == [NO_HIT] and np.isinf(t3[0])  # out of range


def test_grid_candidates_give_the_same_hits_as_testing_every_pair(world):
    scanner = RotatingScanner(sweeps=60, beams=70)
    truth, _ = campus_poses(300, 0, world)
    for T in truth[[0, 150, 299]]:
        u = scanner.directions @ T[:3, :3].T
        dense = cast_rays(world.scene, T[:3, 3], u, 30.0)
        fast = cast_rays(world.scene, T[:3, 3], u, 30.0, RayGrid(60, scanner.elevations, T[:3, :3]))
        np.testing.assert_array_equal(dense[0], fast[0])
        np.testing.assert_array_equal(dense[1], fast[1])


def test_world_planes_are_consistent(world):
    planes = world.planes
    kinds = {p["kind"] for p in planes}
    assert {"facade", "ground", "wall", "roof"} <= kinds
    assert sum(p["kind"] == "facade" for p in planes) >= 30
    assert sum(p["kind"] == "ground" for p in planes) == 4
    for p in planes:
        n, d, poly = np.array(p["n"]), p["d"], np.array(p["polygon"])
        assert abs(np.linalg.norm(n) - 1.0) < 1e-12
        np.testing.assert_allclose(poly @ n + d, 0.0, atol=1e-5)
        newell = np.cross(poly, np.roll(poly, -1, axis=0)).sum(axis=0)  # twice the area times the normal
        assert newell @ n > 0.0 and np.linalg.norm(newell) / 2 == pytest.approx(p["area"], rel=1e-6)
    by_name = {p["name"]: p for p in planes}
    # B1 and B2 share their south façade plane 8 m apart; S1 and S2 their north one
    assert by_name["B1 south"]["group"] == by_name["B2 south"]["group"]
    assert by_name["S1 north"]["group"] == by_name["S2 north"]["group"]
    assert by_name["B1 south"]["id"] in by_name["B2 south"]["coplanar_with"]
    tilts = [np.degrees(np.arccos(p["n"][2])) for p in planes if p["kind"] == "ground"]
    assert 0.5 < max(tilts) < 3.0 and len({round(t, 3) for t in tilts}) >= 3  # gentle, different tilts
    kinds_clutter = {c["kind"] for c in world.clutter}
    assert {"tree", "car", "person"} <= kinds_clutter and all(c["id"] >= CLUTTER_ID0 for c in world.clutter)


def test_car_bodies_are_listed_planes_and_label_their_rays(world):
    """A car body is a box: its sides and top are true planes; rays on them get those ids."""
    by_id = {p["id"]: p for p in world.planes}
    cars = [c for c in world.clutter if c["kind"] == "car"]
    assert cars and all(len(c["planes"]) == 5 for c in cars)
    for car in cars:
        body = next(p for p in car["parts"] if p["shape"] == "box")
        yaw = np.deg2rad(body["yaw"])
        left = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        centre = np.array(body["center"], dtype=float)
        face = centre + body["half"][1] * left  # middle of the +y side, clear of wheels and cabin
        origin = face + 6.0 * left
        t, lab = cast_rays(world.scene, origin, -left[None], 30.0)
        plane = by_id[int(lab[0])]
        assert plane["kind"] == "car" and int(lab[0]) in car["planes"]
        np.testing.assert_allclose(np.array(plane["n"]), left, atol=1e-12)
        assert t[0] == pytest.approx(6.0) and abs(np.array(plane["n"]) @ face + plane["d"]) < 1e-9


def test_route_is_a_closed_loop_with_small_roll_and_pitch(world):
    truth, _ = campus_poses(468, 0, world)
    p = truth[:, :3, 3]
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert 0.2 < steps.min() and steps.max() < 0.6 and 0.3 < steps.mean() < 0.45
    assert np.linalg.norm(p[-1] - p[0]) < 2.0  # back near the start
    assert np.ptp(p[:, 0]) > 50 and np.ptp(p[:, 1]) > 20  # the 60 m x 30 m campus
    rp = np.degrees(np.abs(pose_to_state(truth)[:, 3:5]))
    assert 0.5 < rp.max() < 4.0


def test_odometry_drifts_several_metres(world):
    truth, odo = campus_poses(468, 0, world)
    err = np.linalg.norm(truth[:, :3, 3] - odo[:, :3, 3], axis=1)
    assert err[0] == 0.0
    assert 5.0 < err.max() < 10.0
    assert np.degrees(rotation_angle(truth[-1, :3, :3].T @ odo[-1, :3, :3])) > 3.0
    drifts = [np.linalg.norm(np.subtract(*(a[:, :3, 3] for a in campus_poses(468, s, world))), axis=1).max()
              for s in (1, 2)]
    assert min(drifts) > 2.0  # other seeds drift too


def test_short_sequence_is_the_start_of_the_default_one(world):
    t40, o40 = campus_poses(40, 0, world)
    t468, o468 = campus_poses(468, 0, world)
    np.testing.assert_array_equal(t40, t468[:40])
    np.testing.assert_array_equal(o40, o468[:40])


def test_files_load_as_a_uos_dataset(short_campus):
    names = sorted(p.name for p in short_campus.iterdir())
    for n in range(4):
        assert f"scan{n:03d}.3d" in names and f"scan{n:03d}.pose" in names
    assert {"groundtruth.txt", "odometry.txt", "world.json", "metadata.json"} <= set(names)
    ds = UosDataset(short_campus)
    assert len(ds) == 4 and ds.name == "campus-seed0"
    for scan in ds:
        assert scan.grid_shape == (150, 180) and scan.valid.size == 27000
        assert 17_000 < len(scan.points) < 23_000  # about 20,000 points per scan
        assert np.linalg.norm(scan.points, axis=1).max() < 30.2  # no-return rays dropped
    gt = ds.ground_truth
    assert gt.shape == (4, 4, 4)
    np.testing.assert_allclose(ds.odometry_poses[0], gt[0], atol=1e-9)  # odometry starts at the truth
    world_json = json.loads((short_campus / "world.json").read_text())
    assert world_json["n_scans"] == 4 and len(world_json["planes"]) > 30


def test_labelled_points_lie_on_their_true_planes(short_campus, world):
    ds = UosDataset(short_campus)
    scan = ds[1]
    labels = np.load(short_campus / "scan001.labels.npy")[scan.valid]
    T = ds.ground_truth[1]
    x = scan.points @ T[:3, :3].T + T[:3, 3]
    planes = {p["id"]: p for p in world.planes}
    on_plane = np.isin(labels, list(planes))
    assert on_plane.mean() > 0.6
    nd = np.array([[*planes[int(k)]["n"], planes[int(k)]["d"]] for k in labels[on_plane]])
    residual = np.abs((x[on_plane] * nd[:, :3]).sum(axis=1) + nd[:, 3])
    assert np.median(residual) < 0.03 and np.quantile(residual, 0.99) < 0.1  # range noise σ = 2.5 cm


def test_deterministic_for_a_seed(tmp_path):
    a = generate_campus(tmp_path / "a", n_scans=2, seed=3, workers=1)
    b = generate_campus(tmp_path / "b", n_scans=2, seed=3, workers=2)
    c = generate_campus(tmp_path / "c", n_scans=2, seed=4, workers=1)
    for name in ("scan001.3d", "scan001.pose", "groundtruth.txt", "world.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert (a / "scan001.3d").read_bytes() != (c / "scan001.3d").read_bytes()
    assert (a / "scan001.pose").read_bytes() != (c / "scan001.pose").read_bytes()


def test_default_campus_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("SIGMASLAM_CACHE", str(tmp_path))
    path = campus.default_campus_path()
    assert path.parent == tmp_path and path.name == f"campus-{campus.CAMPUS_VERSION}-seed0"
    path.mkdir()
    (path / "metadata.json").write_text(json.dumps({"version": campus.CAMPUS_VERSION, "n_scans": 468}))
    calls = []
    monkeypatch.setattr(campus, "generate_campus", lambda *a, **k: calls.append(a))
    assert campus.ensure_default_campus() == path and calls == []  # reused, not regenerated
    (path / "metadata.json").write_text(json.dumps({"version": -1, "n_scans": 468}))
    campus.ensure_default_campus()
    assert len(calls) == 1  # stale version: regenerated


def test_synth_command(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path / "s"), "--scans", "1", "--workers", "1"]) == 0
    assert "wrote 1 scans" in capsys.readouterr().out
    assert (tmp_path / "s" / "scan000.3d").is_file() and (tmp_path / "s" / "groundtruth.txt").is_file()
    assert main(["synth", "--out", str(tmp_path / "t"), "--scans", "0"]) == 2
    assert not (tmp_path / "t").exists()
