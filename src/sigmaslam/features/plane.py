"""The value the plane extractor produces and the planar SLAM consumes: one measured plane."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass
class PlaneFeature:
    """A planar segment measured in one scan, in the sensor frame (metres).

    The plane is ``nᵀx + d = 0`` with ``‖n‖ = 1``, the normal oriented toward the sensor, so that
    ``d > 0`` for a plane that does not pass through the sensor (``docs/architecture.md``, "Planes").

    Attributes:
        normal: ``(3,)`` unit normal n.
        d: signed distance d.
        covariance: ``(4, 4)`` covariance of ``[n, d]`` from the least-squares fit (rank 3: the
            normal's part is tangent to the unit sphere).
        centroid: ``(3,)`` centre of gravity G of the segment's points.
        scatter: ``(3, 3)`` sample covariance C of the segment's points (in-plane extent).
        hull: ``(M, 3)`` convex-hull vertices of the segment, on the plane, in order.
        n_points: number of points in the segment.
        rms: root-mean-square point-to-plane residual (m).
        point_indices: indices of the segment's points in the scan (for inspection figures).
        area: area of the convex hull in the plane (m²); NaN when not computed.
        noise_scale: with a sensor noise model, the factor the flatness test put on the covariance
            (1: flat at the sensor's noise; more: the surface is not flat, the residuals show this
            much more variance); NaN without a sensor model.
    """

    normal: NDArray[np.float64]
    d: float
    covariance: NDArray[np.float64]
    centroid: NDArray[np.float64]
    scatter: NDArray[np.float64]
    hull: NDArray[np.float64]
    n_points: int
    rms: float
    point_indices: NDArray[np.int64] | None = field(default=None, repr=False)
    area: float = float("nan")
    noise_scale: float = float("nan")

    @property
    def vector(self) -> NDArray[np.float64]:
        """``[n, d]`` as one 4-vector (the measurement z of the paper's eq 31)."""
        return np.concatenate([self.normal, [self.d]])
