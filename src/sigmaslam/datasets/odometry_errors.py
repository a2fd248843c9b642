"""Odometry errors as the Hannover robot's (paper Fig. 3): biased, drifting and heavy-tailed.

From the true relative motions ``U_k = T_{k-1}⁻¹ T_k`` (see
:func:`~sigmaslam.geometry.odometry_increments`) the odometer reports

    δt̃_k = (1 + s) δt_k + e_t,k + slip_k · x̂,
    R̃_k = R_k · Rz(b_k ‖δt_k‖ + e_γ,k + slip_γ,k) · Ry(e_β,k) · Rx(e_α,k)

with a scale bias s (the wheels read long), a yaw bias b_k per metre driven that drifts as a
random walk ``b_k = b_{k-1} + N(0, σ_b²)``, Student-t noise e (heavy tails, ``dof`` degrees of
freedom; translation noise larger forward than sideways or up, roll and pitch noise smaller than
yaw noise, as an inclinometer-aided platform has) and occasional slips (a Bernoulli
event with a large Gaussian forward and yaw error). The ``.pose`` files hold the dead-reckoned
poses ``T̃_k = T̃_{k-1} Ũ_k`` from ``T̃_0 = T_0``, so their error grows over the loop.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry import make_pose, rot_x, rot_y, rot_z

Array = NDArray[np.float64]


@dataclass(frozen=True)
class OdometryErrorModel:
    """Parameters of the odometry error (metres, radians)."""

    scale_bias: float = 0.025
    yaw_bias: float = float(np.deg2rad(0.09))  # rad per metre driven, at the start
    yaw_bias_walk: float = float(np.deg2rad(0.002))  # random-walk step of the yaw bias per scan
    translation_noise: float = 0.008  # Student-t scale, forward (half of it sideways and up)
    rotation_noise: float = float(np.deg2rad(0.08))  # Student-t scale of the yaw error
    attitude_noise: float = float(np.deg2rad(0.02))  # Student-t scale of the roll and pitch errors
    dof: float = 3.0
    slip_rate: float = 0.03
    slip_translation: float = 0.06
    slip_yaw: float = float(np.deg2rad(1.0))

    def corrupt(self, increments: Array, rng: np.random.Generator) -> Array:
        """Odometry readings ``Ũ`` ``(K, 4, 4)`` for true relative motions ``U`` ``(K, 4, 4)``."""
        U = np.asarray(increments, dtype=float)
        k = U.shape[0]
        dt = U[:, :3, 3]
        dist = np.linalg.norm(dt, axis=1)
        bias = self.yaw_bias + np.cumsum(rng.normal(0.0, self.yaw_bias_walk, k))
        e_t = self.translation_noise * rng.standard_t(self.dof, (k, 3)) * np.array([1.0, 0.5, 0.5])
        e_r = rng.standard_t(self.dof, (k, 3)) * np.array([self.attitude_noise, self.attitude_noise,
                                                             self.rotation_noise])
        slip = rng.random(k) < self.slip_rate
        slip_t = np.where(slip, rng.normal(0.0, self.slip_translation, k), 0.0)
        slip_yaw = np.where(slip, rng.normal(0.0, self.slip_yaw, k), 0.0)
        t_odo = (1.0 + self.scale_bias) * dt + e_t
        t_odo[:, 0] += slip_t
        yaw = bias * dist + e_r[:, 2] + slip_yaw
        R_odo = U[:, :3, :3] @ rot_z(yaw) @ rot_y(e_r[:, 1]) @ rot_x(e_r[:, 0])
        return make_pose(R_odo, t_odo)

    def to_json(self) -> dict:
        """The parameters for ``world.json``."""
        return asdict(self)
