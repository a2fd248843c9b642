"""A structured-light depth camera like the Kinect v1: narrow field of view, depth noise growing as z².

The camera has a ``width × height`` pixel grid (640 × 480) over ``hfov × vfov`` degrees
(58° × 45°, the Kinect's nominal field); only every ``stride``-th pixel in both directions is
simulated (``stride = 4``: a 160 × 120 grid, 19,200 rays), at the centres of the sampled
pixels. Each pixel measures the depth ``z`` along the optical axis (not the range along the ray)
of the nearest surface, with Gaussian noise of standard deviation

    σ_z(z) = k z²,    k = (m / (f b)) σ_d' = 2.85e-5 cm⁻¹ × 0.5 px = 1.425e-3 m⁻¹

the theoretical random-error model of Khoshelham & Elberink (2012), "Accuracy and Resolution of
Kinect Depth Data for Indoor Mapping Applications", Sensors 12(2):1437-1454: depth from
normalized disparity gives ``σ_Z = (m / (f b)) Z² σ_d'``, with their calibrated ``m/(f b)`` and a
disparity standard deviation of 1/2 pixel. This gives σ_z ≈ 3.6 cm at 5 m; the paper's abstract
reports random errors "from a few millimeters up to about 4 cm at the maximum range" (5 m), which
would be k ≈ 1.6e-3 m⁻¹. (The two factors are quoted from memory of the paper; only the abstract's
figure could be checked here.) The noisy point stays on its pixel's
ray: ``p = (z̃ / z) p_true``. Measured depths outside ``[min_depth, max_depth]`` (0.5-5 m) are
invalid (no return), as the Kinect reports 0 there; near 5 m the kept depths are therefore censored
(biased toward the camera), which the extractor's ``sensor.adjusted_fit`` allows for
(docs/noise.md, "The plane's (n, d)"). Disparity quantization and the Kinect's lateral noise are
not modelled.

Rays are in sigmaslam's sensor frame (x forward along the optical axis, y left, z up); the grid
is row-major over image rows (top row first), so ``grid_shape = (rows, cols)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from .depth import CAMERA_TO_RH
from .raycast import Scene, cast_rays
from .sensor import KINECT_DEPTH_K

Array = NDArray[np.float64]

#: Khoshelham & Elberink (2012): m/(f b) = 2.85e-5 /cm times σ_d' = 0.5 px, converted to 1/m
KINECT_DEPTH_NOISE = KINECT_DEPTH_K


@dataclass(frozen=True)
class DepthCamera:
    """Pinhole depth camera: geometry (pixels, degrees), depth noise ``σ_z = k z²`` and valid depths (m)."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 58.0
    vfov_deg: float = 45.0
    stride: int = 4
    depth_noise_k: float = KINECT_DEPTH_NOISE
    min_depth: float = 0.5
    max_depth: float = 5.0

    @property
    def grid_shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the simulated (subsampled) pixel grid."""
        return -(-self.height // self.stride), -(-self.width // self.stride)

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` of the full-resolution image (pixels) from the fields of view."""
        fx = 0.5 * self.width / np.tan(0.5 * np.deg2rad(self.hfov_deg))
        fy = 0.5 * self.height / np.tan(0.5 * np.deg2rad(self.vfov_deg))
        return float(fx), float(fy), 0.5 * (self.width - 1), 0.5 * (self.height - 1)

    @cached_property
    def directions(self) -> Array:
        """``(rows · cols, 3)`` unit ray directions in the sensor frame, row-major pixel order."""
        fx, fy, cx, cy = self.intrinsics
        u = np.arange(0, self.width, self.stride) + 0.5 * (self.stride - 1)
        v = np.arange(0, self.height, self.stride) + 0.5 * (self.stride - 1)
        uu, vv = np.meshgrid(u, v)
        cam = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], axis=-1).reshape(-1, 3)
        d = cam @ CAMERA_TO_RH.T
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def depth_sigma(self, z: Array) -> Array:
        """Depth noise standard deviation ``k z²`` (m) at depth ``z`` (m)."""
        return self.depth_noise_k * np.asarray(z, dtype=float) ** 2

    def measure(self, scene: Scene, pose: Array, rng: np.random.Generator) -> tuple[Array, NDArray[np.int64]]:
        """Noisy ranges along the rays ``(R,)`` (``inf`` = invalid) and hit labels ``(R,)``.

        ``z̃ = z + σ_z(z) ε`` with ``ε ~ N(0, 1)``; the range is ``z̃ / cos θ`` (θ: angle between
        the ray and the optical axis). Invalid pixels get label :data:`~.raycast.NO_HIT`.
        """
        R, t = pose[:3, :3], pose[:3, 3]
        dirs = self.directions
        reach = self.max_depth / dirs[:, 0].min() * 1.2  # no surface beyond this can be valid
        true_range, labels = cast_rays(scene, t, dirs @ R.T, reach)
        z = true_range * dirs[:, 0]
        noisy = z + self.depth_sigma(np.where(np.isfinite(z), z, 0.0)) * rng.standard_normal(z.shape)
        ok = np.isfinite(z) & (noisy >= self.min_depth) & (noisy <= self.max_depth)
        ranges = np.where(ok, noisy / dirs[:, 0], np.inf)
        return ranges, np.where(ok, labels, -1)

    def to_json(self) -> dict:
        """The sensor model for ``world.json``."""
        fx, fy, cx, cy = self.intrinsics
        return {"type": "depth camera", **asdict(self), "grid_shape": list(self.grid_shape),
                "fx": fx, "fy": fy, "cx": cx, "cy": cy,
                "noise_model": "sigma_z = depth_noise_k * z^2 along the optical axis, point kept on its ray",
                "noise_source": "Khoshelham & Elberink 2012, Sensors 12(2):1437: "
                                "m/(f b) = 2.85e-5 /cm, sigma_d' = 0.5 px"}
