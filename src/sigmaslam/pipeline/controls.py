"""The control of each scan's prediction: the odometry increment, or a constant-velocity guess.

With odometry, scan k's control is ``u_k = T_{k−1}⁻¹ T_k`` of the dataset's odometry poses and
its noise the odometry ``Q`` (:class:`~sigmaslam.pipeline.planar.NoiseSettings`). Without
odometry, :class:`ConstantVelocity` predicts that the vehicle repeats its last *estimated* motion:
``ΔT = T̂_{k−2}⁻¹ T̂_{k−1}`` from the filter's two latest pose means, scaled to the new time step
(translation and rotation vector multiplied by ``r = (t_k − t_{k−1}) / (t_{k−1} − t_{k−2})``,
constant body-frame linear and angular velocity), with ``Q = diag(σ²)`` for the change of velocity
over one scan interval. The second scan has no earlier motion: its control is zero, with
``Q = diag(σ₀²)`` for a whole unknown increment (and the slip recovery widens either when the
planes say the guess is wrong).

The defaults are the largest, over the three synthetic worlds (campus, urban, hall; calibration
seed 1000, not used for evaluation), per component, of the root-mean-square change of the true
increment between consecutive scans, ``√mean((u_k − u_{k−1})²)`` (σ: the error of a perfect
constant-velocity guess), and of the root-mean-square true increment ``√mean(u_k²)`` (σ₀: the
error of guessing no motion) (docs/datasets.md, "Odometry sources").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..datasets.odometry_sources import WithOdometry, kiss_icp_poses, poses_from_file
from ..errors import InputError, ParameterError
from ..geometry import matrix_to_rpy, relative_pose, so3_exp, state_to_pose

Array = NDArray[np.float64]

__all__ = ["CONSTANT_VELOCITY_SIGMA", "ODOMETRY_SOURCES", "ConstantVelocity", "OdometrySettings",
           "apply_odometry_source", "rotation_vector"]

#: per-scan σ of the change of velocity [δx δy δz] (m), [δα δβ δγ] (rad): the per-component maximum
#: over campus, urban and hall of the RMS change of the true increment (seed 1000), rounded up to two
#: significant digits
CONSTANT_VELOCITY_SIGMA = (0.043, 0.027, 0.0087, 0.015, 0.017, 0.034)
#: σ₀ of the first increment (no velocity yet): the per-component maximum over the same worlds of the
#: RMS true increment, rounded up to two significant digits
FIRST_STEP_SIGMA = (1.1, 0.055, 0.0062, 0.0081, 0.011, 0.09)


def rotation_vector(R: Array) -> Array:
    """The rotation vector ``w`` (axis · angle, angle in [0, π]) of rotation ``R`` (3×3): the
    inverse of :func:`~sigmaslam.geometry.so3_exp`."""
    R = np.asarray(R, dtype=float)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(c))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-8:
        return 0.5 * v  # first order: R ≈ I + [w]×
    if np.pi - angle < 1e-6:  # near π the antisymmetric part vanishes: the axis from R + I
        M = (R + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
        axis = axis / np.linalg.norm(axis)
        return angle * axis
    return angle / (2.0 * np.sin(angle)) * v


@dataclass
class ConstantVelocity:
    """The constant-velocity motion model: ``u_k`` from the two latest estimated poses, ``Q = diag(σ²)``.

    Attributes:
        sigma: per-scan standard deviations of ``[δx δy δz]`` (m) and ``[δα δβ δγ]`` (rad).
        first_sigma: the same for the first increment, guessed as zero.
    """

    sigma: tuple[float, float, float, float, float, float] = CONSTANT_VELOCITY_SIGMA
    first_sigma: tuple[float, float, float, float, float, float] = FIRST_STEP_SIGMA

    def __post_init__(self) -> None:
        for name in ("sigma", "first_sigma"):
            s = np.asarray(getattr(self, name), dtype=float)
            if s.shape != (6,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
                raise ParameterError(f"constant-velocity {name} must be 6 positive numbers, got {s.tolist()}")

    @property
    def Q(self) -> Array:
        """``diag(σ²)`` (6×6) of a constant-velocity step."""
        return np.diag(np.asarray(self.sigma, dtype=float) ** 2)

    @property
    def Q_first(self) -> Array:
        """``diag(σ₀²)`` (6×6) of the first step (zero motion guessed)."""
        return np.diag(np.asarray(self.first_sigma, dtype=float) ** 2)

    def control(self, estimates: list[Array], stamps: list[float], stamp: float) -> tuple[Array, Array]:
        """``(u, Q)`` of the next scan at time ``stamp`` from the vehicle state means ``estimates``
        (``[x y z α β γ]`` of the scans so far, oldest first) and their times ``stamps``."""
        if len(estimates) < 2:
            return np.zeros(6), self.Q_first
        dT = relative_pose(state_to_pose(estimates[-2]), state_to_pose(estimates[-1]))
        prev_dt, dt = stamps[-1] - stamps[-2], stamp - stamps[-1]
        r = dt / prev_dt if prev_dt > 0 and dt > 0 else 1.0
        t = r * dT[:3, 3]
        R = dT[:3, :3] if r == 1.0 else so3_exp(r * rotation_vector(dT[:3, :3]))
        return np.concatenate([t, matrix_to_rpy(R)]), self.Q


#: the named odometry sources of ``odometry.source`` (anything else is a trajectory file)
ODOMETRY_SOURCES = ("dataset", "constant-velocity", "kiss-icp")


@dataclass
class OdometrySettings:
    """``[odometry]`` of ``run``: where the motion between scans comes from."""

    source: str = "dataset"
    """``dataset`` (its own odometry), ``constant-velocity`` (repeat the last estimated motion),
    ``kiss-icp`` (KISS-ICP's odometry over the scans, extra ``kiss``) or a TUM/KITTI poses file
    (interpolated to the scan stamps, or matched by index) (``--odometry``)."""
    constant_velocity_sigma: tuple[float, float, float, float, float, float] = CONSTANT_VELOCITY_SIGMA
    """constant-velocity: per-scan σ of the change of ``[δx δy δz]`` (m) and ``[δα δβ δγ]`` (rad)."""
    constant_velocity_first_sigma: tuple[float, float, float, float, float, float] = FIRST_STEP_SIGMA
    """constant-velocity: σ of the first increment (no velocity yet, zero motion guessed)."""
    kiss_max_range: float = 100.0
    """kiss-icp: points farther than this (m) are not registered."""
    kiss_voxel_size: float | None = None
    """kiss-icp: voxel size of its map (m); none: ``kiss_max_range / 100`` (KISS-ICP's rule)."""

    def __post_init__(self) -> None:
        if not str(self.source).strip():
            raise ParameterError("odometry.source: give dataset, constant-velocity, kiss-icp or a poses file")
        ConstantVelocity(self.constant_velocity_sigma, self.constant_velocity_first_sigma)
        if not self.kiss_max_range > 0:
            raise ParameterError(f"kiss_max_range must be > 0, got {self.kiss_max_range}")
        if self.kiss_voxel_size is not None and not self.kiss_voxel_size > 0:
            raise ParameterError(f"kiss_voxel_size must be > 0, got {self.kiss_voxel_size}")


def apply_odometry_source(dataset, settings: OdometrySettings, max_scans: int | None = None,
                          progress=None) -> tuple[object, ConstantVelocity | None]:
    """The dataset with the odometry ``settings.source`` asks for, and the motion prior of the run:
    ``(dataset, None)`` for its own odometry, ``(dataset, ConstantVelocity)`` for the
    constant-velocity model, ``(WithOdometry(dataset, poses), None)`` for KISS-ICP or a poses file
    (:mod:`sigmaslam.datasets.odometry_sources`)."""
    source = str(settings.source).strip()
    if source == "dataset":
        if getattr(dataset, "has_odometry", True) is False:
            raise InputError(getattr(dataset, "root", None), "has no odometry (no nav_msgs/Odometry topic "
                             "and no /tf): choose --odometry constant-velocity, kiss-icp or a poses file")
        return dataset, None
    if source == "constant-velocity":
        prior = ConstantVelocity(settings.constant_velocity_sigma, settings.constant_velocity_first_sigma)
        return dataset, prior
    if source == "kiss-icp":
        poses = kiss_icp_poses(dataset, max_range=settings.kiss_max_range,
                               voxel_size=settings.kiss_voxel_size, max_scans=max_scans, progress=progress)
        return WithOdometry(dataset, poses, "kiss-icp"), None
    if not Path(source).is_file():
        raise InputError(source, f"no such poses file (odometry sources: {', '.join(ODOMETRY_SOURCES)}, "
                                 "or a TUM/KITTI poses file)")
    return WithOdometry(dataset, poses_from_file(source, dataset), source), None
