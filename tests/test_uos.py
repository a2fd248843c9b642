"""The 3DTK uos reader/writer: units, handedness, Euler convention, errors, streaming, real scans."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from shared_data import shared_root
from sigmaslam.datasets.grid import detect_grid
from sigmaslam.datasets.uos import (
    UosDataset,
    read_frames,
    read_points,
    read_pose,
    write_frames,
    write_points,
    write_pose,
)
from sigmaslam.errors import InputError, ParameterError
from sigmaslam.geometry import make_pose, rot_z, rpy_to_matrix

REAL = shared_root() / "data" / "3dtk-indoor"


def test_known_point_converts_to_metres_right_handed(tmp_path):
    # 3DTK: x right, y up, z forward (cm). 300 cm forward, 100 cm right, 200 cm up
    # is sigmaslam's (x forward, y left, z up) = (3, -1, 2) m.
    f = tmp_path / "scan000.3d"
    f.write_text("100 200 300\n")
    pts = read_points(f, min_range=0.0, grid_shape=None).points
    assert pts.tolist() == [[3.0, -1.0, 2.0]]


def test_known_pose_converts_translation_and_rotation(tmp_path):
    # θy = +90° about 3DTK's up axis turns forward (+z) toward the right (+x): a yaw of -90°.
    f = tmp_path / "scan000.pose"
    f.write_text("100 0 200\n0 90 0\n")
    T = read_pose(f)
    assert T[:3, 3].tolist() == [2.0, -1.0, 0.0]
    np.testing.assert_allclose(T[:3, :3], rot_z(-np.pi / 2), atol=1e-15)
    np.testing.assert_allclose(T[:3, :3] @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0], atol=1e-15)


def test_euler_order_is_rx_ry_rz(tmp_path):
    # two rotations that do not commute: the file means R = Rx(θx) · Ry(θy) · Rz(θz) in the LH frame
    f = tmp_path / "scan000.pose"
    f.write_text("0 0 0\n30 40 0\n")
    T = read_pose(f)
    C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    a, b = np.deg2rad(30), np.deg2rad(40)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    np.testing.assert_allclose(T[:3, :3], C @ Rx @ Ry @ C.T, atol=1e-15)
    assert not np.allclose(T[:3, :3], C @ Ry @ Rx @ C.T, atol=1e-3)


def test_points_and_pose_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    p = rng.uniform(-20, 20, (500, 3))
    write_points(tmp_path / "scan000.3d", p)
    back = read_points(tmp_path / "scan000.3d", min_range=0.0, max_range=1e9, grid_shape=None).points
    np.testing.assert_allclose(back, p, rtol=0, atol=1e-13)
    T = make_pose(rpy_to_matrix([0.1, -0.2, 2.5]), [12.3, -4.5, 0.7])
    write_pose(tmp_path / "scan000.pose", T)
    np.testing.assert_allclose(read_pose(tmp_path / "scan000.pose"), T, atol=1e-13)


def test_fast_writer_keeps_a_tenth_of_a_millimetre(tmp_path):
    rng = np.random.default_rng(2)
    p = rng.uniform(-30, 30, (2000, 3))
    write_points(tmp_path / "scan000.3d", p, decimals=1)
    back = read_points(tmp_path / "scan000.3d", min_range=0.0, max_range=100.0, grid_shape=None).points
    assert np.abs(back - p).max() <= 0.5e-3 + 1e-12  # 0.05 cm rounding


def test_frames_round_trip_and_column_major(tmp_path):
    T = np.stack([make_pose(rpy_to_matrix([0.0, 0.0, 0.3 * k]), [k, 2.0 * k, 0.5]) for k in range(3)])
    write_frames(tmp_path / "scan000.frames", T, [1, 2, 3])
    poses, tags = read_frames(tmp_path / "scan000.frames")
    np.testing.assert_allclose(poses, T, atol=1e-13)
    assert tags.tolist() == [1, 2, 3]
    # translation sits at indices 12..14 of a column-major 4x4: a pure 100 cm shift along 3DTK's z
    (tmp_path / "a.frames").write_text("1 0 0 0 0 1 0 0 0 0 1 0 0 0 100 1 2\n")
    np.testing.assert_allclose(read_frames(tmp_path / "a.frames")[0][0][:3, 3], [1.0, 0.0, 0.0])


@pytest.mark.parametrize("content, line", [("1 2 3\n4 5\n", 2), ("1 2 3\n\n4 5 x\n", 3),
                                           ("# header\n1 2 3\n4 5 6 7 8\n", 3), ("1 2 3\nnan 1 2\n", 2)])
def test_bad_line_names_file_and_line(tmp_path, content, line):
    f = tmp_path / "scan007.3d"
    f.write_text(content)
    with pytest.raises(InputError) as err:
        read_points(f)
    assert err.value.line == line
    assert str(err.value).startswith(f"{f}:{line}: ")


def test_header_and_comment_lines_are_skipped(tmp_path):
    f = tmp_path / "scan000.3d"
    f.write_text("W 10 H 20\n# a comment\n100 0 0\n# another\n200 0 0   # trailing\n")
    pts = read_points(f, min_range=0.0, grid_shape=None).points
    assert pts.tolist() == [[0.0, -1.0, 0.0], [0.0, -2.0, 0.0]]


def test_bad_pose_file(tmp_path):
    (tmp_path / "scan000.pose").write_text("1 2 3\n")
    with pytest.raises(InputError, match="2 lines"):
        read_pose(tmp_path / "scan000.pose")


def test_range_limits_drop_no_return_and_robot(tmp_path):
    f = tmp_path / "scan000.3d"
    f.write_text("3276.7 0 0\n30 0 0\n0 0 500\n0 0 3100\n")
    pts = read_points(f, grid_shape=None).points  # defaults: 0.5 m .. 32.7 m
    assert pts.tolist() == [[5.0, 0.0, 0.0], [31.0, 0.0, 0.0]]
    assert len(read_points(f, min_range=0.2, max_range=40.0, grid_shape=None).points) == 4
    with pytest.raises(ParameterError):
        read_points(f, min_range=5.0, max_range=1.0)


def _organized(rows: int, cols: int) -> np.ndarray:
    """A pitching-scanner grid: each row sweeps azimuth -90..90 deg at one pitch."""
    az = np.deg2rad(np.linspace(-90, 90, cols))
    el = np.deg2rad(np.linspace(-40, 60, rows))
    d = np.stack([np.cos(el)[:, None] * np.cos(az), np.cos(el)[:, None] * np.sin(az),
                  np.broadcast_to(np.sin(el)[:, None], (rows, cols))], axis=-1).reshape(-1, 3)
    r = np.random.default_rng(0).uniform(1.0, 10.0, rows * cols)
    return d * r[:, None]


def test_grid_detection():
    p = _organized(40, 90)
    assert detect_grid(p) == (40, 90)
    assert detect_grid(np.random.default_rng(3).permutation(p)) is None
    assert detect_grid(p[:-7]) is None  # not a whole number of sweeps


def test_grid_kept_with_valid_mask(tmp_path):
    p = _organized(20, 30)
    p[5] *= 1000.0  # beyond max range ("no return")
    write_points(tmp_path / "scan000.3d", p)
    out = read_points(tmp_path / "scan000.3d", min_range=0.0, max_range=50.0)
    assert out.grid_shape == (20, 30)
    assert out.valid.shape == (600,) and out.valid.sum() == 599 and not out.valid[5]
    np.testing.assert_allclose(out.points, np.delete(p, 5, axis=0), atol=1e-12)
    with pytest.raises(InputError, match="grid"):
        read_points(tmp_path / "scan000.3d", grid_shape=(7, 7))


def _folder(tmp_path: Path, numbers: list[int]) -> Path:
    for n in numbers:
        write_points(tmp_path / f"scan{n:03d}.3d", [[1.0 + n, 0.0, 0.0], [0.0, 2.0, 0.0]])
        write_pose(tmp_path / f"scan{n:03d}.pose", make_pose(np.eye(3), [n, 0.0, 0.0]))
    return tmp_path


def test_dataset_streams_scans_sorted_by_number_with_gaps(tmp_path):
    ds = UosDataset(_folder(tmp_path, [10, 0, 2]))
    assert len(ds) == 3 and ds.numbers == [0, 2, 10]
    assert ds.name == tmp_path.name
    it = iter(ds)
    assert isinstance(it, Iterator)
    first = next(it)
    assert first.index == 0 and first.points.shape == (2, 3)
    assert ds[1].index == 2 and ds[-1].index == 10
    np.testing.assert_allclose(ds[2].points[0], [11.0, 0.0, 0.0])
    np.testing.assert_allclose(ds.odometry_poses[:, 0, 3], [0.0, 2.0, 10.0])
    assert ds.ground_truth is None
    with pytest.raises(IndexError):
        ds[3]


def test_dataset_ground_truth_by_timestamp(tmp_path):
    from sigmaslam.datasets.trajectory import write_tum

    ds_path = _folder(tmp_path, [0, 2, 3])
    T = np.stack([make_pose(np.eye(3), [0.0, float(k), 0.0]) for k in range(5)])
    write_tum(ds_path / "groundtruth.txt", T, np.arange(5.0))
    gt = UosDataset(ds_path).ground_truth
    np.testing.assert_allclose(gt[:, 1, 3], [0.0, 2.0, 3.0])


def test_missing_pose_is_a_clear_error(tmp_path):
    _folder(tmp_path, [0, 1])
    (tmp_path / "scan001.pose").unlink()
    with pytest.raises(InputError, match=r"missing pose file for scan001\.3d") as err:
        UosDataset(tmp_path)
    assert err.value.path.endswith("scan001.pose")


def test_empty_folder_is_an_error(tmp_path):
    with pytest.raises(InputError, match=r"no scanNNN\.3d"):
        UosDataset(tmp_path)


def test_metadata_declares_grid_and_limits(tmp_path):
    p = _organized(4, 10)
    write_points(tmp_path / "scan000.3d", p)
    write_pose(tmp_path / "scan000.pose", np.eye(4))
    (tmp_path / "metadata.json").write_text('{"grid_shape": [4, 10], "min_range": 0.0, "name": "tiny"}')
    ds = UosDataset(tmp_path)
    s = ds[0]
    assert ds.name == "tiny" and s.grid_shape == (4, 10) and s.valid.all()


@pytest.mark.realdata
@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/3dtk-indoor not available")
def test_real_3dtk_scans_load_with_expected_counts():
    ds = UosDataset(REAL)
    assert len(ds) == 3
    counts = []
    for scan in ds:
        assert scan.grid_shape == (226, 360)
        assert scan.valid.shape == (81360,) and scan.valid.sum() == len(scan.points)
        r = np.linalg.norm(scan.points, axis=1)
        assert r.min() >= 0.5 and r.max() <= 32.7
        counts.append(len(scan.points))
    # 81,360 raw points; ~1.4k "no return" (3276.7 cm) and ~2.3k within 50 cm (the robot) dropped
    assert counts == [77568, 77730, 77549]
    # the robot drove about 1.6 m then 1.8 m forward (+x in sigmaslam's frame)
    x = ds.odometry_poses[:, 0, 3]
    assert 1.4 < x[1] < 1.8 and 3.2 < x[2] < 3.6


def test_frames_file_gives_the_final_pose(tmp_path):
    _folder(tmp_path, [0, 1])
    final = make_pose(rot_z(0.25), [3.0, 4.0, 0.5])
    write_frames(tmp_path / "scan001.frames", np.stack([np.eye(4), final]))
    ds = UosDataset(tmp_path)
    assert "final_pose" not in ds[0].extra
    np.testing.assert_allclose(ds[1].extra["final_pose"], final, atol=1e-12)


def test_single_scan_file_is_a_dataset(tmp_path):
    _folder(tmp_path, [4, 7])
    ds = UosDataset(tmp_path / "scan007.3d", min_range=0.0)
    assert len(ds) == 1 and ds.numbers == [7]
    np.testing.assert_allclose(ds[0].odometry_pose[:3, 3], [7.0, 0.0, 0.0])
