"""The KITTI odometry layout: .bin scans, calib.txt's Tr, times.txt, camera-0 poses as Velodyne truth."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.datasets.kitti import KittiDataset, read_calib
from sigmaslam.datasets.registry import detect_format, open_dataset
from sigmaslam.datasets.trajectory import write_kitti
from sigmaslam.errors import InputError
from sigmaslam.geometry import make_pose

RNG = np.random.default_rng(21)
# Velodyne -> camera 0 as in KITTI: camera z forward = Velodyne x, camera x right = -y, camera y down = -z,
# with the Velodyne 0.27 m behind, 0.08 m above the camera (in camera coordinates, the lever arm c)
R_TR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
LEVER = np.array([0.0, -0.08, -0.27])
TR = np.hstack([R_TR, LEVER[:, None]])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _sequence(tmp_path, n=4, layout="dataset", with_times=True, with_poses=True):
    """A KITTI sequence of n scans; the camera turns by 0.1 rad per scan about its y axis (down)
    while moving 1 m forward along its z axis per scan, then turning."""
    seq = tmp_path / "dataset" / "sequences" / "07"
    (seq / "velodyne").mkdir(parents=True)
    scans = []
    for k in range(n):
        pts = RNG.uniform(-30, 30, (50 + k, 4)).astype("<f4")
        pts.tofile(seq / "velodyne" / f"{k:06d}.bin")
        scans.append(pts)
    (seq / "calib.txt").write_text("P0: " + " ".join(["7.0"] + ["0"] * 11) + "\n"
                                   "Tr: " + " ".join(repr(float(v)) for v in TR.ravel()) + "\n")
    if with_times:
        (seq / "times.txt").write_text("".join(f"{0.1036 * k:e}\n" for k in range(n)))
    cam = np.stack([make_pose(_rot_y(0.1 * k), [0.0, 0.0, float(k)]) for k in range(n)])
    if with_poses:
        (tmp_path / "dataset" / "poses").mkdir()
        write_kitti(tmp_path / "dataset" / "poses" / "07.txt", cam)
    return seq, scans, cam


def test_scans_times_and_detection(tmp_path):
    seq, scans, _ = _sequence(tmp_path)
    assert detect_format(seq) == "kitti" and detect_format(seq / "velodyne") == "kitti"
    ds = open_dataset(seq, organize=False)  # the points as the files hold them (random: no lidar grid)
    assert isinstance(ds, KittiDataset) and len(ds) == 4 and ds.name == "07" and ds.numbers == [0, 1, 2, 3]
    np.testing.assert_array_equal(ds.timestamps, [float(f"{0.1036 * k:e}") for k in range(4)])
    for k, scan in enumerate(ds):
        np.testing.assert_array_equal(scan.points, scans[k][:, :3].astype(float))
        np.testing.assert_array_equal(scan.extra["intensity"], scans[k][:, 3].astype(float))
        assert scan.timestamp == ds.timestamps[k] and scan.index == k
    np.testing.assert_array_equal(ds.odometry_poses, np.broadcast_to(np.eye(4), (4, 4, 4)))
    again = KittiDataset(seq / "velodyne")  # the .bin folder itself finds its calib, times, poses
    np.testing.assert_array_equal(again.timestamps, ds.timestamps)
    np.testing.assert_array_equal(again.ground_truth, ds.ground_truth)


def test_camera_poses_become_velodyne_poses(tmp_path):
    """Checked against the geometry, not the formula: the camera moves along its z (the Velodyne's x)
    and turns about its y (down: the Velodyne's −z), so the Velodyne yaws by −0.1 rad per scan and
    its origin, the lever arm c in camera coordinates, moves to T_cam · c."""
    seq, _, cam = _sequence(tmp_path)
    truth = KittiDataset(seq).ground_truth
    for k in range(4):
        a = -0.1 * k  # yaw of the Velodyne about its z
        expected_R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        origin_cam0 = cam[k, :3, :3] @ LEVER + cam[k, :3, 3]  # the Velodyne's origin, camera-0 frame
        origin_velo0 = R_TR.T @ (origin_cam0 - LEVER)  # ... in the Velodyne-0 frame
        np.testing.assert_allclose(truth[k, :3, :3], expected_R, atol=1e-14)
        np.testing.assert_allclose(truth[k, :3, 3], origin_velo0, atol=1e-13)
        assert truth[k, 3].tolist() == [0, 0, 0, 1]
    np.testing.assert_allclose(truth[0], np.eye(4), atol=1e-15)


def test_a_part_of_the_sequence_takes_its_rows(tmp_path):
    seq, _, cam = _sequence(tmp_path, n=5)
    for k in (0, 1, 4):
        (seq / "velodyne" / f"{k:06d}.bin").unlink()
    ds = KittiDataset(seq)
    assert ds.numbers == [2, 3]
    np.testing.assert_array_equal(ds.timestamps, [float(f"{0.1036 * k:e}") for k in (2, 3)])
    assert ds.ground_truth.shape == (2, 4, 4)  # rows 2 and 3 of the five
    T = np.eye(4)
    T[:3] = TR
    np.testing.assert_allclose(ds.ground_truth, np.linalg.inv(T) @ cam[[2, 3]] @ T, atol=1e-14)


def test_bad_kitti_input(tmp_path):
    seq, _, _ = _sequence(tmp_path, n=3)
    (seq / "velodyne" / "000001.bin").write_bytes(b"\0" * 20)
    with pytest.raises(InputError, match="not a whole number of points"):
        KittiDataset(seq)[1]
    (seq / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(InputError, match="2 times for 3 scans"):
        KittiDataset(seq)
    (seq / "times.txt").unlink()
    (seq / "calib.txt").write_text("calib_time: 09-Jan-2012 13:57:47\nTr: 1 2 3\n")
    with pytest.raises(InputError, match="12 numbers") as err:
        KittiDataset(seq)
    assert err.value.line == 2
    (seq / "calib.txt").write_text("P0: " + " ".join(["1"] * 12) + "\n")
    with pytest.raises(InputError, match=r"need calib\.txt's Tr"):
        KittiDataset(seq)
    (seq / "calib.txt").write_text("Tr: 2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(InputError, match="determinant 2"):
        KittiDataset(seq)
    assert set(read_calib(seq / "calib.txt")) == {"Tr"}
    with pytest.raises(InputError, match="no KITTI scans"):
        KittiDataset(tmp_path / "dataset" / "poses")
