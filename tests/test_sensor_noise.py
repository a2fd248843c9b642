"""Plane noise from the sensor (issue 12 item 3): per-point noise models and the weighted plane fit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sigmaslam.cli.configs import RunConfig
from sigmaslam.config import apply, parse_params
from sigmaslam.datasets.sensor import (
    KINECT_DEPTH_K,
    DepthCameraNoise,
    LidarNoise,
    SensorSettings,
    sensor_from_world_json,
)
from sigmaslam.datasets.uos import UosDataset, write_points, write_pose
from sigmaslam.errors import ParameterError
from sigmaslam.features.extract import ExtractionSettings, PlaneExtractor, extract_planes, segment_features
from sigmaslam.features.fit import (
    adjusted_planes,
    fit_planes_labelled,
    fit_planes_weighted,
    noise_scatter,
    orient_toward_origin,
    plane_covariance,
    plane_covariance_heteroscedastic,
)
from sigmaslam.features.noise import RangeNoise
from sigmaslam.slam.planes import tangent_basis

MODELS = [LidarNoise(0.02, np.deg2rad(0.1)), DepthCameraNoise(KINECT_DEPTH_K, 0.5, 518.0, 519.0)]


@pytest.mark.parametrize("model", MODELS, ids=["lidar", "depth"])
def test_normal_variance_is_the_point_covariance_along_the_normal(model):
    rng = np.random.default_rng(1)
    p = rng.uniform([0.5, -3, -2], [6.0, 3, 2], (200, 3))
    n = rng.standard_normal((200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    Sigma = model.point_covariance(p)
    want = np.einsum("ni,nij,nj->n", n, Sigma, n)
    np.testing.assert_allclose(model.normal_variance(p, n), want, rtol=1e-12, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(Sigma) > -1e-15)


def test_depth_noise_is_k_z_squared_along_the_axis_and_lidar_range_noise_along_the_beam():
    cam = DepthCameraNoise(KINECT_DEPTH_K, 0.0)
    z = np.array([1.0, 2.0, 5.0])
    p = np.column_stack([z, 0 * z, 0 * z])
    sigma = np.sqrt(cam.normal_variance(p, np.tile([1.0, 0, 0], (3, 1))))
    np.testing.assert_allclose(sigma, KINECT_DEPTH_K * z**2)
    # Khoshelham & Elberink's model: 1.4 mm at 1 m, 3.6 cm at 5 m
    assert 1.3e-3 < KINECT_DEPTH_K < 1.5e-3
    lidar = LidarNoise(0.03, 0.0)
    q = np.array([[10.0, 0.0, -1.0]])
    u = q / np.linalg.norm(q)
    up = np.array([[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(lidar.normal_variance(q, up), (0.03 * u[0, 2]) ** 2)  # a grazing beam


def test_weighted_fit_with_equal_variances_is_the_plain_fit_covariance():
    rng = np.random.default_rng(2)
    p = np.column_stack([3.0 + 0.01 * rng.standard_normal(500), rng.uniform(-2, 2, 500),
                         rng.uniform(-1, 1, 500)])
    lab = np.zeros(500, dtype=np.int64)
    plain = fit_planes_labelled(p, lab, 1)
    w = fit_planes_weighted(p, lab, 1, np.full(500, 0.01**2), flatness_probability=1 - 1e-12)
    assert abs(abs(w.normal[0] @ plain.normal[0]) - 1.0) < 1e-12
    np.testing.assert_allclose(w.covariance[0], plane_covariance(plain, 0.01**2)[0], rtol=1e-8, atol=1e-16)


def test_weighted_plane_covariance_matches_monte_carlo_with_growing_noise():
    """2000 noisy copies of a plane seen by a depth camera (σ_z = k z², z from 1 to 4.5 m), all
    fitted at once as 2000 labels: the sample variances of the tangent normal components and of d
    agree with the predicted ones within 5 standard errors of a variance estimate, 5·√(2/(n−1))."""
    rng = np.random.default_rng(3)
    cam = DepthCameraNoise(KINECT_DEPTH_K, 0.0)
    N, runs = 300, 2000
    # the floor 0.5 m below a forward-looking camera
    z = rng.uniform(1.0, 4.5, N)
    y = rng.uniform(-0.5, 0.5, N) * z
    base = np.column_stack([z, y, np.full(N, -0.5)])
    up = np.tile([0.0, 0.0, 1.0], (N, 1))
    s = np.sqrt(cam.normal_variance(base, up))
    noise = rng.standard_normal((runs, N))
    ray = base / base[:, :1]   # the point moves along its ray with the depth error k z² ε
    pts = base[None] + (KINECT_DEPTH_K * z**2 * noise)[..., None] * ray[None]
    lab = np.repeat(np.arange(runs), N)
    fit = fit_planes_weighted(pts.reshape(-1, 3), lab, runs, np.tile(s**2, runs))
    B = np.zeros((4, 3))
    B[:3, :2] = tangent_basis(np.array([0.0, 0.0, 1.0]))
    B[3, 2] = 1.0
    est = np.column_stack([fit.normal, fit.d]) @ B
    predicted = np.einsum("ki,mkl,lj->mij", B, fit.covariance, B).mean(axis=0)
    ratio = np.var(est, axis=0, ddof=1) / np.diag(predicted)
    assert np.all(np.abs(ratio - 1.0) < 5.0 * np.sqrt(2.0 / (runs - 1))), ratio
    # flat at the model's noise: the flatness test leaves (almost) every plane alone
    assert np.mean(fit.noise_scale == 1.0) > 0.99


def test_a_bent_surface_gets_the_covariance_its_residuals_show():
    rng = np.random.default_rng(4)
    lidar = LidarNoise(0.01, 0.0)
    u, v = rng.uniform(-3, 3, 2000), rng.uniform(-3, 3, 2000)
    bent = np.column_stack([u, v, -1.0 + 0.02 * (u**2 + v**2) + 0.01 * rng.standard_normal(2000)])
    lab = np.zeros(2000, dtype=np.int64)
    s2 = lidar.normal_variance(bent, np.tile([0.0, 0.0, 1.0], (2000, 1)))
    fit = fit_planes_weighted(bent, lab, 1, s2)
    assert fit.noise_scale[0] > 2.0
    np.testing.assert_allclose(fit.noise_scale[0], fit.chi2[0] / fit.dof[0])
    unscaled = fit_planes_weighted(bent, lab, 1, s2 * fit.noise_scale[0], flatness_probability=1 - 1e-12)
    np.testing.assert_allclose(fit.covariance[0], unscaled.covariance[0], rtol=1e-6, atol=1e-18)


def test_extractor_uses_the_declared_sensor_unless_told_otherwise():
    rng = np.random.default_rng(5)
    rows, cols = 40, 50
    yy, zz = np.meshgrid(np.linspace(-1.5, 1.5, cols), np.linspace(-1.0, 1.0, rows))
    p = np.column_stack([np.full(rows * cols, 3.0), yy.ravel(), zz.ravel()])
    cam = DepthCameraNoise(KINECT_DEPTH_K, 0.0)
    p[:, 0] += KINECT_DEPTH_K * 9.0 * rng.standard_normal(len(p))
    with_model = extract_planes(p, (rows, cols), None, sensor=cam)
    without = extract_planes(p, (rows, cols), None)
    assert len(with_model) == len(without) == 1
    assert with_model[0].noise_scale == 1.0 and np.isnan(without[0].noise_scale)
    # σ_d of a fronto-parallel wall: σ_z(3 m)/√N
    want = KINECT_DEPTH_K * 9.0 / np.sqrt(with_model[0].n_points)
    assert abs(np.sqrt(with_model[0].covariance[3, 3]) / want - 1.0) < 0.02

    class FakeScan:
        points, grid_shape, valid, sensor = p, (rows, cols), None, cam

    declared = PlaneExtractor().extract(FakeScan())[0]
    overridden = PlaneExtractor(sensor=SensorSettings(model="residuals").resolve).extract(FakeScan())[0]
    assert declared.noise_scale == 1.0 and np.isnan(overridden.noise_scale)


def test_worlds_declare_their_sensor(tmp_path):
    assert sensor_from_world_json({"range_noise": 0.025, "sweeps": 150}) == LidarNoise(0.025, 0.0)
    hall = sensor_from_world_json({"type": "depth camera", "depth_noise_k": 0.001425, "fx": 577.0,
                                   "fy": 579.0})
    assert hall == DepthCameraNoise(0.001425, 0.0, 577.0, 579.0)
    limited = sensor_from_world_json({"type": "depth camera", "depth_noise_k": 0.001425, "max_depth": 5.0})
    assert limited.max_depth == 5.0 and hall.uncensored_depth() is None
    assert limited.uncensored_depth() == pytest.approx(5.0 - 3.0 * 0.001425 * 25.0, rel=1e-15)
    assert sensor_from_world_json({"type": "unknown"}) is None
    write_points(tmp_path / "scan000.3d", np.array([[100.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0, 0, 100.0]]))
    write_pose(tmp_path / "scan000.pose", np.eye(4))
    assert UosDataset(tmp_path)[0].sensor is None
    (tmp_path / "world.json").write_text(json.dumps({"scanner": {"range_noise": 0.03}}))
    assert UosDataset(tmp_path)[0].sensor == LidarNoise(0.03, 0.0)


def test_sensor_settings_in_the_run_configuration():
    config = apply(RunConfig(), parse_params(["sensor.model=lidar", "sensor.range_sigma=0.05"]), "--param")
    assert config.sensor.resolve(DepthCameraNoise()) == LidarNoise(0.05, 0.0)
    assert RunConfig().sensor.resolve(DepthCameraNoise()) == DepthCameraNoise()
    assert not RunConfig().sensor.adjusted_fit
    adjusted = apply(RunConfig(), parse_params(["sensor.adjusted_fit=true"]), "--param")
    assert adjusted.extractor().__self__.adjust
    assert SensorSettings(model="residuals").resolve(LidarNoise(0.02)) is None
    with pytest.raises(ParameterError):
        SensorSettings(model="sonar")
    with pytest.raises(ParameterError):
        SensorSettings(model="lidar", range_sigma=-1.0)


def test_plain_fit_covariance_under_heteroscedastic_noise_matches_monte_carlo():
    """The sandwich covariance of the unweighted fit: the plain formula when all variances are equal
    (to round-off), and the Monte Carlo spread of 2000 fits with noise growing 11× across the plane
    within 5 standard errors of a variance estimate."""
    rng = np.random.default_rng(6)
    N, runs = 300, 2000
    base = np.column_stack([np.full(N, 3.0), rng.uniform(-2, 2, N), rng.uniform(-1, 1, N)])
    lab = np.zeros(N, dtype=np.int64)
    noisy = base + [0.01, 0, 0] * rng.standard_normal((N, 1))
    f = orient_toward_origin(fit_planes_labelled(noisy, lab, 1))
    cov, _ = plane_covariance_heteroscedastic(noisy, lab, f, np.full(N, 1e-4), 1 - 1e-12)
    np.testing.assert_allclose(cov[0], plane_covariance(f, 1e-4)[0], atol=1e-12 * np.abs(cov[0]).max())
    sd = 0.002 + 0.02 * (base[:, 1] + 2) / 4
    pts = np.repeat(base[None], runs, axis=0)
    pts[..., 0] += sd * rng.standard_normal((runs, N))
    labels = np.repeat(np.arange(runs), N)
    fits = orient_toward_origin(fit_planes_labelled(pts.reshape(-1, 3), labels, runs))
    C, scale = plane_covariance_heteroscedastic(pts.reshape(-1, 3), labels, fits, np.tile(sd**2, runs))
    B = np.zeros((4, 3))
    B[:3, :2] = tangent_basis(np.array([1.0, 0.0, 0.0]))
    B[3, 2] = 1.0
    est = np.column_stack([fits.normal, fits.d]) @ B
    predicted = np.einsum("ki,mkl,lj->mij", B, C, B).mean(axis=0)
    ratio = np.var(est, axis=0, ddof=1) / np.diag(predicted)
    assert np.all(np.abs(ratio - 1.0) < 5.0 * np.sqrt(2.0 / (runs - 1))), ratio
    assert np.mean(scale == 1.0) > 0.99


def _oblique_wall(rng: np.random.Generator, n: int, z_far: float) -> np.ndarray:
    """Points of the wall y = −2 m (normal +y) seen by a forward camera at 60-70° incidence, true
    depths 3.6 m to ``z_far``, heights −0.5 to 1.4 m: the hall's walls near the image's edge."""
    z = rng.uniform(3.6, z_far, n)
    return np.column_stack([z, np.full(n, -2.0), rng.uniform(-0.5, 1.4, n)])


def _depth_noise(base: np.ndarray, runs: int, rng: np.random.Generator) -> np.ndarray:
    """``runs`` noisy copies ``(runs, N, 3)``: each point moves along its ray by ``k z² ε``."""
    ray = base / base[:, :1]
    eps = rng.standard_normal((runs, len(base)))
    return base[None] + (KINECT_DEPTH_K * base[:, 0] ** 2 * eps)[..., None] * ray[None]


def _tangent_errors(normal: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``[n, d] − [n_true, d_true]`` on the tangent basis of the true wall ``(0, 1, 0), 2``."""
    B = np.zeros((4, 3))
    B[:3, :2] = tangent_basis(np.array([0.0, 1.0, 0.0]))
    B[3, 2] = 1.0
    return (np.column_stack([normal, d]) - [0.0, 1.0, 0.0, 2.0]) @ B


def test_adjusted_fit_removes_the_tilt_of_depth_errors_along_oblique_rays():
    """2000 noisy copies of an oblique wall (700 points): the plain fit's normal is tilted by several
    of its own standard deviations (errors along the rays have a share in the wall's tangent, so the
    noise scatter has cross terms with the normal), the adjusted fit's mean error is within 4
    standard errors of zero, and its spread is the predicted covariance within 5 standard errors of
    a variance estimate."""
    rng = np.random.default_rng(12)
    cam = DepthCameraNoise(KINECT_DEPTH_K, 0.0)
    N, runs = 700, 2000
    base = _oblique_wall(rng, N, 4.9)
    pts = _depth_noise(base, runs, rng).reshape(-1, 3)
    lab = np.repeat(np.arange(runs), N)
    plain = orient_toward_origin(fit_planes_labelled(pts, lab, runs))
    noise = noise_scatter(cam.point_covariance(pts), lab, runs)
    adjusted = orient_toward_origin(adjusted_planes(plain, noise))
    s2 = cam.normal_variance(pts, np.take(adjusted.normal, lab, axis=0))
    C, _ = plane_covariance_heteroscedastic(pts, lab, adjusted, s2)
    B = np.zeros((4, 3))
    B[:3, :2] = tangent_basis(np.array([0.0, 1.0, 0.0]))
    B[3, 2] = 1.0
    predicted = np.einsum("ki,mkl,lj->mij", B, C, B).mean(axis=0)
    sd = np.sqrt(np.diag(predicted))
    e_plain = _tangent_errors(plain.normal, plain.d)
    e_adj = _tangent_errors(adjusted.normal, adjusted.d)
    se = np.std(e_adj, axis=0, ddof=1) / np.sqrt(runs)
    assert np.max(np.abs(e_plain.mean(axis=0)) / sd) > 1.0      # the plain fit's bias, in its own σ
    assert np.all(np.abs(e_adj.mean(axis=0)) < 4.0 * se), e_adj.mean(axis=0) / se
    ratio = np.var(e_adj, axis=0, ddof=1) / np.diag(predicted)
    assert np.all(np.abs(ratio - 1.0) < 5.0 * np.sqrt(2.0 / (runs - 1))), ratio


def test_planes_are_fitted_on_the_pixels_the_depth_limit_does_not_censor():
    """A wall that runs past the camera's 5 m limit, pixels dropped where the *measured* depth is
    beyond it (as the hall's camera does): the extractor's planes (400 copies, one segment each)
    have a mean error within 4 standard errors of zero with the limit declared; without it the
    censored errors near 5 m (pulled toward the camera) bias the fit."""
    rng = np.random.default_rng(13)
    N, runs = 900, 400
    base = _oblique_wall(rng, N, 5.3)
    noisy = _depth_noise(base, runs, rng)
    kept = noisy[..., 0] <= 5.0
    pts = noisy[kept]
    lab = np.repeat(np.arange(runs), N).reshape(runs, N)[kept]
    params = ExtractionSettings(min_points=3, min_area=0.0, min_width=0.0, max_rms_factor=1e6)
    noise = RangeNoise.given(pts, 0.05, 0.0, 1e-3)
    errors = {}
    for limit in (5.0, None):
        sensor = DepthCameraNoise(KINECT_DEPTH_K, 0.0, max_depth=limit)
        planes = segment_features(pts, lab, noise, params, sensor=sensor, adjust=True)
        assert len(planes) == runs
        errors[limit] = _tangent_errors(np.array([p.normal for p in planes]), np.array([p.d for p in planes]))
    se = np.std(errors[5.0], axis=0, ddof=1) / np.sqrt(runs)
    assert np.all(np.abs(errors[5.0].mean(axis=0)) < 4.0 * se), errors[5.0].mean(axis=0) / se
    assert np.max(np.abs(errors[None].mean(axis=0)) / se) > 4.0
