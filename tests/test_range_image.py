"""Unorganized spinning-lidar clouds put back on their range image (datasets/range_image.py)."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.cli.main import main
from sigmaslam.datasets.kitti import KittiDataset
from sigmaslam.datasets.range_image import (
    SpinningLidar,
    estimate_ring_elevations,
    organize_scan,
    organize_spinning,
)
from sigmaslam.datasets.scan import Scan
from sigmaslam.datasets.urban import Lidar16
from sigmaslam.errors import ParameterError

LIDAR16 = Lidar16()


def lidar_scan(rng, lidar=LIDAR16, keep=0.8):
    """An organized scan of ``lidar`` (rows = azimuths, columns = rings, scanner order): random
    ranges 2–60 m, a random ``keep`` share of the cells returning."""
    ranges = rng.uniform(2.0, 60.0, lidar.sweeps * lidar.beams)
    valid = rng.random(ranges.size) < keep
    points = (lidar.directions * ranges[:, None])[valid]
    return Scan(index=0, points=points, odometry_pose=np.eye(4), grid_shape=lidar.grid_shape, valid=valid)


def unorganized(scan, rng):
    """The scan as a KITTI .bin holds it: float32, in any order, no grid."""
    order = rng.permutation(len(scan.points))
    pts = scan.points.astype(np.float32).astype(float)[order]
    return Scan(index=0, points=pts, odometry_pose=np.eye(4), extra={"intensity": order.astype(float)})


@pytest.mark.parametrize("lidar", [None, SpinningLidar(rings=16, fov_deg=(-15, 15), columns=1800)])
def test_a_shuffled_float32_scan_gets_its_grid_back(lidar):
    rng = np.random.default_rng(3)
    scan = lidar_scan(rng)
    flat = unorganized(scan, rng)
    back = organize_scan(flat, lidar)
    assert back.grid_shape == scan.grid_shape == (1800, 16)
    np.testing.assert_array_equal(back.valid, scan.valid)
    np.testing.assert_array_equal(back.points, scan.points.astype(np.float32).astype(float))
    # the per-point intensity follows its point: it was the point's index in the original order
    np.testing.assert_array_equal(back.extra["intensity"], np.arange(len(scan.points)))
    info = back.extra["range_image"]
    assert info["dropped"] == 0
    np.testing.assert_allclose(info["elevations_deg"], np.linspace(-15, 15, 16), atol=1e-4)
    assert abs(info["azimuth_offset_deg"]) < 1e-4 and info["azimuth_step_deg"] == pytest.approx(0.2)


def test_an_organized_scan_stays_as_it_is():
    scan = lidar_scan(np.random.default_rng(0))
    assert organize_scan(scan) is scan


def test_ring_estimate_with_uneven_rings_noise_and_stray_points():
    rng = np.random.default_rng(5)
    rings = np.deg2rad(np.r_[np.linspace(-24.8, -8.5, 32), np.linspace(-8.1, 2.0, 32)])  # HDL-64-like
    spacing = np.diff(rings).min()
    el = np.repeat(rings, 2000) + rng.normal(0.0, 0.05 * spacing, 64 * 2000)  # a ring spreads a little
    stray = rng.uniform(rings[0], rings[-1], 20)  # odd points between the rings
    found = estimate_ring_elevations(np.r_[el, stray], rings=64)
    # each ring's mean of 2000 elevations: standard error 0.05 spacing / sqrt(2000); 6 standard errors
    np.testing.assert_allclose(found, rings, rtol=0, atol=6 * 0.05 * spacing / np.sqrt(2000))
    assert estimate_ring_elevations(el).size == 64  # without a count: the clusters as they are
    assert estimate_ring_elevations(np.r_[el, stray]).size > 64  # the stray points form clusters


def test_two_points_in_a_cell_keep_the_nearer_and_the_other_takes_the_free_neighbour():
    step = 2 * np.pi / 8
    # bins 0, 1, 5, 6, 7 hold a point at 5 m; 2.2 and 2.45 bins share bin 2 (the 3 m one wins, the
    # other borders the free bin 3); 0.3 bins finds bins 0 and 1 taken by nearer points
    az = step * np.array([0.0, 1.0, 5.0, 6.0, 7.0, 2.2, 2.45, 0.3])
    rng = np.array([5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 3.0, 6.0])
    pts = np.stack([rng * np.cos(az), rng * np.sin(az), np.zeros(8)], axis=1)
    image = organize_spinning(pts, SpinningLidar(columns=8))
    assert image.grid_shape == (8, 1) and image.dropped == 1
    assert image.valid.tolist() == [True, True, True, True, False, True, True, True]
    assert image.order.tolist() == [0, 1, 6, 5, 2, 3, 4]


def test_bad_lidar_descriptions():
    with pytest.raises(ParameterError, match="needs the ring count"):
        SpinningLidar(fov_deg=(-15, 15))
    with pytest.raises(ParameterError, match="lowest < highest"):
        SpinningLidar(rings=16, fov_deg=(15, -15))
    with pytest.raises(ParameterError, match="distinct"):
        SpinningLidar(elevations_deg=(1.0, 1.0))
    with pytest.raises(ParameterError, match="at least 1"):
        SpinningLidar(columns=0)


def test_kitti_scans_are_organized_unless_told_not_to(tmp_path):
    rng = np.random.default_rng(8)
    scan = lidar_scan(rng, keep=0.5)
    folder = tmp_path / "seq"
    (folder / "velodyne").mkdir(parents=True)
    data = np.zeros((len(scan.points), 4), dtype="<f4")
    data[:, :3] = unorganized(scan, rng).points
    data.tofile(folder / "velodyne" / "000000.bin")
    organized = KittiDataset(folder)[0]
    assert organized.grid_shape == (1800, 16)
    np.testing.assert_array_equal(organized.valid, scan.valid)
    raw = KittiDataset(folder, organize=False)[0]
    assert raw.grid_shape is None
    np.testing.assert_array_equal(raw.points, data[:, :3].astype(float))


def test_lidar_keys_on_the_command_line(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", str(tmp_path), "--out", str(out), "--param", "data.lidar_fov=[-15, 15]"]) == 2
    assert "data.lidar_*: a lidar field of view" in capsys.readouterr().err
    assert main(["run", str(tmp_path), "--out", str(out), "--param", "data.organize=none",
                 "--param", "data.lidar_rings=16"]) == 2
    assert "would have no effect" in capsys.readouterr().err
    uos = tmp_path / "uos"
    uos.mkdir()
    (uos / "scan000.3d").write_text("100 0 0\n")
    (uos / "scan000.pose").write_text("0 0 0\n0 0 0\n")
    assert main(["run", str(uos), "--out", str(out), "--param", "data.organize=spinning"]) == 2
    assert "is a uos dataset; only kitti, points, rosbag clouds" in capsys.readouterr().err
    assert not out.exists()
