"""A 3D laser like the Hannover robot's: a 2D scanner turned about the vertical axis.

Each sweep is a vertical fan of ``beams`` rays (elevation from ``elevation_deg[0]`` to
``elevation_deg[1]``) at one azimuth; ``sweeps`` azimuths cover a full turn. Points come out in
scanner order, sweep after sweep (an organized grid of ``sweeps`` rows × ``beams`` columns). The
range of each ray is the true distance to the nearest surface (ray casting) plus Gaussian noise
of standard deviation ``range_noise``; rays that hit nothing within ``max_range`` give no return.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from .raycast import RayGrid, Scene, cast_rays

Array = NDArray[np.float64]


@dataclass(frozen=True)
class RotatingScanner:
    """The scanner's geometry and noise (metres, degrees)."""

    sweeps: int = 150
    beams: int = 180
    elevation_deg: tuple[float, float] = (-89.0, 89.0)
    max_range: float = 30.0
    range_noise: float = 0.025

    @property
    def grid_shape(self) -> tuple[int, int]:
        """``(rows, cols)`` = ``(sweeps, beams)`` of the organized scan."""
        return self.sweeps, self.beams

    @cached_property
    def elevations(self) -> Array:
        """``(beams,)`` beam elevations in radians, ascending."""
        return np.deg2rad(np.linspace(self.elevation_deg[0], self.elevation_deg[1], self.beams))

    @cached_property
    def directions(self) -> Array:
        """``(sweeps · beams, 3)`` unit ray directions in the sensor frame, in scanner order."""
        az = 2.0 * np.pi * np.arange(self.sweeps) / self.sweeps
        el = self.elevations
        ce, se = np.cos(el), np.sin(el)
        d = np.stack(
            [
                np.cos(az)[:, None] * ce,
                np.sin(az)[:, None] * ce,
                np.broadcast_to(se, (self.sweeps, self.beams)),
            ],
            axis=-1,
        )
        return d.reshape(-1, 3)

    def measure(self, scene: Scene, pose: Array, rng: np.random.Generator) -> tuple[Array, NDArray[np.int64]]:
        """Noisy ranges ``(R,)`` (``inf`` = no return) and hit labels ``(R,)`` from sensor pose ``pose``.

        ``pose`` is the 4×4 sensor pose in the world (``p_world = R p_sensor + t``).
        """
        R, t = pose[:3, :3], pose[:3, 3]
        grid = RayGrid(self.sweeps, self.elevations, R)
        true_range, labels = cast_rays(scene, t, self.directions @ R.T, self.max_range, grid)
        noisy = true_range + rng.normal(0.0, self.range_noise, true_range.shape)
        return np.where(np.isfinite(true_range), np.maximum(noisy, 0.0), np.inf), labels

    def to_json(self) -> dict:
        """The scanner's parameters for ``world.json``."""
        return {**asdict(self), "grid_shape": list(self.grid_shape)}
