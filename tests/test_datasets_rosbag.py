"""ROS 1 bags, ROS 2 bags (sqlite3, mcap) and MCAP files, written with rosbags' own writers and read
back with sigmaslam's loader: points and poses exactly."""

from __future__ import annotations

import pickle
import sys
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("rosbags")

from rosbag_writer import SEC, BagContent, Cloud, write_bag
from sigmaslam.cli.main import main
from sigmaslam.datasets import open_dataset
from sigmaslam.datasets.registry import detect_format
from sigmaslam.datasets.rosbag import RosbagDataset, decode_pointcloud2
from sigmaslam.errors import InputError, MissingExtraError
from sigmaslam.geometry import make_pose, rot_z, rpy_to_matrix, state_to_pose
from sigmaslam.pipeline.controls import OdometrySettings, apply_odometry_source

EPS = np.finfo(float).eps
#: poses within 64 ε: matrix → quaternion → message → quaternion → SLERP → matrix, and the linear
#: interpolation of translations below 2 m, each round a few times at ε; 64 ε bounds their sum
POSE_TOL = 64 * EPS
T0 = 1_700_000_000 * SEC  # a real-looking epoch: stamps must keep their nanoseconds
KINDS = ["ros1", "sqlite3", "mcap"]
V, W = 2.0, 0.3  # m/s along x, rad/s of yaw: a motion whose interpolation is exact


def truth_at(t_ns: int | np.ndarray) -> np.ndarray:
    """The pose (x = V t, yaw = W t) at time t: linear in translation, constant-rate in rotation,
    so linear + SLERP interpolation between any two samples reproduces it exactly."""
    t = (np.asarray(t_ns, dtype=np.int64) - T0) / SEC
    return make_pose(rot_z(W * t), np.stack([V * t, np.zeros_like(t), 0.5 + 0 * t], axis=-1))


def bag_path(tmp_path, kind, name="b"):
    return tmp_path / (f"{name}.bag" if kind == "ros1" else f"{name}_{kind}")


def grid_clouds(rng, n=4, rows=6, cols=7, dtype="f8", **kw):
    out = []
    for k in range(n):
        pts = rng.uniform(-20, 20, size=(rows, cols, 3))
        pts[rng.random((rows, cols)) < 0.2] = np.nan  # no returns
        # stamps between odometry samples (odometry every 50 ms from T0, clouds at 120 ms + 7 ns)
        out.append(Cloud(stamp=T0 + 60_000_000 + k * 120_000_000 + 7, points=pts, dtype=dtype, **kw))
    return out


def odometry_samples(n=14, period=50_000_000):
    return [(T0 + k * period, truth_at(T0 + k * period)) for k in range(n)]


@pytest.mark.parametrize("kind", KINDS)
def test_points_and_interpolated_odometry_read_back_exactly(tmp_path, kind):
    rng = np.random.default_rng(1)
    clouds = grid_clouds(rng, intensity=None)
    for c in clouds:
        c.intensity = rng.uniform(0, 100, size=c.points.shape[:2]).astype(np.float32)
    path = write_bag(bag_path(tmp_path, kind), BagContent(clouds, odometry_samples(),
                                                          odom_frames=("odom", "lidar")), kind)
    assert detect_format(path) == "rosbag"
    ds = open_dataset(path)
    assert isinstance(ds, RosbagDataset) and len(ds) == len(clouds)
    assert (ds.points_topic, ds.odom_topic) == ("/points", "/odom")
    assert (ds.frame, ds.odometry_frame) == ("lidar", "odom")
    stamps = np.array([c.stamp for c in clouds])
    np.testing.assert_array_equal(ds.stamps_ns, stamps)
    for i, c in enumerate(clouds):
        scan = ds[i]
        flat = c.points.reshape(-1, 3)
        keep = np.isfinite(flat).all(axis=1)
        np.testing.assert_array_equal(scan.points, flat[keep])  # float64 fields: bit for bit
        assert scan.grid_shape == c.points.shape[:2]
        np.testing.assert_array_equal(scan.valid, keep)
        np.testing.assert_array_equal(scan.extra["intensity"], c.intensity.reshape(-1)[keep])
        seconds = stamps[i] // SEC + (stamps[i] % SEC) / 1e9
        assert abs(scan.timestamp - seconds) <= np.spacing(seconds)  # the nearest double, to one ulp
        # the interpolation is exact for this motion, so only rounding separates it from the truth
        np.testing.assert_allclose(scan.odometry_pose, truth_at(c.stamp), rtol=0, atol=POSE_TOL)
    np.testing.assert_allclose(ds.odometry_poses, truth_at(stamps), rtol=0, atol=POSE_TOL)


@pytest.mark.parametrize(("dtype", "bigendian", "padding", "row_padding"),
                         [("f4", False, 0, 0), ("f4", True, 3, 5), ("f8", True, 1, 0), ("i2", False, 0, 2),
                          ("u1", True, 2, 1), ("i4", True, 0, 0), ("u4", False, 4, 0)])
def test_every_field_layout_decodes(tmp_path, dtype, bigendian, padding, row_padding):
    """Fields out of order at odd offsets, any datatype, either byte order, padded points and rows."""
    rng = np.random.default_rng(2)
    info = np.iinfo(dtype) if dtype[0] in "iu" else None
    lo, hi = (1, min(info.max, 200)) if info is not None else (-50, 50)
    pts = rng.integers(lo, hi, size=(3, 5, 3)).astype(float) if info else rng.uniform(lo, hi, (3, 5, 3))
    c = Cloud(stamp=T0 + 70_000_000, points=pts, dtype=dtype, bigendian=bigendian, padding=padding,
              row_padding=row_padding)
    path = write_bag(tmp_path / "x", BagContent([c], odometry_samples(3)), "sqlite3")
    scan = RosbagDataset(path)[0]
    expected = pts.reshape(-1, 3).astype(dtype).astype(float)
    np.testing.assert_array_equal(scan.points, expected)


def test_decode_reports_bad_layouts():
    field = SimpleNamespace
    base = dict(height=1, width=2, point_step=12, row_step=24, is_bigendian=False,
                data=np.zeros(24, np.uint8))
    xyz = [field(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("xyz")]
    with pytest.raises(ValueError, match="no field 'z'"):
        decode_pointcloud2(SimpleNamespace(fields=xyz[:2], **base))
    with pytest.raises(ValueError, match="unknown datatype 9"):
        decode_pointcloud2(SimpleNamespace(fields=[*xyz[:2], field(name="z", offset=8, datatype=9, count=1)],
                                           **base))
    with pytest.raises(ValueError, match="past the point_step"):
        decode_pointcloud2(SimpleNamespace(fields=[*xyz[:2], field(name="z", offset=10, datatype=7, count=1)],
                                           **base))
    with pytest.raises(ValueError, match="data has 20 bytes"):
        decode_pointcloud2(SimpleNamespace(fields=xyz, **{**base, "data": np.zeros(20, np.uint8)}))


def test_tf_chain_with_a_static_extrinsic(tmp_path):
    """No Odometry topic: /tf odom→base_link (interpolated) composed with /tf_static base_link→lidar."""
    rng = np.random.default_rng(3)
    clouds = grid_clouds(rng, n=3)
    T_base_lidar = make_pose(rpy_to_matrix([0.01, -0.02, 0.5]), [0.3, -0.1, 1.2])
    tf = [(t, "odom", "base_link", T) for t, T in odometry_samples()]
    content = BagContent(clouds, tf=tf, tf_static=[("base_link", "lidar", T_base_lidar)])
    ds = RosbagDataset(write_bag(tmp_path / "tf.bag", content, "ros1"))
    assert ds.odom_topic == "/tf" and ds.odometry_frame == "odom"
    expected = truth_at(np.array([c.stamp for c in clouds])) @ T_base_lidar
    np.testing.assert_allclose(ds.odometry_poses, expected, rtol=0, atol=POSE_TOL)


def test_odometry_of_the_base_composed_with_the_lidar_extrinsic(tmp_path):
    rng = np.random.default_rng(4)
    clouds = grid_clouds(rng, n=3)
    T_base_lidar = make_pose(rpy_to_matrix([0.0, 0.1, -0.3]), [0.5, 0.0, 0.9])
    content = BagContent(clouds, odometry_samples(), odom_frames=("odom", "base_link"),
                         tf_static=[("base_link", "lidar", T_base_lidar)])
    ds = RosbagDataset(write_bag(tmp_path / "o_mcap", content, "mcap"))
    expected = truth_at(np.array([c.stamp for c in clouds])) @ T_base_lidar
    np.testing.assert_allclose(ds.odometry_poses, expected, rtol=0, atol=POSE_TOL)
    # the .mcap file inside the folder reads the same
    single = RosbagDataset(next((tmp_path / "o_mcap").glob("*.mcap")))
    np.testing.assert_array_equal(single.odometry_poses, ds.odometry_poses)
    np.testing.assert_array_equal(single[1].points, ds[1].points)


def test_odometry_child_frame_not_linked_to_the_clouds_is_an_error(tmp_path):
    content = BagContent(grid_clouds(np.random.default_rng(5), n=2), odometry_samples(),
                         odom_frames=("odom", "base_link"))
    with pytest.raises(InputError, match="'lidar' is not linked to the odometry's child frame 'base_link'"):
        RosbagDataset(write_bag(tmp_path / "x", content, "sqlite3"))


def test_scans_outside_the_odometry_span_are_left_out(tmp_path):
    rng = np.random.default_rng(6)
    clouds = grid_clouds(rng, n=4)
    clouds[0].stamp = T0 - 1  # before the first odometry sample
    odo = odometry_samples(9)  # up to T0 + 400 ms: the last cloud (T0 + 420 ms) is after it
    ds = RosbagDataset(write_bag(tmp_path / "x", BagContent(clouds, odo, odom_frames=("odom", "lidar")),
                                 "sqlite3"))
    assert len(ds) == 2 and ds.dropped == 2
    np.testing.assert_array_equal(ds.stamps_ns, [clouds[1].stamp, clouds[2].stamp])
    np.testing.assert_array_equal(ds[0].points, clouds[1].points.reshape(-1, 3)[
        np.isfinite(clouds[1].points.reshape(-1, 3)).all(axis=1)])


def test_topics_are_chosen_or_named(tmp_path):
    rng = np.random.default_rng(7)
    clouds, other = grid_clouds(rng, n=2), grid_clouds(rng, n=2)
    content = BagContent(clouds, odometry_samples(), odom_frames=("odom", "lidar"),
                         extra_clouds={"/front/points": other},
                         extra_odometry={"/wheel_odom": odometry_samples()})
    path = write_bag(tmp_path / "x", content, "sqlite3")
    with pytest.raises(InputError, match=r"several sensor_msgs/PointCloud2 topics "
                                         r"\(/front/points, /points\): choose one with --points-topic"):
        RosbagDataset(path)
    with pytest.raises(InputError, match=r"several nav_msgs/Odometry topics \(/odom, /wheel_odom\)"):
        RosbagDataset(path, points_topic="/points")
    with pytest.raises(InputError, match=r"--points-topic /nope: not a sensor_msgs/PointCloud2 topic of this "
                                         r"bag \(candidates: /front/points, /points\)"):
        RosbagDataset(path, points_topic="/nope", odom_topic="/odom")
    ds = RosbagDataset(path, points_topic="/front/points", odom_topic="/wheel_odom")
    np.testing.assert_array_equal(ds[1].points, other[1].points.reshape(-1, 3)[
        np.isfinite(other[1].points.reshape(-1, 3)).all(axis=1)])


def test_a_bag_without_odometry_needs_an_odometry_source(tmp_path):
    clouds = grid_clouds(np.random.default_rng(8), n=3)
    ds = RosbagDataset(write_bag(tmp_path / "x", BagContent(clouds), "sqlite3"))
    assert not ds.has_odometry and ds.odom_topic is None
    np.testing.assert_array_equal(ds.odometry_poses, np.broadcast_to(np.eye(4), (3, 4, 4)))
    with pytest.raises(InputError, match="has no odometry"):
        apply_odometry_source(ds, OdometrySettings())
    _, prior = apply_odometry_source(ds, OdometrySettings(source="constant-velocity"))
    assert prior is not None


def test_unorganized_clouds_and_pickling_for_workers(tmp_path):
    rng = np.random.default_rng(9)
    clouds = [Cloud(stamp=T0 + 60_000_000 + k * SEC // 10, points=rng.normal(size=(50, 3)), dtype="f8")
              for k in range(3)]
    ds = RosbagDataset(write_bag(tmp_path / "x.bag", BagContent(clouds, odometry_samples(),
                                                                odom_frames=("odom", "lidar")), "ros1"),
                       min_range=0.5)
    first = ds[2]
    copy = pickle.loads(pickle.dumps(ds))
    again = copy[2]
    assert first.grid_shape is None and first.valid is None
    keep = np.linalg.norm(clouds[2].points, axis=1) >= 0.5
    np.testing.assert_array_equal(again.points, clouds[2].points[keep])
    np.testing.assert_array_equal(again.odometry_pose, first.odometry_pose)


def test_bad_bags_are_one_line_errors(tmp_path, capsys):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\nnot a bag")
    with pytest.raises(InputError, match="cannot read this bag"):
        RosbagDataset(bad)
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {bad}: cannot read this bag")
    path = write_bag(tmp_path / "x", BagContent(grid_clouds(np.random.default_rng(0), n=1)), "sqlite3")
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "has no odometry" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_topics_on_a_folder_that_is_not_a_bag(tmp_path, capsys):
    (tmp_path / "scan000.3d").write_text("100 0 0\n")
    (tmp_path / "scan000.pose").write_text("0 0 0\n0 0 0\n")
    assert main(["run", str(tmp_path), "--points-topic", "/p", "--out", str(tmp_path / "o")]) == 2
    assert "--points-topic: " in capsys.readouterr().err


def test_missing_rosbags_names_the_extra(tmp_path, monkeypatch):
    path = write_bag(tmp_path / "x", BagContent(grid_clouds(np.random.default_rng(0), n=1)), "sqlite3")
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)  # import fails as if not installed
    with pytest.raises(MissingExtraError, match=r"pip install 'sigmaslam\[ros\]'"):
        RosbagDataset(path)


def test_state_to_pose_helper_agrees_with_truth():
    """The test's own motion: truth_at is the pose (V t, 0, 0.5) with yaw W t."""
    x = state_to_pose(np.array([V * 0.25, 0.0, 0.5, 0.0, 0.0, W * 0.25]))
    np.testing.assert_allclose(truth_at(T0 + SEC // 4), x, atol=POSE_TOL)
