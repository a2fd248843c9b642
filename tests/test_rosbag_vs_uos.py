"""The same scans as a uos folder, a ROS 2 bag and a KITTI sequence give the same trajectory (issue
14's acceptance: < 1 cm).

The bag is written with rosbags' writer from what the uos reader read: each scan's organized grid
as a float64 PointCloud2 (the cells the range filter dropped are NaN) and its ``.pose`` as a
``nav_msgs/Odometry`` at the cloud's stamp. The bag reader must then give the same points bit for
bit, the same poses to rounding, hence the same planes and the same trajectory.

The KITTI sequence (``kitti_writer``) holds the kept points of each scan as an unorganized float32
``.bin``, the truth as camera-0 poses through a ``Tr``; its reader puts every scan back on the
spinning lidar's range image (``datasets/range_image.py``), so on the urban world (a 16-ring
spinning lidar) the grid must come back cell for cell and the trajectory, with the same odometry
(the uos ``.pose`` files, given to the KITTI reader as an odometry file), must be the uos folder's.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags")

from kitti_writer import write_sequence
from rosbag_writer import SEC, BagContent, Cloud, write_bag
from sigmaslam.cli.main import main
from sigmaslam.datasets import UosDataset, open_dataset
from sigmaslam.datasets.campus import generate_campus
from sigmaslam.datasets.kitti import KittiDataset
from sigmaslam.datasets.trajectory import read_tum, write_kitti, write_tum
from sigmaslam.datasets.worlds import generate_world
from sigmaslam.pipeline import run_planar_slam

N_SCANS = 4
T0 = 1_650_000_000 * SEC
PERIOD = 100_000_000  # 10 Hz


@pytest.fixture(scope="module")
def campus(tmp_path_factory):
    return generate_campus(tmp_path_factory.mktemp("campus") / "campus", n_scans=N_SCANS, seed=7)


def tolerance(T) -> float:
    """64 ε relative to the pose's largest entry: a pose through a quaternion (a message or a TUM
    line) and back rounds a few times at ε."""
    return 64 * np.finfo(float).eps * max(1.0, float(np.abs(T).max()))


def organized(scan) -> np.ndarray:
    """The scan's grid ``(rows, cols, 3)`` with NaN where no point was kept."""
    grid = np.full((scan.grid_shape[0] * scan.grid_shape[1], 3), np.nan)
    grid[scan.valid] = scan.points
    return grid.reshape(*scan.grid_shape, 3)


def as_bag(dataset, path, odometry: bool = True):
    clouds, odo = [], []
    for i, scan in enumerate(dataset):
        stamp = T0 + i * PERIOD
        clouds.append(Cloud(stamp=stamp, points=organized(scan), dtype="f8", frame="laser"))
        odo.append((stamp, scan.odometry_pose))
    content = BagContent(clouds, odo if odometry else [], odom_frames=("odom", "laser"))
    return write_bag(path, content, "sqlite3")


@pytest.fixture(scope="module")
def bag(campus, tmp_path_factory):
    return as_bag(UosDataset(campus), tmp_path_factory.mktemp("bag") / "campus_bag")


def test_the_bag_holds_the_uos_scans_exactly(campus, bag):
    uos, ros = UosDataset(campus), open_dataset(bag)
    assert len(ros) == len(uos) == N_SCANS
    for a, b in zip(uos, ros):
        np.testing.assert_array_equal(b.points, a.points)
        assert b.grid_shape == a.grid_shape
        np.testing.assert_array_equal(b.valid, a.valid)
        np.testing.assert_allclose(b.odometry_pose, a.odometry_pose, rtol=0, atol=tolerance(a.odometry_pose))


def test_uos_folder_and_ros2_bag_give_the_same_trajectory(campus, bag):
    a = run_planar_slam(UosDataset(campus), "rspkf", workers=0)
    b = run_planar_slam(open_dataset(bag), "rspkf", workers=0)
    assert len(a.poses) == len(b.poses) == N_SCANS
    assert a.timings["n_planes"].tolist() == b.timings["n_planes"].tolist()  # same points: same planes
    gap = np.linalg.norm(a.poses[:, :3, 3] - b.poses[:, :3, 3], axis=1).max()
    assert gap < 0.01, gap
    np.testing.assert_array_equal(b.timestamps, (T0 + np.arange(N_SCANS) * PERIOD) / 1e9)


def test_worker_processes_read_the_bag_as_one_process_does(bag):
    ds = open_dataset(bag)
    ds[0]  # the parent has the bag open when the workers fork: they must open their own
    one = run_planar_slam(ds, "ckf", workers=0, max_scans=3)
    two = run_planar_slam(ds, "ckf", workers=2, max_scans=3)
    np.testing.assert_array_equal(two.poses, one.poses)


def test_run_on_a_bag_writes_the_scan_stamps(bag, tmp_path):
    out = tmp_path / "o"
    assert main(["run", str(bag), "--filter", "ckf", "--out", str(out), "--max-scans", "3", "--no-figures",
                 "--workers", "0"]) == 0
    t, _ = read_tum(out / "trajectory.tum")
    seconds = (T0 + np.arange(3) * PERIOD) // SEC + ((T0 + np.arange(3) * PERIOD) % SEC) / 1e9
    np.testing.assert_array_equal(t, seconds)


def test_odometry_file_and_constant_velocity_on_a_bag_without_odometry(campus, tmp_path):
    uos = UosDataset(campus)
    bag = as_bag(uos, tmp_path / "bare", odometry=False)
    poses = tmp_path / "odometry.tum"  # the uos odometry at the bag's stamps: interpolated onto the knots
    write_tum(poses, uos.odometry_poses, (T0 + np.arange(N_SCANS) * PERIOD) / 1e9)
    out = tmp_path / "f"
    assert main(["run", str(bag), "--odometry", str(poses), "--out", str(out), "--max-scans", "3",
                 "--no-figures", "--workers", "0"]) == 0
    _, odo = read_tum(out / "odometry.tum")
    np.testing.assert_allclose(odo, uos.odometry_poses[:3], rtol=0, atol=tolerance(uos.odometry_poses))
    cv = tmp_path / "cv"
    assert main(["run", str(bag), "--odometry", "constant-velocity", "--out", str(cv), "--max-scans", "3",
                 "--no-figures", "--workers", "0"]) == 0
    assert (cv / "trajectory.tum").is_file()


def test_perturbed_odometry_and_another_source_do_not_mix(campus, tmp_path, capsys):
    assert main(["run", str(campus), "--odometry", "constant-velocity",
                 "--param", "data.perturb_odometry_seed=1", "--out", str(tmp_path / "o")]) == 2
    assert "cannot be combined with --odometry constant-velocity" in capsys.readouterr().err


# --------------------------------------------------------------------------- urban: uos, ROS 2 bag, KITTI

URBAN_SCANS = 5


@pytest.fixture(scope="module")
def urban(tmp_path_factory):
    return generate_world("urban", tmp_path_factory.mktemp("urban") / "urban", n_scans=URBAN_SCANS, seed=3,
                          workers=1)


def test_urban_scans_as_uos_ros2_bag_and_kitti_give_the_same_trajectory(urban, tmp_path):
    uos = UosDataset(urban)
    bag = open_dataset(as_bag(uos, tmp_path / "urban_bag"))
    seq = write_sequence(tmp_path / "07", uos, uos.ground_truth, 0.1 * np.arange(URBAN_SCANS))
    write_kitti(tmp_path / "odometry.txt", uos.odometry_poses)
    kitti = KittiDataset(seq, odometry=tmp_path / "odometry.txt")
    np.testing.assert_allclose(kitti.odometry_poses, uos.odometry_poses, rtol=0,
                               atol=tolerance(uos.odometry_poses))
    np.testing.assert_allclose(kitti.ground_truth, uos.ground_truth, rtol=0, atol=tolerance(uos.ground_truth))
    for a, c in zip(uos, kitti):  # the range image: the uos grid, cell for cell, points to float32
        assert c.grid_shape == a.grid_shape == (1800, 16)
        np.testing.assert_array_equal(c.valid, a.valid)
        np.testing.assert_array_equal(c.points, a.points.astype(np.float32).astype(float))
    runs = [run_planar_slam(ds, "rspkf", workers=0) for ds in (uos, bag, kitti)]
    for other in runs[1:]:
        assert len(other.poses) == URBAN_SCANS
        assert other.timings["n_planes"].tolist() == runs[0].timings["n_planes"].tolist()  # the same planes
        gap = np.linalg.norm(other.poses[:, :3, 3] - runs[0].poses[:, :3, 3], axis=1).max()
        assert gap < 0.01, gap  # kd-tree neighbourhoods on the KITTI clouds (organize=False): 1.9 cm
