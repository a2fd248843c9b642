"""Scan times from file names (PCL grabber ISO times, ROS sec.nsec, epoch integers, scan numbers),
the scans ordered by them, carried into Scan.timestamp and used to match TUM poses by time."""

from __future__ import annotations

import calendar

import numpy as np
import pytest

from sigmaslam.datasets.pointfiles import write_pcd
from sigmaslam.datasets.pointfolder import PointFolderDataset
from sigmaslam.datasets.stamps import name_time, order_by_name_time
from sigmaslam.datasets.trajectory import read_tum, write_kitti, write_tum
from sigmaslam.errors import InputError, ParameterError
from sigmaslam.geometry import make_pose, rot_z

P = np.random.default_rng(3).uniform(-5, 5, (20, 3))
T0 = calendar.timegm((2012, 12, 14, 14, 22, 55))  # 2012-12-14 14:22:55 UTC


def _folder(tmp_path, names):
    for name in names:
        write_pcd(tmp_path / name, P)
    return tmp_path


@pytest.mark.parametrize("stem, kind, seconds", [
    ("frame_20121214T142255.814212", "iso", T0 + 0.814212),
    ("frame_20121214T142255", "iso", T0),
    ("1561043765.100000000", "seconds", 1561043765.1),
    ("cloud_12.25", "seconds", 12.25),
    ("1561043765_5000", "sec_nanosec", 1561043765 + 5e-6),
    ("1561043765100000000", "epoch", 1561043765.1),
    ("1561043765100000", "epoch", 1561043765.1),
    ("1561043765100", "epoch", 1561043765.1),
    ("000123", "number", 123.0),
    ("cloud_7", "number", 7.0),
    ("frame_20121399T142255", "number", 142255.0),  # month 13 is no date: its last number
    ("scan", "name", None),
])
def test_name_time(stem, kind, seconds):
    got_kind, got = name_time(stem)
    assert got_kind == kind
    if seconds is None:
        assert got is None
    else:  # the float nearest the decimal value, up to one rounding of the sum (2 ulp)
        assert abs(got - seconds) <= 2 * np.spacing(seconds)


def test_grabber_frames_are_ordered_by_time_not_by_their_fraction(tmp_path):
    names = ["frame_20121214T142255.900000.pcd", "frame_20121214T142256.100000.pcd",
             "frame_20121214T142256.500000.pcd", "frame_20121214T142255.950000.pcd"]
    ds = PointFolderDataset(_folder(tmp_path, names))
    assert ds.naming == "iso" and ds.numbers == [0, 1, 2, 3]
    assert [s.source.rsplit("/", 1)[1] for s in ds] == [names[0], names[3], names[1], names[2]]
    expected = T0 + np.array([0.9, 0.95, 1.1, 1.5])
    np.testing.assert_allclose(ds.timestamps, expected, rtol=0, atol=4 * np.spacing(T0))
    assert [s.timestamp for s in ds] == list(ds.timestamps)


def test_ros_sec_nsec_names_are_times_not_duplicate_scan_numbers(tmp_path):
    names = ["1561043765.100000000.pcd", "1561043766.000000000.pcd", "1561043765.200000000.pcd"]
    ds = PointFolderDataset(_folder(tmp_path, names))
    assert ds.naming == "seconds"
    np.testing.assert_array_equal(ds.timestamps, [1561043765.1, 1561043765.2, 1561043766.0])
    # ROS 2 writes the nanoseconds unpadded: 5000 ns comes before 0.1 s
    two = tmp_path / "ros2"
    two.mkdir()
    ds2 = PointFolderDataset(_folder(two, ["1561043765_100000000.pcd", "1561043765_5000.pcd"]))
    assert ds2.naming == "sec_nanosec"
    assert [s.source.rsplit("/", 1)[1] for s in ds2] == ["1561043765_5000.pcd", "1561043765_100000000.pcd"]


def test_scan_numbers_stay_numbers(tmp_path):
    ds = PointFolderDataset(_folder(tmp_path, ["000012.pcd", "000003.pcd", "000007.pcd"]))
    assert ds.naming == "number" and ds.numbers == [3, 7, 12]
    np.testing.assert_array_equal(ds.timestamps, [3.0, 7.0, 12.0])
    # integers some of which look like epochs are still all scan numbers
    assert order_by_name_time(["a/1.pcd", "a/100000000000.pcd"])[0] == "number"
    # mixed kinds: name order
    kind, files = order_by_name_time(["a/b.pcd", "a/frame_20121214T142255.pcd"])
    assert kind == "name" and [f.number for f in files] == [0, 1]


def test_duplicate_times_name_both_files(tmp_path):
    _folder(tmp_path, ["1561043765.1.pcd", "1561043765.100.pcd"])
    with pytest.raises(InputError, match=r"time 1561043765\.1 .*also used by 1561043765\.1\.pcd"):
        PointFolderDataset(tmp_path)


def test_tum_poses_are_matched_by_time(tmp_path):
    names = [f"{1561043765 + k // 10}.{k % 10}00000000.pcd" for k in range(4)]
    _folder(tmp_path, names)
    times = 1561043765 + np.arange(4) / 10
    truth = np.stack([make_pose(rot_z(0.1 * k), [k, 0, 0]) for k in range(8)])
    gt_times = 1561043764.85 + np.arange(8) / 20 + 0.003  # 20 Hz, 3 ms off the scans' times
    write_tum(tmp_path / "groundtruth.txt", truth, gt_times)
    # rows 3, 5, 7 are 3 ms from scans 0, 1, 2; scan 3 (at .3) is 97 ms past the last row
    ds = PointFolderDataset(tmp_path)
    np.testing.assert_array_equal(ds.timestamps, times)
    with pytest.raises(InputError, match=r"no pose within 0\.02 s of the scan at time 1561043765\.3"):
        _ = ds.ground_truth
    # 10 Hz: rows 2-5 are 3 ms after scans 0-3
    write_tum(tmp_path / "groundtruth.txt", truth, 1561043765 + (np.arange(8) - 2) / 10 + 0.003)
    ds = PointFolderDataset(tmp_path)
    np.testing.assert_array_equal(ds.ground_truth, read_tum(tmp_path / "groundtruth.txt")[1][[2, 3, 4, 5]])
    tight = PointFolderDataset(tmp_path, tolerance=0.001)
    with pytest.raises(InputError, match=r"no pose within 0\.001 s"):
        _ = tight.ground_truth
    # a KITTI file has no times: one row per scan, in order
    write_kitti(tmp_path / "poses.txt", truth[:4])
    np.testing.assert_array_equal(PointFolderDataset(tmp_path).odometry_poses, truth[:4])
    with pytest.raises(ParameterError, match="tolerance"):
        PointFolderDataset(tmp_path, tolerance=-1)
