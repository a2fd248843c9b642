"""2D models (eqs 27-29): values, wrapping, vectorization and analytic jacobians."""

from __future__ import annotations

import numpy as np
import pytest

from sigmaslam.errors import ParameterError
from sigmaslam.slam.models2d import Bicycle, RangeBearing, RangeBearingInverse, RelativeOdometry, Unicycle


def numeric_jacobian(f, x, eps=1e-6):
    """Central differences of f at x (1-D), shape (k, n)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.stack(cols, axis=-1)


MOTIONS = [
    (Bicycle(wheelbase=4.0, dt=0.05), np.array([2.0, 0.3])),
    (Unicycle(dt=0.1), np.array([1.5, -0.4])),
    (RelativeOdometry(), np.array([0.3, -0.1, 0.05])),
]


def test_bicycle_matches_eq27():
    m = Bicycle(wheelbase=4.0, dt=0.05)
    xv = np.array([1.0, 2.0, 0.5])
    V, g = 2.0, 0.2
    out = m(xv, [V, g])
    expected = [1.0 + V * 0.05 * np.cos(g + 0.5), 2.0 + V * 0.05 * np.sin(g + 0.5),
                0.5 + V * 0.05 * np.sin(g) / 4.0]
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)


def test_relative_odometry_moves_in_robot_frame():
    m = RelativeOdometry()
    out = m([1.0, 1.0, np.pi / 2], [1.0, 0.0, 0.1])  # forward while facing +y
    np.testing.assert_allclose(out, [1.0, 2.0, np.pi / 2 + 0.1], atol=1e-12)


def test_unicycle_straight_and_turning():
    m = Unicycle(dt=0.5)
    np.testing.assert_allclose(m([0.0, 0.0, 0.0], [2.0, 0.0]), [1.0, 0.0, 0.0], atol=1e-15)
    out = m.with_dt(1.0)([0.0, 0.0, 0.0], [1.0, 0.2])
    np.testing.assert_allclose(out, [np.cos(0.1), np.sin(0.1), 0.2], atol=1e-15)
    with pytest.raises(ParameterError):
        Unicycle(dt=-1.0)
    with pytest.raises(ParameterError):
        Bicycle(wheelbase=0.0)


@pytest.mark.parametrize(("model", "u"), MOTIONS)
def test_motion_jacobians_match_finite_differences(model, u):
    xv = np.array([3.0, -2.0, 2.9])
    Jx, Ju = model.jacobian(xv, u)
    np.testing.assert_allclose(Jx, numeric_jacobian(lambda x: model(x, u), xv), atol=1e-8)
    np.testing.assert_allclose(Ju, numeric_jacobian(lambda uu: model(xv, uu), u), atol=1e-8)


@pytest.mark.parametrize(("model", "u"), MOTIONS)
def test_motion_vectorized_over_leading_axes(model, u):
    rng = np.random.default_rng(1)
    xv = rng.normal(size=(4, 7, 3))
    us = u + 0.1 * rng.normal(size=(4, 7, u.size))
    out = model(xv, us)
    assert out.shape == (4, 7, 3)
    np.testing.assert_allclose(out[2, 5], model(xv[2, 5], us[2, 5]))
    Jx, Ju = model.jacobian(xv, us)
    assert Jx.shape == (4, 7, 3, 3) and Ju.shape == (4, 7, 3, u.size)
    np.testing.assert_allclose(Jx[1, 3], model.jacobian(xv[1, 3], us[1, 3])[0])


@pytest.mark.parametrize(("model", "u"), MOTIONS)
def test_heading_continuous_then_normalized(model, u):
    xv = np.array([0.0, 0.0, np.pi - 1e-4])
    uu = u.copy()
    if isinstance(model, RelativeOdometry):
        uu[2] = 0.01
    elif isinstance(model, Unicycle):
        uu[1] = 0.1
    else:
        uu[1] = 0.3
    out = model(xv, uu)
    assert out[2] > np.pi  # continuous with the input, safe for sigma-point averaging
    wrapped = model.normalize(out)
    assert -np.pi <= wrapped[2] < -np.pi + 0.1
    np.testing.assert_allclose(wrapped[:2], out[:2])


def test_range_bearing_values_and_wrapping():
    h = RangeBearing()
    z = h([1.0, 1.0, np.pi / 2], [1.0, 4.0])
    np.testing.assert_allclose(z, [3.0, 0.0], atol=1e-15)
    # landmark straight behind a vehicle facing +x: bearing ±π, always inside [-π, π)
    z = h([0.0, 0.0, 0.0], [-2.0, 1e-12])
    assert -np.pi <= z[1] < np.pi and abs(abs(z[1]) - np.pi) < 1e-9
    # residual across the ±π cut is small, not 2π
    d = h.residual(np.array([1.0, np.pi - 0.01]), np.array([1.0, -np.pi + 0.01]))
    np.testing.assert_allclose(d, [0.0, -0.02], atol=1e-12)
    n = h.normalize(np.array([[1.0, 3 * np.pi / 2]]))
    np.testing.assert_allclose(n, [[1.0, -np.pi / 2]])


def test_range_bearing_jacobian_and_batch():
    h = RangeBearing()
    xv = np.array([1.0, -2.0, 0.7])
    xm = np.array([6.0, 3.0])
    Hv, Hm = h.jacobian(xv, xm)
    np.testing.assert_allclose(Hv, numeric_jacobian(lambda x: h(x, xm), xv), atol=1e-8)
    np.testing.assert_allclose(Hm, numeric_jacobian(lambda m: h(xv, m), xm), atol=1e-8)
    rng = np.random.default_rng(2)
    X = rng.normal(size=(5, 3))
    M = rng.normal(size=(5, 6, 2)) * 10
    Z = h(X[:, None, :], M)
    assert Z.shape == (5, 6, 2)
    np.testing.assert_allclose(Z[3, 4], h(X[3], M[3, 4]))


def test_inverse_is_inverse_of_range_bearing():
    h, g = RangeBearing(), RangeBearingInverse()
    rng = np.random.default_rng(3)
    xv = np.column_stack([rng.normal(size=50) * 5, rng.normal(size=50) * 5, rng.uniform(-np.pi, np.pi, 50)])
    z = np.column_stack([rng.uniform(1, 30, 50), rng.uniform(-np.pi, np.pi, 50)])
    xm = g(xv, z)
    np.testing.assert_allclose(h.residual(h(xv, xm), z), 0.0, atol=1e-10)
    Gv, Gz = g.jacobian(xv[0], z[0])
    np.testing.assert_allclose(Gv, numeric_jacobian(lambda x: g(x, z[0]), xv[0]), atol=1e-8)
    np.testing.assert_allclose(Gz, numeric_jacobian(lambda zz: g(xv[0], zz), z[0]), atol=1e-8)


def test_model_sizes():
    assert (Bicycle.state_size, Bicycle.control_size, Bicycle.angle_indices) == (3, 2, (2,))
    assert RelativeOdometry.control_size == 3
    assert (RangeBearing.landmark_size, RangeBearing.measurement_size) == (2, 2)
    assert (RangeBearingInverse.landmark_size, RangeBearingInverse.measurement_size) == (2, 2)
