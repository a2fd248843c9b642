"""The geometry and trajectory outputs of a run: map.ply, registered_scans.ply, groundtruth files, the
APE alignment of metrics.json (checked against evo), and the rerun recording (read back)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline_world import sequence
from sigmaslam.cli.main import main
from sigmaslam.datasets.ply_writer import write_ply_mesh
from sigmaslam.datasets.scan import Scan
from sigmaslam.datasets.trajectory import read_kitti, read_tum
from sigmaslam.errors import ParameterError, SigmaslamError
from sigmaslam.geometry import make_pose, rpy_to_matrix
from sigmaslam.pipeline import run_planar_slam, write_run
from sigmaslam.pipeline.figures import landmark_polygons
from sigmaslam.pipeline.ply import (
    RegisteredScans,
    VoxelGrid,
    id_colours,
    registered_cloud,
    voxel_downsample,
    write_map_ply,
)
from sigmaslam.pipeline.rerun_log import covariance_ellipsoid, fan_triangles

EPS = np.finfo(float).eps
EXAMPLE_LOG = Path(__file__).parents[1] / "src" / "sigmaslam" / "data" / "example2d.log"


@pytest.fixture(scope="module")
def run8():
    seq, truth = sequence(8, seed=3)
    return seq, truth, run_planar_slam(seq, "ekf", ground_truth=truth)


def fake_scans(seq, n_points=300, seed=0):
    """Scans with random points in the sensor frame, numbered like the run's planes."""
    rng = np.random.default_rng(seed)
    return [Scan(s.index, rng.uniform(-8, 8, (n_points, 3)), s.odometry_pose, timestamp=s.timestamp)
            for s in seq]


# --------------------------------------------------------------------------- the PLY writer


def test_ply_mesh_reads_back_with_plyfile(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(9, 3))
    faces = [np.array([0, 1, 2, 3]), np.array([4, 5, 6]), np.array([6, 7, 8, 0, 1])]
    ids = np.array([7, 3, 11])
    path = write_ply_mesh(tmp_path / "m.ply", {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2],
                                               "w": np.arange(9, dtype=np.float32)},
                          faces, {"id": ids, "d": np.array([0.5, -1.25, 3.0])}, comments=["test"])
    ply = plyfile.PlyData.read(str(path))
    assert ply.byte_order == "<" and not ply.text
    v = ply["vertex"].data
    assert np.array_equal(np.stack([v["x"], v["y"], v["z"]], 1), xyz)  # float64 stored exactly
    assert np.array_equal(v["w"], np.arange(9, dtype=np.float32))
    f = ply["face"].data
    by_id = {int(i): (list(idx), float(d)) for idx, i, d in zip(f["vertex_indices"], f["id"], f["d"])}
    assert by_id == {7: ([0, 1, 2, 3], 0.5), 3: ([4, 5, 6], -1.25), 11: ([6, 7, 8, 0, 1], 3.0)}
    assert [len(i) for i in f["vertex_indices"]] == [3, 4, 5]  # grouped by size, as documented


def test_ply_writer_refuses_bad_faces_and_leaves_no_partial_file(tmp_path):
    xyz = {"x": np.zeros(3), "y": np.zeros(3), "z": np.zeros(3)}
    with pytest.raises(ValueError, match="outside"):
        write_ply_mesh(tmp_path / "m.ply", xyz, [np.array([0, 1, 3])])
    with pytest.raises(ValueError, match="3 to 255"):
        write_ply_mesh(tmp_path / "m.ply", xyz, [np.array([0, 1])])
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- map.ply


def test_map_ply_faces_are_the_landmark_hulls_on_their_planes(run8, tmp_path):
    plyfile = pytest.importorskip("plyfile")
    _, _, r = run8
    ply = plyfile.PlyData.read(str(write_map_ply(tmp_path / "map.ply", r.landmarks, r.plane_map)))
    polys = landmark_polygons(r.plane_map, r.landmarks)
    v, f = ply["vertex"].data, ply["face"].data
    xyz = np.stack([v["x"], v["y"], v["z"]], 1)
    assert sorted(f["id"].tolist()) == sorted(lid for lid, p in polys.items() if len(p) >= 3)
    for idx, lid, nx, ny, nz, d, red, green, blue in zip(*(f[k] for k in (
            "vertex_indices", "id", "nx", "ny", "nz", "d", "red", "green", "blue"))):
        plane = r.landmarks[int(lid)][0]
        assert np.array_equal([nx, ny, nz, d], plane)  # the state's plane, bit for bit
        assert np.array_equal(xyz[idx], polys[int(lid)])
        scale = 1.0 + np.abs(xyz[idx]).max() + abs(d)
        assert np.abs(xyz[idx] @ plane[:3] + plane[3]).max() < 64 * EPS * scale  # on its plane
        assert np.all(v["id"][idx] == lid)
        assert np.array_equal([red, green, blue], id_colours([lid])[0])
        assert np.array_equal(np.stack([v["red"][idx], v["green"][idx], v["blue"][idx]], 1),
                              np.repeat(id_colours([lid]), len(idx), 0))


def test_id_colours_are_fixed_per_id_and_differ_between_neighbours():
    c = id_colours(np.arange(50)).astype(int)
    assert np.array_equal(c[17], id_colours([17])[0])
    assert np.all(np.abs(np.diff(c, axis=0)).sum(1) > 60)  # consecutive ids are far apart in colour
    assert c.min() >= 0 and c.max() <= 255


# --------------------------------------------------------------------------- voxels and registered scans


def brute_voxels(points, v):
    cells: dict = {}
    for p in points:
        cells.setdefault(tuple(np.floor(p / v).astype(int)), []).append(p)
    return {k: (np.mean(ps, axis=0), len(ps)) for k, ps in cells.items()}


def test_voxel_means_match_a_loop_and_scan_by_scan_equals_all_at_once():
    rng = np.random.default_rng(4)
    pts = rng.uniform(-3, 3, (4000, 3))
    means, counts = voxel_downsample(pts, 0.7)
    ref = brute_voxels(pts, 0.7)
    assert len(means) == len(ref) and counts.sum() == len(pts)
    got = {tuple(np.floor(m / 0.7).astype(int)): (m, c) for m, c in zip(means, counts)}
    assert got.keys() == ref.keys()
    for k, (m, c) in got.items():
        assert c == ref[k][1]
        assert np.abs(m - ref[k][0]).max() < 8 * c * EPS * 3.0  # sums of c terms of size ≤ 3
    grid = VoxelGrid(0.7)
    for part in np.array_split(pts, 7):
        grid.add(part)
    m2, c2 = grid.means()
    assert np.array_equal(c2, counts)
    assert np.abs(m2 - means).max() < 8 * counts.max() * EPS * 3.0


def test_voxel_size_and_range_are_checked():
    with pytest.raises(ParameterError, match="voxel_size"):
        VoxelGrid(0.0)
    with pytest.raises(ParameterError, match="increase"):
        voxel_downsample(np.array([[1e6, 0.0, 0.0]]), 0.5)


def test_registered_cloud_moves_each_scan_by_its_estimated_pose():
    seq, _ = sequence(4, seed=2)
    scans = fake_scans(seq)
    rng = np.random.default_rng(5)
    poses = np.array([make_pose(rpy_to_matrix(rng.normal(0, 0.3, 3)), rng.normal(0, 5, 3)) for _ in scans])
    means, counts = registered_cloud(scans, poses, [s.index for s in seq], 0.5)
    world = np.concatenate([s.points @ T[:3, :3].T + T[:3, 3] for s, T in zip(scans, poses)])
    ref_m, ref_c = voxel_downsample(world, 0.5)
    assert np.array_equal(counts, ref_c)
    assert np.abs(means - ref_m).max() < 8 * counts.max() * EPS * 20.0
    with pytest.raises(SigmaslamError, match="number"):
        registered_cloud(scans[1:], poses[:3], [s.index for s in seq[:3]], 0.5)
    with pytest.raises(SigmaslamError, match="cannot register"):
        registered_cloud(scans[:2], poses, [s.index for s in seq], 0.5)


def test_write_run_has_map_ply_groundtruth_kitti_and_registered_scans(run8, tmp_path):
    plyfile = pytest.importorskip("plyfile")
    seq, truth, r = run8
    scans = fake_scans(seq)
    out = write_run(r, tmp_path / "run", figures=False, registered=RegisteredScans(scans, 0.25))
    assert np.allclose(read_kitti(out / "groundtruth.kitti"), truth, atol=1e-12)
    t_gt, gt = read_tum(out / "groundtruth.tum")
    assert np.array_equal(t_gt, r.timestamps)
    cloud = plyfile.PlyData.read(str(out / "registered_scans.ply"))["vertex"].data
    assert cloud["count"].sum() == sum(len(s.points) for s in scans)
    ref_m, _ = registered_cloud(scans, r.poses, r.scans, 0.25)
    assert np.array_equal(np.stack([cloud["x"], cloud["y"], cloud["z"]], 1), ref_m.astype(np.float32))
    assert (out / "map.ply").is_file()


# --------------------------------------------------------------------------- alignment


def test_alignment_never_increases_the_ape_and_is_recorded(run8):
    from sigmaslam.pipeline.metrics import planar_metrics

    _, _, r = run8
    m = {a: planar_metrics(r, a) for a in ("none", "se3", "sim3")}
    rmse = {a: m[a]["ape"]["translation"]["rmse"] for a in m}
    # Umeyama minimizes Σ‖e‖² over a family that contains the identity, and Sim(3) ⊃ SE(3)
    assert rmse["se3"] <= rmse["none"] * (1 + 1e-12)
    assert rmse["sim3"] <= rmse["se3"] * (1 + 1e-12)
    for a in m:
        rec = m[a]["alignment"]
        assert rec["method"] == a and set(rec) >= {"estimate", "odometry"}
        R = np.array(rec["estimate"]["rotation"])
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
    assert m["none"]["alignment"]["estimate"]["scale"] == 1.0
    assert m["none"]["position_error"] == m["se3"]["position_error"]  # Figs 6-7 stay unaligned
    with pytest.raises(ParameterError, match="alignment"):
        planar_metrics(r, "sim2")


def evo_ape(folder: Path, align: str) -> dict:
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(folder / "groundtruth.tum"))
    est = file_interface.read_tum_trajectory_file(str(folder / "trajectory.tum"))
    ref, est = sync.associate_trajectories(ref, est)
    if align != "none":
        est.align(ref, correct_scale=align == "sim3")
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return ape.get_all_statistics()


def assert_agrees_with_evo(ours: dict, theirs: dict, scale: float) -> None:
    for key in ("rmse", "mean", "max"):
        assert abs(ours[key] - theirs[key]) <= 1e3 * EPS * scale, (key, ours[key], theirs[key])


@pytest.mark.parametrize("align", ["none", "se3", "sim3"])
def test_evo_ape_on_the_run_folder_agrees_with_metrics_json(run8, tmp_path, align):
    pytest.importorskip("evo")
    from sigmaslam.pipeline.metrics import planar_metrics

    _, _, r = run8
    r.metrics = planar_metrics(r, align)
    out = write_run(r, tmp_path / "run", figures=False)
    m = json.loads((out / "metrics.json").read_text())
    assert m["alignment"]["method"] == align
    extent = 1.0 + np.abs(r.ground_truth[:, :3, 3]).max()
    assert_agrees_with_evo(m["ape"]["translation"], evo_ape(out, align), extent)


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_slam2d_writes_groundtruth_and_evo_agrees_with_its_metrics(tmp_path, align):
    pytest.importorskip("evo")
    out = tmp_path / "s2d"
    assert main(["slam2d", str(EXAMPLE_LOG), "--filter", "ekf", "--out", str(out), "--no-figures",
                 "--align", align]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["alignment"]["method"] == align and m["ate_rmse"] == m["ape"]["translation"]["rmse"]
    t, gt = read_tum(out / "groundtruth.tum")
    assert len(t) == m["n_truth"] and np.all(gt[:, 2, 3] == 0.0)
    assert_agrees_with_evo(m["ape"]["translation"], evo_ape(out, align), 1.0 + np.abs(gt[:, :3, 3]).max())
    assert 'align = "' + align + '"' in (out / "config.toml").read_text()


# --------------------------------------------------------------------------- rerun


def rrd_entities(path: Path) -> set[str]:
    """Entity paths of a recording, with whichever reader the installed rerun-sdk has."""
    import rerun as rr

    try:
        from rerun.chunk import RrdReader
    except ImportError:  # older rerun-sdk: the dataframe API
        recording = rr.dataframe.load_recording(str(path))
        return {c.entity_path.strip("/") for c in recording.schema().component_columns()}
    return {c.entity_path.strip("/") for c in RrdReader(str(path)).stream()}


def test_rerun_recording_of_a_short_run_reads_back(tmp_path):
    pytest.importorskip("rerun")
    from sigmaslam.pipeline.rerun_log import RerunLogger

    seq, truth = sequence(5, seed=3)
    path = tmp_path / "run.rrd"
    with RerunLogger(fake_scans(seq), save=path, ground_truth=truth, voxel_size=0.5) as log:
        run_planar_slam(seq, "ckf", ground_truth=truth, observer=log)
    assert {"world/ckf/vehicle", "world/ckf/vehicle/scan", "world/ckf/covariance", "world/ckf/trajectory",
            "world/ckf/planes", "world/odometry", "world/truth"} <= rrd_entities(path)
    assert [p.name for p in tmp_path.iterdir()] == ["run.rrd"]  # the temporary file was renamed


def test_a_failed_run_leaves_an_earlier_recording_as_it_was(tmp_path):
    pytest.importorskip("rerun")
    from sigmaslam.pipeline.rerun_log import RerunLogger

    seq, _ = sequence(3, seed=3)
    path = tmp_path / "run.rrd"
    path.write_bytes(b"earlier")

    def failing(item, rec, slam):
        log(item, rec, slam)
        raise RuntimeError("stop")

    with pytest.raises(RuntimeError), RerunLogger(save=path) as log:
        run_planar_slam(seq, "ekf", observer=failing)
    assert path.read_bytes() == b"earlier" and [p.name for p in tmp_path.iterdir()] == ["run.rrd"]


def test_ellipsoid_and_fan_triangles():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 3))
    P = A @ A.T
    half, q = covariance_ellipsoid(P, 2.0)
    from sigmaslam.geometry import quaternion_to_matrix

    V = quaternion_to_matrix(q)
    assert np.allclose(V @ np.diag((half / 2.0) ** 2) @ V.T, P, atol=1e-12 * np.abs(P).max())
    tri = fan_triangles([3, 5, 4])
    assert tri.tolist() == [[0, 1, 2], [3, 4, 5], [3, 5, 6], [3, 6, 7], [8, 9, 10], [8, 10, 11]]


# --------------------------------------------------------------------------- CLI


def test_cli_bad_output_options_are_one_line_errors(tmp_path, capsys):
    seq_dir = tmp_path / "nothing"
    seq_dir.mkdir()
    assert main(["run", str(seq_dir), "--out", str(tmp_path / "o"), "--voxel-size", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "voxel_size" in err[0]
    assert main(["run", str(seq_dir), "--out", str(tmp_path / "o"), "--align", "sim2"]) == 2


@pytest.mark.slow
def test_cli_run_writes_registered_scans_aligned_metrics_and_a_recording(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    pytest.importorskip("rerun")
    from sigmaslam.datasets.campus import generate_campus

    campus = generate_campus(tmp_path / "campus", n_scans=3, seed=7)
    out, rrd = tmp_path / "run", tmp_path / "run.rrd"
    assert main(["run", str(campus), "--filter", "ekf", "--out", str(out), "--workers", "0", "--no-figures",
                 "--registered-scans", "--param", "outputs.voxel_size=0.5", "--param", "evaluation.align=se3",
                 "--rerun-save", str(rrd)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["alignment"]["method"] == "se3"
    cloud = plyfile.PlyData.read(str(out / "registered_scans.ply"))
    assert "voxel_size 0.5 m" in "\n".join(cloud.comments) and cloud["vertex"].count > 100
    assert plyfile.PlyData.read(str(out / "map.ply"))["face"].count >= 3
    assert (out / "groundtruth.kitti").is_file()
    assert {"world/ekf/vehicle/scan", "world/ekf/planes", "world/truth"} <= rrd_entities(rrd)
    assert main(["run", str(campus), "--out", str(out), "--rerun-save", str(tmp_path / "no" / "x.rrd")]) == 2
    assert (out / "metrics.json").is_file()  # the earlier result is kept


def test_an_empty_map_is_a_mesh_with_no_faces(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    from sigmaslam.slam.plane_map import PlaneMap

    ply = plyfile.PlyData.read(str(write_map_ply(tmp_path / "map.ply", {}, PlaneMap())))
    assert ply["vertex"].count == 0 and ply["face"].count == 0
    assert [p.name for p in ply["face"].properties][:2] == ["vertex_indices", "id"]
