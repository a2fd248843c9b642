"""Odometry sources for datasets without odometry: pose interpolation (SLERP), poses files, the
constant-velocity motion prior, KISS-ICP."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline_world import sequence
from sigmaslam.datasets.interpolation import interpolate_poses, slerp
from sigmaslam.datasets.odometry_sources import WithOdometry, kiss_icp_poses, poses_from_file, scan_times
from sigmaslam.datasets.scan import Scan
from sigmaslam.datasets.trajectory import write_kitti, write_tum
from sigmaslam.errors import InputError, ParameterError
from sigmaslam.geometry import (
    make_pose,
    matrix_to_quaternion,
    pose_to_state,
    quaternion_to_matrix,
    relative_pose,
    rot_z,
    rotation_angle,
    rpy_to_matrix,
    so3_exp,
    state_to_pose,
)
from sigmaslam.pipeline import run_planar_slam
from sigmaslam.pipeline.controls import (
    ConstantVelocity,
    OdometrySettings,
    apply_odometry_source,
    rotation_vector,
)

EPS = np.finfo(float).eps


def random_poses(rng, n):
    return make_pose(so3_exp(rng.normal(0, 1.0, (n, 3))), rng.normal(0, 5.0, (n, 3)))


# --------------------------------------------------------------------------- interpolation


def test_interpolation_hits_the_samples_and_stays_inside_the_span():
    rng = np.random.default_rng(0)
    T = random_poses(rng, 5)
    t = np.array([0.0, 1.0, 2.5, 2.5, 4.0])
    out, inside = interpolate_poses(t, T, np.array([-0.1, 0.0, 1.0, 4.0, 4.1]))
    np.testing.assert_array_equal(inside, [False, True, True, True, False])
    assert np.isnan(out[0]).all() and np.isnan(out[-1]).all()
    np.testing.assert_array_equal(out[1], T[0])  # on a sample: that sample, untouched
    np.testing.assert_array_equal(out[2], T[1])
    np.testing.assert_array_equal(out[3], T[4])
    at, _ = interpolate_poses(t, T, np.array([2.5]))
    np.testing.assert_array_equal(at[0], T[3])  # equal times: the later sample


def test_slerp_is_the_constant_rate_rotation_along_the_shorter_arc():
    rng = np.random.default_rng(1)
    for _ in range(20):
        R0 = so3_exp(rng.normal(size=3))
        w = rng.normal(size=3)
        w *= rng.uniform(0.01, 3.0) / np.linalg.norm(w)  # angles up to 3 rad (< π: the shorter arc)
        R1 = R0 @ so3_exp(w)
        q0, q1 = matrix_to_quaternion(R0), matrix_to_quaternion(R1)
        for a in (0.0, 0.25, 0.5, 1.0):
            q = slerp(q0, -q1 if a == 0.5 else q1, a)  # the sign of q1 must not matter
            expected = R0 @ so3_exp(a * w)
            assert rotation_angle(quaternion_to_matrix(q).T @ expected) < 1e-7  # arccos loses half the digits


def test_interpolated_translation_is_linear_and_rotation_halfway():
    T0 = make_pose(np.eye(3), [0.0, 0.0, 0.0])
    T1 = make_pose(rot_z(1.2), [2.0, -4.0, 1.0])
    out, ok = interpolate_poses(np.array([10.0, 20.0]), np.stack([T0, T1]), np.array([12.5]))
    assert ok.all()
    np.testing.assert_allclose(out[0, :3, 3], [0.5, -1.0, 0.25], rtol=0, atol=8 * EPS)
    np.testing.assert_allclose(out[0, :3, :3], rot_z(0.3), rtol=0, atol=16 * EPS)


def test_interpolation_rejects_unordered_times():
    T = np.broadcast_to(np.eye(4), (3, 4, 4))
    with pytest.raises(ParameterError, match="non-decreasing"):
        interpolate_poses(np.array([0.0, 2.0, 1.0]), T, np.array([0.5]))


# --------------------------------------------------------------------------- poses files


class Stamped:
    """A minimal dataset with real stamps and no odometry."""

    def __init__(self, stamps):
        self.timestamps = np.asarray(stamps, dtype=float)
        self.numbers = list(range(len(stamps)))

    def __len__(self):
        return len(self.numbers)

    def __getitem__(self, i):
        return Scan(index=i, points=np.zeros((1, 3)), odometry_pose=np.eye(4),
                    timestamp=float(self.timestamps[i]))


class Numbered(Stamped):
    """No real stamps (a uos folder): only scan numbers."""

    def __init__(self, numbers):
        super().__init__(np.zeros(len(numbers)))
        del self.timestamps
        self.numbers = list(numbers)


def test_tum_file_interpolated_to_the_scan_stamps(tmp_path):
    times = 1.6e9 + np.array([0.0, 0.1, 0.2, 0.3])
    T = make_pose(np.stack([rot_z(0.2 * k) for k in range(4)]), [[k * 1.0, 0.0, 0.0] for k in range(4)])
    write_tum(tmp_path / "p.tum", T, times)
    ds = Stamped(times[:3] + 0.05)
    poses = poses_from_file(tmp_path / "p.tum", ds)
    # seconds since 1970 as doubles resolve 2.4e-7 s: a query and a sample each off by up to one ulp
    # move the pose by 2 ulp times the speed (10 m/s, 2 rad/s)
    dt = 2 * np.spacing(times[-1])
    for k in range(3):
        np.testing.assert_allclose(poses[k, :3, 3], [k + 0.5, 0, 0], rtol=0, atol=dt * 10.0 + 8 * EPS)
        np.testing.assert_allclose(poses[k, :3, :3], rot_z(0.2 * k + 0.1), rtol=0, atol=dt * 2.0 + 8 * EPS)


def test_poses_files_matched_by_index_when_there_are_no_stamps(tmp_path):
    rng = np.random.default_rng(3)
    T = random_poses(rng, 4)
    write_kitti(tmp_path / "p.txt", T)
    np.testing.assert_array_equal(poses_from_file(tmp_path / "p.txt", Numbered([0, 1, 2, 3])), T)
    write_tum(tmp_path / "n.tum", T, [5, 6, 7, 8])  # integer stamps = scan numbers
    got = poses_from_file(tmp_path / "n.tum", Numbered([6, 8]))
    np.testing.assert_allclose(got, T[[1, 3]], rtol=0, atol=64 * EPS * 10)
    # stamps outside the file's span: index rules, and a clear error when those do not fit either
    with pytest.raises(InputError, match="cannot be matched"):
        poses_from_file(tmp_path / "n.tum", Stamped([100.0, 101.0, 102.0, 103.0, 104.0]))


def test_with_odometry_replaces_the_poses_only():
    rng = np.random.default_rng(4)
    T = random_poses(rng, 2)
    base = Stamped([1.0, 2.0, 3.0])
    ds = WithOdometry(base, T, "file")
    assert len(ds) == 2 and ds.numbers == [0, 1]
    np.testing.assert_array_equal(ds[1].odometry_pose, T[1])
    np.testing.assert_array_equal(scan_times(ds), [1.0, 2.0])
    with pytest.raises(IndexError):
        ds[2]
    with pytest.raises(ParameterError, match="not finite"):
        WithOdometry(base, np.full((1, 4, 4), np.nan), "file")


def test_an_unknown_source_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="no such poses file"):
        apply_odometry_source(Stamped([0.0]), OdometrySettings(source=str(tmp_path / "nope.txt")))


# --------------------------------------------------------------------------- constant velocity


def test_rotation_vector_inverts_so3_exp():
    rng = np.random.default_rng(5)
    for w in [*rng.normal(size=(20, 3)), np.array([1e-10, 0, 0]), np.array([0.0, np.pi - 1e-9, 0.0])]:
        np.testing.assert_allclose(so3_exp(rotation_vector(so3_exp(w))), so3_exp(w), rtol=0, atol=1e-7)
    np.testing.assert_allclose(rotation_vector(so3_exp([0.3, -0.2, 0.1])), [0.3, -0.2, 0.1], atol=1e-12)


def test_constant_velocity_repeats_the_last_motion_scaled_to_the_time_step():
    cv = ConstantVelocity()
    x0 = np.array([1.0, 2.0, 0.0, 0.01, -0.02, 0.5])
    dT = make_pose(rpy_to_matrix([0.02, 0.01, 0.1]), [0.8, 0.1, 0.0])
    x1 = pose_to_state(state_to_pose(x0) @ dT)
    u, Q = cv.control([x0, x1], [0.0, 0.1], 0.2)
    np.testing.assert_allclose(state_to_pose(u), dT, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(Q, np.diag(np.square(cv.sigma)))
    u2, _ = cv.control([x0, x1], [0.0, 0.1], 0.3)  # twice the interval: twice the twist
    expected = make_pose(so3_exp(2 * rotation_vector(dT[:3, :3])), 2 * dT[:3, 3])
    np.testing.assert_allclose(state_to_pose(u2), expected, rtol=0, atol=1e-12)
    u0, Q0 = cv.control([x0], [0.0], 0.1)
    np.testing.assert_array_equal(u0, np.zeros(6))
    np.testing.assert_array_equal(Q0, np.diag(np.square(cv.first_sigma)))
    with pytest.raises(ParameterError, match="6 positive numbers"):
        ConstantVelocity(sigma=(0.1, 0.1, 0.1, 0.1, 0.1, 0.0))


def test_a_constant_velocity_run_predicts_from_its_own_estimates():
    """The controls of a run (its recorded odometry, chained) are the increments of its own estimates."""
    seq, truth = sequence(40, seed=0)
    r = run_planar_slam(seq, "ckf", ground_truth=truth, motion_prior=ConstantVelocity())
    assert r.settings["motion_prior"]["model"] == "constant_velocity"
    used = relative_pose(r.odometry[:-1], r.odometry[1:])
    np.testing.assert_allclose(used[0], np.eye(4), atol=1e-12)  # the first step guesses no motion
    for k in range(2, len(seq)):  # u_k = T̂_{k-2}⁻¹ T̂_{k-1} (equal time steps)
        np.testing.assert_allclose(used[k - 1], relative_pose(r.poses[k - 2], r.poses[k - 1]), atol=1e-9)
    # never told the motion, the filter still beats dead reckoning with the world's biased odometer
    odometer = np.array([s.odometry_pose for s in seq])
    drift = np.linalg.norm(odometer[:, :3, 3] - truth[:, :3, 3], axis=1).max()
    assert r.metrics["position_error"]["max"] < drift


# --------------------------------------------------------------------------- KISS-ICP


def test_kiss_icp_on_synthetic_campus_scans(tmp_path):
    pytest.importorskip("kiss_icp")
    from sigmaslam.datasets import UosDataset
    from sigmaslam.datasets.campus import generate_campus

    ds = UosDataset(generate_campus(tmp_path / "c", n_scans=10, seed=3))
    poses = kiss_icp_poses(ds)
    assert poses.shape == (10, 4, 4) and np.isfinite(poses).all()
    np.testing.assert_allclose(poses[0], ds.odometry_poses[0], atol=1e-12)  # anchored at the first pose
    # KISS-ICP moves the right way: forward along the route, a total within a factor 2 of the truth
    gt = ds.ground_truth
    true_path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    kiss_path = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum()
    assert 0.5 * true_path < kiss_path < 2 * true_path
    d_true, d_kiss = gt[-1, :3, 3] - gt[0, :3, 3], poses[-1, :3, 3] - poses[0, :3, 3]
    assert d_true @ d_kiss > 0.8 * np.linalg.norm(d_true) * np.linalg.norm(d_kiss)
    cut = WithOdometry(ds, kiss_icp_poses(ds, max_scans=3), "kiss-icp")
    assert len(cut) == 3
