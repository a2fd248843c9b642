"""Plane SLAM models (eqs 30-33): inverses, exact SE(3) composition, jacobians, normalization."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.geometry import pose_to_state, rotation_angle, rpy_to_matrix, state_to_pose
from sigmaslam.slam.planes import (
    AdditiveEulerMotion,
    PlaneAugmentation,
    PlaneObservation,
    SE3Motion,
    normalization_jacobian,
    normalize_landmark_block,
    normalize_plane,
    odometry_increment,
    plane_measurement_noise,
    tangent_basis,
    transfer_extent,
)


def random_vehicles(rng, n):
    xv = np.empty((n, 6))
    xv[:, :3] = rng.normal(0, 10, (n, 3))
    xv[:, 3:5] = rng.uniform(-0.6, 0.6, (n, 2))
    xv[:, 5] = rng.uniform(-np.pi, np.pi, n)
    return xv


def random_planes(rng, n):
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.concatenate([nrm, rng.normal(0, 5, (n, 1))], axis=1)


def numeric_jacobian(f, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps
        cols.append((f(x + e) - f(x - e)) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_observation_and_augmentation_invert_each_other():
    rng = np.random.default_rng(1)
    xv, m = random_vehicles(rng, 50), random_planes(rng, 50)
    z = PlaneObservation()(xv, m)
    assert np.allclose(np.linalg.norm(z[:, :3], axis=1), 1.0)
    back = PlaneAugmentation()(xv, z)
    assert np.allclose(back, m, atol=1e-12)
    # and the other way round: observing an augmented measurement gives the measurement back
    z2 = random_planes(rng, 50)
    assert np.allclose(PlaneObservation()(xv, PlaneAugmentation()(xv, z2)), z2, atol=1e-12)


def test_observation_is_the_plane_seen_from_the_sensor():
    rng = np.random.default_rng(2)
    xv, m = random_vehicles(rng, 1)[0], random_planes(rng, 1)[0]
    R, p = rpy_to_matrix(xv[3:]), xv[:3]
    # points on the world plane, expressed in the sensor frame, satisfy n_L·x_L + d_L = 0
    basis = tangent_basis(m[:3])
    pts_w = -m[3] * m[:3] + rng.normal(size=(20, 2)) @ basis.T
    pts_l = (pts_w - p) @ R
    z = PlaneObservation()(xv, m)
    assert np.allclose(pts_l @ z[:3] + z[3], 0.0, atol=1e-9)


def test_se3_motion_reproduces_noise_free_ground_truth_exactly():
    rng = np.random.default_rng(3)
    poses = state_to_pose(random_vehicles(rng, 200))
    u = odometry_increment(poses[:-1], poses[1:])
    x = pose_to_state(poses[0])
    motion = SE3Motion()
    for k in range(1, len(poses)):
        x = motion(x, u[k - 1])
    T = state_to_pose(x)
    assert np.allclose(T, poses[-1], atol=1e-9)
    # vectorized: one step for all pairs at once
    xs = motion(pose_to_state(poses[:-1]), u)
    assert np.allclose(state_to_pose(xs), poses[1:], atol=1e-10)


def test_additive_euler_is_exact_for_planar_motion_only():
    rng = np.random.default_rng(4)
    planar = np.zeros((30, 6))
    planar[:, :2] = np.cumsum(rng.normal(0, 1, (30, 2)), axis=0)
    planar[:, 5] = np.cumsum(rng.normal(0, 0.3, 30))
    poses = state_to_pose(planar)
    u = odometry_increment(poses[:-1], poses[1:])
    xs = AdditiveEulerMotion()(pose_to_state(poses[:-1]), u)
    assert np.allclose(state_to_pose(xs), poses[1:], atol=1e-10)
    # with roll and pitch the Euler-angle sum differs from the rigid composition
    tilted = state_to_pose(random_vehicles(rng, 30))
    u = odometry_increment(tilted[:-1], tilted[1:])
    xs = AdditiveEulerMotion()(pose_to_state(tilted[:-1]), u)
    err = rotation_angle(np.swapaxes(state_to_pose(xs)[:, :3, :3], -1, -2) @ tilted[1:, :3, :3])
    assert err.max() > 1e-3


def test_euler_angles_are_wrapped():
    x = np.array([0, 0, 0, 0.0, 0.0, 3.0])
    u = np.array([1.0, 0, 0, 0, 0, 0.5])
    for model in (SE3Motion(), AdditiveEulerMotion()):
        out = model(x, u)
        assert -np.pi <= out[5] < np.pi
        assert np.isclose(out[5], 3.5 - 2 * np.pi)


@pytest.mark.parametrize("which", ["observation", "augmentation", "motion"])
def test_analytic_jacobians_match_finite_differences(which):
    rng = np.random.default_rng(5)
    xv, m = random_vehicles(rng, 1)[0], random_planes(rng, 1)[0]
    xv[5] = 0.4  # away from the wrap-around
    if which == "observation":
        model, second = PlaneObservation(), m
    elif which == "augmentation":
        model, second = PlaneAugmentation(), m
    else:
        model, second = AdditiveEulerMotion(), np.array([0.5, 0.1, 0.0, 0.01, -0.02, 0.1])
    Ja, Jb = model.jacobian(xv, second)
    assert np.allclose(Ja, numeric_jacobian(lambda v: model(v, second), xv), atol=1e-6)
    assert np.allclose(Jb, numeric_jacobian(lambda v: model(xv, v), second), atol=1e-6)


def test_normalization_keeps_unit_norm_and_a_positive_definite_covariance():
    rng = np.random.default_rng(6)
    m = random_planes(rng, 1)[0] * 1.3
    J = normalization_jacobian(m)
    assert np.allclose(J, numeric_jacobian(normalize_plane, m), atol=1e-6)
    A = rng.normal(size=(10, 10))
    P = A @ A.T * 1e-2
    x = np.concatenate([rng.normal(size=6), m])
    x2, P2 = normalize_landmark_block(x.copy(), P.copy(), 6)
    assert np.isclose(np.linalg.norm(x2[6:9]), 1.0)
    assert np.allclose(P2, P2.T)
    np.linalg.cholesky(P2)  # positive definite thanks to the radial floor
    nh = x2[6:9]
    assert nh @ P2[6:9, 6:9] @ nh < 1e-10  # almost no variance left along the normal


def test_plane_measurement_noise_is_positive_definite_from_a_rank3_fit():
    n = np.array([0.0, 0.0, 1.0])
    T = tangent_basis(n)
    C = np.zeros((4, 4))
    C[:3, :3] = 1e-6 * T @ T.T  # rank-2 normal part
    C[3, 3] = 1e-6
    assert np.linalg.matrix_rank(C) == 3
    R = plane_measurement_noise(C, inflation=2.0)
    np.linalg.cholesky(R)
    assert R[3, 3] > 4e-6


def test_tangent_basis_is_orthonormal_and_orthogonal_to_the_normal():
    rng = np.random.default_rng(7)
    n = random_planes(rng, 100)[:, :3]
    B = tangent_basis(n)
    assert np.allclose(np.swapaxes(B, -1, -2) @ B, np.eye(2), atol=1e-12)
    assert np.allclose(np.einsum("ni,nij->nj", n, B), 0.0, atol=1e-12)


def test_transfer_extent_is_a_rigid_motion_and_rotates_the_scatter_on_both_sides():
    rng = np.random.default_rng(8)
    xv = random_vehicles(rng, 1)[0]
    pts = rng.normal(size=(500, 3)) * [3.0, 1.0, 0.01]
    G, C = pts.mean(0), np.cov(pts.T)
    Gw, Cw, Hw = transfer_extent(xv, G, C, pts[:5])
    R, p = rpy_to_matrix(xv[3:]), xv[:3]
    pw = pts @ R.T + p
    assert np.allclose(Gw, pw.mean(0))
    assert np.allclose(Cw, np.cov(pw.T))
    assert np.allclose(Hw, pw[:5])
