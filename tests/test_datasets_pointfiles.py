"""Generic point files (npy, ply, pcd, xyz), the point-folder dataset and the loader registry."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from sigmaslam.datasets.pointfiles import read_point_file, write_pcd, write_ply, write_xyz
from sigmaslam.datasets.pointfolder import PointFolderDataset
from sigmaslam.datasets.registry import available_loaders, detect_format, open_dataset, register_loader
from sigmaslam.datasets.trajectory import write_kitti, write_tum
from sigmaslam.datasets.uos import UosDataset, write_points, write_pose
from sigmaslam.errors import InputError, ParameterError
from sigmaslam.geometry import make_pose, rot_z

P = np.random.default_rng(5).uniform(-10, 10, (300, 3))


@pytest.mark.parametrize("name, write", [
    ("a.npy", lambda f: np.save(f, P)),
    ("a.xyz", lambda f: write_xyz(f, P)),
    ("a.ply", lambda f: write_ply(f, P, binary=True)),
    ("b.ply", lambda f: write_ply(f, P, binary=False)),
    ("a.pcd", lambda f: write_pcd(f, P, binary=True)),
    ("b.pcd", lambda f: write_pcd(f, P, binary=False)),
])
def test_round_trip(tmp_path, name, write):
    write(tmp_path / name)
    out = read_point_file(tmp_path / name)
    np.testing.assert_array_equal(out.points, P)
    assert out.grid_shape is None


def test_ply_float32_with_intensity_and_faces(tmp_path):
    header = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
              b"property float z\nproperty uchar intensity\nelement face 1\n"
              b"property list uchar int vertex_indices\nend_header\n")
    body = b"".join(struct.pack("<fffB", *v) for v in [(1, 2, 3, 10), (4, 5, 6, 20), (7, 8, 9, 30)])
    face = struct.pack("<Biii", 3, 0, 1, 2)
    (tmp_path / "m.ply").write_bytes(header + body + face)
    out = read_point_file(tmp_path / "m.ply")
    np.testing.assert_array_equal(out.points, [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_array_equal(out.reflectance, [10, 20, 30])


def test_organized_pcd_and_npy_keep_the_grid(tmp_path):
    grid = P[:60].reshape(6, 10, 3).copy()
    grid[2, 3] = np.nan  # no return
    write_pcd(tmp_path / "o.pcd", grid.reshape(-1, 3), binary=True, grid_shape=(6, 10))
    np.save(tmp_path / "o.npy", grid)
    for name in ("o.pcd", "o.npy"):
        out = read_point_file(tmp_path / name)
        assert out.grid_shape == (6, 10) and out.valid.sum() == 59 and not out.valid[23]
        np.testing.assert_array_equal(out.points, np.delete(grid.reshape(-1, 3), 23, axis=0))


def test_bad_point_files(tmp_path):
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputError):
        read_point_file(tmp_path / "obj.npy")  # never unpickled
    (tmp_path / "c.pcd").write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                    "WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary_compressed\n")
    with pytest.raises(InputError, match="binary_compressed"):
        read_point_file(tmp_path / "c.pcd")
    (tmp_path / "d.pcd").write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                    "WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n4 5\n")
    with pytest.raises(InputError) as err:
        read_point_file(tmp_path / "d.pcd")
    assert err.value.line == 11  # 9 header lines, then "1 2 3", then "4 5"
    (tmp_path / "e.ply").write_text("not a ply\n")
    with pytest.raises(InputError, match="not a PLY"):
        read_point_file(tmp_path / "e.ply")


@pytest.mark.parametrize("dtype", [np.complex128, np.bool_, "U3"])
def test_npy_of_complex_boolean_or_text_values_is_refused(tmp_path, dtype):
    np.save(tmp_path / "c.npy", np.ones((10, 3), dtype=dtype))
    with pytest.raises(InputError, match="real numeric array"):
        read_point_file(tmp_path / "c.npy")
    rec = np.zeros(10, dtype=[("x", np.complex64), ("y", float), ("z", float)])
    np.save(tmp_path / "s.npy", rec)
    with pytest.raises(InputError, match="plain real numbers"):
        read_point_file(tmp_path / "s.npy")


def test_point_folder_with_poses(tmp_path):
    for k, n in enumerate([5, 1, 12]):
        np.save(tmp_path / f"cloud_{n}.npy", P + k)
    T = np.stack([make_pose(rot_z(0.1 * k), [k, 0.0, 0.0]) for k in range(3)])
    write_kitti(tmp_path / "poses.txt", T)
    write_tum(tmp_path / "groundtruth.txt", T[::-1], [1.0, 5.0, 12.0])
    ds = PointFolderDataset(tmp_path, max_range=12.0)
    assert ds.numbers == [1, 5, 12] and len(ds) == 3
    np.testing.assert_array_equal(ds.odometry_poses, T)
    np.testing.assert_allclose(ds.ground_truth, T[::-1], atol=1e-12)
    scan = ds[0]
    assert scan.index == 1 and (np.linalg.norm(scan.points, axis=1) <= 12.0).all()
    np.testing.assert_array_equal(scan.odometry_pose, T[0])


def test_point_folder_without_poses_uses_identity(tmp_path):
    write_xyz(tmp_path / "only.xyz", P)
    ds = PointFolderDataset(tmp_path)
    np.testing.assert_array_equal(ds[0].odometry_pose, np.eye(4))
    assert ds.ground_truth is None


def test_registry_detects_and_accepts_new_loaders(tmp_path):
    uos = tmp_path / "uos"
    uos.mkdir()
    write_points(uos / "scan000.3d", P)
    write_pose(uos / "scan000.pose", np.eye(4))
    pts = tmp_path / "pts"
    pts.mkdir()
    write_ply(pts / "000.ply", P)
    assert detect_format(uos) == "uos" and detect_format(uos / "scan000.3d") == "uos"
    assert detect_format(pts) == "points" and detect_format(pts / "000.ply") == "points"
    assert isinstance(open_dataset(uos), UosDataset)
    assert isinstance(open_dataset(pts, min_range=1.0), PointFolderDataset)
    assert open_dataset(uos / "scan000.3d", min_range=0.0, max_range=100.0)[0].points.shape == (300, 3)
    with pytest.raises(ParameterError, match="unknown dataset format"):
        open_dataset(uos, format="nope")
    with pytest.raises(InputError, match="no such"):
        open_dataset(tmp_path / "missing")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="cannot tell"):
        open_dataset(empty)

    opened = []
    register_loader("mine", lambda path, **kw: opened.append(path) or ["scan"],
                    detect=lambda p: (p / "mine.yaml").exists(), description="test format")
    try:
        (pts / "mine.yaml").write_text("x: 1\n")
        assert detect_format(pts) == "mine"  # registered later: tried before the built-ins
        assert open_dataset(pts) == ["scan"] and opened == [pts]
        assert available_loaders()["mine"] == "test format"
    finally:
        from sigmaslam.datasets import registry

        registry._LOADERS.pop("mine")
