"""Odometry increments and dead reckoning (sigmaslam.geometry) and the campus odometry error model."""

from __future__ import annotations

import numpy as np

from sigmaslam.datasets.odometry_errors import OdometryErrorModel
from sigmaslam.geometry import integrate_increments, make_pose, odometry_increments, rpy_to_matrix


def _path(n: int = 50) -> np.ndarray:
    rng = np.random.default_rng(4)
    rpy = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)
    return make_pose(rpy_to_matrix(rpy), np.cumsum(rng.normal(0, 0.4, (n, 3)), axis=0))


def test_increments_reproduce_the_poses():
    T = _path()
    U = odometry_increments(T)
    assert U.shape == (49, 4, 4)
    np.testing.assert_allclose(integrate_increments(T[0], U), T, atol=1e-12)
    # an increment is the motion in the previous frame
    np.testing.assert_allclose(T[3] @ U[3], T[4], atol=1e-12)


def test_error_model_is_biased_and_heavy_tailed():
    T = _path(2000)
    U = odometry_increments(T)
    model = OdometryErrorModel(slip_rate=0.0)
    noisy = model.corrupt(U, np.random.default_rng(0))
    d_true = np.linalg.norm(U[:, :3, 3], axis=1)
    d_odo = np.linalg.norm(noisy[:, :3, 3], axis=1)
    assert abs(np.median(d_odo / d_true) - (1 + model.scale_bias)) < 0.01  # the scale bias
    err = noisy[:, :3, 3] - (1 + model.scale_bias) * U[:, :3, 3]
    z = err[:, 0] / model.translation_noise
    kurtosis = np.mean((z - z.mean()) ** 4) / np.var(z) ** 2
    assert kurtosis > 4.0  # Student-t with 3 dof: far heavier tails than a Gaussian's 3
    assert model.corrupt(U, np.random.default_rng(0)).tobytes() == noisy.tobytes()
