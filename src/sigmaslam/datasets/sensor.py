"""Sensor noise models: the covariance of each measured point, and its variance along a surface normal.

A scan's points are not equally accurate, and how they are not depends on the sensor:

* **Lidar** (:class:`LidarNoise`): a point ``p = r u`` (range r along the unit beam u) has range
  noise ``σ_r`` along the beam and beam-angle noise ``σ_θ`` (each of two directions across it), so

      Σ_p = σ_r² u uᵀ + (r σ_θ)² (I − u uᵀ).

* **Depth camera** (:class:`DepthCameraNoise`, structured light like the Kinect v1): the camera
  measures the depth z along the optical axis (sigmaslam's sensor x axis) with
  ``σ_z = k z²`` (Khoshelham & Elberink 2012, "Accuracy and Resolution of Kinect Depth Data for
  Indoor Mapping Applications", Sensors 12(2):1437, their eq 13 with ``m/(f b) = 2.85e-5 cm⁻¹``
  and a disparity noise of 1/2 pixel: ``k = 1.425e-3 m⁻¹``, :data:`KINECT_DEPTH_K`). The point
  ``p = z q`` (``q = p / z``, the pixel's ray scaled to unit depth) moves along ``q`` with depth
  noise and across the image plane with the pixel noise ``σ_px``: a shift of one pixel moves the
  point by ``z / f`` (``f_x`` along the sensor's y axis, ``f_y`` along its z axis), so

      Σ_p = σ_z² q qᵀ + (z σ_px)² (e_y e_yᵀ / f_x² + e_z e_zᵀ / f_y²).

  k = 1.425e-3 m⁻¹ gives 1.4 mm at 1 m, 2.3 cm at 4 m and 3.6 cm at 5 m; the paper's abstract
  reports "up to about 4 cm at the maximum range" (5 m) from its measurements, the theoretical
  model is used here because it is the one given as a formula.

A plane's covariance needs only the variance of each point along the plane's normal,
``σ_n(p)² = nᵀ Σ_p n`` (:meth:`normal_variance`), computed in closed form for all points at once.

The dataset says which sensor recorded it (the synthetic worlds in ``world.json``, a depth-image
folder by being one); the configuration's ``[sensor]`` section (:class:`SensorSettings`) can
override it or give one where the dataset does not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError

Array = NDArray[np.float64]

#: Khoshelham & Elberink (2012): σ_z = k z² with k = m/(f b) · σ_d' = 2.85e-5 cm⁻¹ · 0.5 px, in m⁻¹
KINECT_DEPTH_K = 2.85e-5 * 0.5 * 100.0
#: pixel noise of a depth camera's back-projection across the image (pixels): half a pixel, the
#: disparity noise of the same model, taken as the lateral noise too
DEPTH_PIXEL_SIGMA = 0.5
#: the Kinect's focal length (pixels, 640 × 480), used when a depth sensor's intrinsics are unknown
KINECT_FOCAL = 525.0
#: a depth camera's pixels whose true depth is within this many σ_z of ``max_depth`` are left out of
#: the plane fits: their measured depths were kept only when the error pulled them inside the limit
CENSORED_SIGMAS = 3.0
#: the sensor models by name (``[sensor] model``)
SENSOR_MODELS = ("dataset", "lidar", "depth_camera", "residuals")


def _positive(value: float, name: str, zero_ok: bool = False) -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0.0 or (v == 0.0 and not zero_ok):
        kind = "non-negative" if zero_ok else "positive"
        raise ParameterError(f"{name} must be a {kind} number, got {value}")
    return v


@dataclass(frozen=True)
class LidarNoise:
    """Lidar point noise: ``σ_r`` (m) along the beam, ``σ_θ`` (rad) beam angle across it."""

    range_sigma: float
    angle_sigma: float = 0.0
    kind = "lidar"

    def __post_init__(self) -> None:
        _positive(self.range_sigma, "lidar range_sigma")
        _positive(self.angle_sigma, "lidar angle_sigma", zero_ok=True)

    def point_covariance(self, points: ArrayLike) -> Array:
        """``Σ_p = σ_r² u uᵀ + (r σ_θ)² (I − u uᵀ)`` of points ``(N, 3)``: ``(N, 3, 3)``."""
        p = np.asarray(points, dtype=float)
        r = np.linalg.norm(p, axis=-1)
        u = p / np.maximum(r, 1e-12)[..., None]
        uu = u[..., :, None] * u[..., None, :]
        lat = (r * self.angle_sigma) ** 2
        return self.range_sigma**2 * uu + lat[..., None, None] * (np.eye(3) - uu)

    def normal_variance(self, points: ArrayLike, normals: ArrayLike) -> Array:
        """``nᵀ Σ_p n = σ_r² c² + (r σ_θ)² (1 − c²)`` with ``c = nᵀu``, per point: ``(N,)``."""
        p = np.asarray(points, dtype=float)
        n = np.asarray(normals, dtype=float)
        r2 = np.einsum("...i,...i->...", p, p)
        c2 = np.einsum("...i,...i->...", n, p) ** 2 / np.maximum(r2, 1e-24)
        return self.range_sigma**2 * c2 + r2 * self.angle_sigma**2 * (1.0 - c2)

    def to_dict(self) -> dict:
        return {"model": self.kind, "range_sigma": self.range_sigma, "angle_sigma": self.angle_sigma}


@dataclass(frozen=True)
class DepthCameraNoise:
    """Depth-camera point noise: ``σ_z = k z²`` along the pixel's ray, ``σ_px`` pixels across it.

    The depth z is the sensor-frame x coordinate (the optical axis); ``fx`` is the focal length in
    pixels of the image's horizontal axis (sensor y), ``fy`` of its vertical axis (sensor z).
    ``max_depth`` (m, None when unknown): the camera drops the pixels whose *measured* depth exceeds
    it, so near it the kept depths are censored (their errors are biased toward the camera); the
    extractor then fits each plane only on the pixels that plane puts well inside the limit
    (:data:`CENSORED_SIGMAS`, :func:`sigmaslam.features.extract.segment_features`).
    """

    depth_k: float = KINECT_DEPTH_K
    pixel_sigma: float = DEPTH_PIXEL_SIGMA
    fx: float = KINECT_FOCAL
    fy: float = KINECT_FOCAL
    max_depth: float | None = None
    kind = "depth_camera"

    def __post_init__(self) -> None:
        _positive(self.depth_k, "depth camera depth_k")
        _positive(self.pixel_sigma, "depth camera pixel_sigma", zero_ok=True)
        _positive(self.fx, "depth camera fx")
        _positive(self.fy, "depth camera fy")
        if self.max_depth is not None:
            _positive(self.max_depth, "depth camera max_depth")

    def uncensored_depth(self) -> float | None:
        """The largest true depth whose measured depth is kept with probability ≥ Φ(3) (m):
        ``max_depth − 3 k max_depth²`` (:data:`CENSORED_SIGMAS`); None without ``max_depth``."""
        if self.max_depth is None:
            return None
        return self.max_depth - CENSORED_SIGMAS * self.depth_k * self.max_depth**2

    def point_covariance(self, points: ArrayLike) -> Array:
        """``Σ_p = σ_z² q qᵀ + (z σ_px)² diag(0, 1/f_x², 1/f_y²)`` of points ``(N, 3)``: ``(N, 3, 3)``."""
        p = np.asarray(points, dtype=float)
        z = p[..., 0]
        q = p / np.where(z > 0, z, 1.0)[..., None]
        sz2 = (self.depth_k * z**2) ** 2
        lat = np.zeros((*p.shape[:-1], 3, 3))
        lat[..., 1, 1] = (z * self.pixel_sigma / self.fx) ** 2
        lat[..., 2, 2] = (z * self.pixel_sigma / self.fy) ** 2
        return sz2[..., None, None] * (q[..., :, None] * q[..., None, :]) + lat

    def normal_variance(self, points: ArrayLike, normals: ArrayLike) -> Array:
        """``nᵀ Σ_p n = σ_z² (nᵀq)² + (z σ_px)² (n_y²/f_x² + n_z²/f_y²)`` per point: ``(N,)``."""
        p = np.asarray(points, dtype=float)
        n = np.asarray(normals, dtype=float)
        z = p[..., 0]
        nq = np.einsum("...i,...i->...", n, p) / np.where(z > 0, z, 1.0)
        lateral = (z * self.pixel_sigma) ** 2 * (n[..., 1] ** 2 / self.fx**2 + n[..., 2] ** 2 / self.fy**2)
        return (self.depth_k * z**2) ** 2 * nq**2 + lateral

    def to_dict(self) -> dict:
        return {"model": self.kind, "depth_k": self.depth_k, "pixel_sigma": self.pixel_sigma,
                "fx": self.fx, "fy": self.fy, "max_depth": self.max_depth}


SensorNoise = LidarNoise | DepthCameraNoise


def sensor_from_world_json(scanner: dict) -> SensorNoise | None:
    """The noise model of a synthetic world's ``world.json`` ``"scanner"`` entry (None when unknown).

    The campus's rotating laser and the urban lidar have Gaussian range noise ``range_noise`` and no
    beam-angle noise; the hall's depth camera ``σ_z = depth_noise_k z²``, no lateral noise, and its
    ``max_depth`` (the simulator drops measured depths beyond it).
    """
    if not isinstance(scanner, dict):
        return None
    if scanner.get("type") == "depth camera" and "depth_noise_k" in scanner:
        fx, fy = float(scanner.get("fx", KINECT_FOCAL)), float(scanner.get("fy", KINECT_FOCAL))
        limit = scanner.get("max_depth")
        return DepthCameraNoise(float(scanner["depth_noise_k"]), 0.0, fx, fy,
                                None if limit is None else float(limit))
    if "range_noise" in scanner:
        return LidarNoise(float(scanner["range_noise"]), 0.0)
    return None


@dataclass
class SensorSettings:
    """``[sensor]``: the point noise model the plane covariances are computed from.

    Attributes:
        model: ``dataset`` (the model the dataset declares; residuals when it declares none),
            ``lidar``, ``depth_camera``, or ``residuals`` (no sensor model: each plane's noise
            from its own fit residuals, ``σ² = λ0/(N − 3)``).
        range_sigma, angle_sigma: the lidar's range noise (m) and beam-angle noise (rad).
        depth_k, pixel_sigma, focal_length: the depth camera's ``σ_z = k z²`` (k in 1/m), its
            lateral pixel noise (pixels) and focal length (pixels).
        flatness_probability: a plane whose weighted residuals ``Σ r_i²/σ_n(p_i)²`` exceed this
            quantile of χ²(N − 3) is not flat at the sensor's noise; its covariance is scaled by
            ``Σ r_i²/σ_n(p_i)² / (N − 3)`` (what the residuals show).
        weighted_fit: refit each plane with the weights ``1/σ_n(p_i)²`` (its ``(n, d)`` and the
            weighted fit's covariance) instead of keeping the plain fit with its covariance under
            the sensor's noise.
    """

    model: str = "dataset"
    range_sigma: float = 0.02
    angle_sigma: float = 0.0
    depth_k: float = KINECT_DEPTH_K
    pixel_sigma: float = DEPTH_PIXEL_SIGMA
    focal_length: float = KINECT_FOCAL
    flatness_probability: float = 0.999
    weighted_fit: bool = False
    adjusted_fit: bool = False

    def __post_init__(self) -> None:
        if self.model not in SENSOR_MODELS:
            raise ParameterError(f"sensor model {self.model!r}: choose one of {', '.join(SENSOR_MODELS)}")
        if not 0.0 < self.flatness_probability < 1.0:
            raise ParameterError(f"flatness_probability must be in (0, 1), got {self.flatness_probability}")
        self.given()  # checks the numbers

    def given(self) -> SensorNoise | None:
        """The model these settings name by themselves (None for ``dataset`` and ``residuals``)."""
        if self.model == "lidar":
            return LidarNoise(self.range_sigma, self.angle_sigma)
        if self.model == "depth_camera":
            return DepthCameraNoise(self.depth_k, self.pixel_sigma, self.focal_length, self.focal_length)
        LidarNoise(self.range_sigma, self.angle_sigma)
        DepthCameraNoise(self.depth_k, self.pixel_sigma, self.focal_length, self.focal_length)
        return None

    def resolve(self, declared: SensorNoise | None) -> SensorNoise | None:
        """The model to use for a scan whose dataset declares ``declared``."""
        if self.model == "dataset":
            return declared
        return self.given()
