"""The smoothing problems the reference solves, as plain arrays (no GTSAM needed to build them).

A :class:`PlanarProblem` is everything the planar filter used, as factors of one graph:

* a prior on the first pose ``T₀`` with the filter's initial covariance ``P₀`` (on ``[p, α, β, γ]``);
* one odometry factor per scan ``k ≥ 1`` on ``ΔT_k = T^odo_{k−1}⁻¹ T^odo_k`` with the filter's
  odometry covariance ``Q(u_k)`` (eq 22, on ``u = [δp, δα, δβ, δγ]``);
* one plane factor per measured plane the association used (a match or a new landmark): the
  measurement ``z = [n_L, d_L]`` of eq 31 with its noise ``R`` (4×4), the scan and the landmark;
* initial values: the filter's own estimates (poses per scan, landmark planes ``[n_W, d_W]``).

A :class:`Planar2DProblem` is the 2D counterpart: a prior on the start pose, ``Pose2`` increments
with their covariances, range-bearing observations with their noise, initial values.

The covariances stay in the filter's coordinates; :mod:`sigmaslam.reference.tangent` carries them
to GTSAM's when the graph is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from ..choices import TANGENT_MOTIONS
from ..geometry import relative_pose
from ..pipeline.planar import NoiseSettings
from ..slam.planes import odometry_increment

Array = NDArray[np.float64]


@dataclass
class PlanarProblem:
    """Factors and initial values of the planar smoothing problem (see the module docstring).

    Attributes:
        prior_pose: ``(4, 4)`` ``T₀``; prior_covariance: ``(6, 6)`` on ``[p, α, β, γ]``, or with
            ``prior_on_tangent`` on the filter's tangent ``[δp, δθ]`` (``R = R̂ Exp(δθ)``: the manifold
            formulation's).
        odometry: ``(T−1, 4, 4)`` relative poses ``ΔT_k``; odometry_u ``(T−1, 6)`` the same as
            ``[δp, δα, δβ, δγ]``; odometry_covariance ``(T−1, 6, 6)`` their ``Q``.
        plane_scan, plane_landmark: ``(M,)`` scan index k (0-based) and landmark id of each plane
            measurement; plane_z ``(M, 4)`` and plane_noise ``(M, 4, 4)``.
        initial_poses: ``(T, 4, 4)``; initial_landmarks: id → ``[n_W, d_W]``.
        association: ``"filter"`` or ``"true"``; dropped: measurements left out (and why).
    """

    prior_pose: Array
    prior_covariance: Array
    odometry: Array
    odometry_u: Array
    odometry_covariance: Array
    plane_scan: Array
    plane_landmark: Array
    plane_z: Array
    plane_noise: Array
    initial_poses: Array
    initial_landmarks: dict[int, Array]
    association: str = "filter"
    dropped: dict[str, int] = field(default_factory=dict)
    prior_on_tangent: bool = False

    @property
    def n_poses(self) -> int:
        return len(self.initial_poses)

    @property
    def n_measurements(self) -> int:
        return len(self.plane_scan)


@dataclass
class Planar2DProblem:
    """Factors and initial values of the 2D point-landmark smoothing problem.

    Pose 0 is the *start* pose (where the filter starts, with the prior); pose k ≥ 1 is the pose
    at the log's k-th time stamp (``times[k−1]``), reached from pose k−1 by ``increments[k−1]``
    ``[δx, δy, δθ]`` in the frame of pose k−1 with covariance ``increment_covariance[k−1]``.

    Attributes:
        prior_pose ``(3,)``, prior_covariance ``(3, 3)``; times ``(K,)``.
        increments ``(K, 3)``, increment_covariance ``(K, 3, 3)``.
        obs_pose ``(N,)`` pose index (1..K), obs_landmark ``(N,)`` landmark names, obs_z ``(N, 2)``
        ``[range, bearing]``, obs_noise ``(2, 2)`` (on ``[range, bearing]``).
        initial_poses ``(K+1, 3)``; initial_landmarks: name → ``[x, y]``.
    """

    prior_pose: Array
    prior_covariance: Array
    times: Array
    increments: Array
    increment_covariance: Array
    obs_pose: Array
    obs_landmark: list[str]
    obs_z: Array
    obs_noise: Array
    initial_poses: Array
    initial_landmarks: dict[str, Array]
    association: str = "filter"

    @property
    def n_poses(self) -> int:
        return len(self.initial_poses)


def noise_settings(settings: dict):
    """The run's :class:`~sigmaslam.pipeline.planar.NoiseSettings` from its settings dict (unknown
    keys ignored)."""
    known = {f.name for f in fields(NoiseSettings)}
    return NoiseSettings(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in settings.get("noise", {}).items() if k in known})


def plane_in_world(T: Array, z: Array) -> Array:
    """Eq 32: a plane ``[n_L, d_L]`` measured at pose ``T`` in the world frame, ``[R n_L, d_L − n_Wᵀp]``."""
    n_w = T[:3, :3] @ z[:3]
    n_w = n_w / np.linalg.norm(n_w)
    return np.concatenate([n_w, [z[3] - n_w @ T[:3, 3]]])


def planar_problem(
    odometry_poses: Array,
    initial_poses: Array,
    plane_measurements: list[tuple[int, int, Array, Array]],
    initial_landmarks: dict[int, Array] | None,
    settings: dict,
    association: str = "filter",
    dropped: dict[str, int] | None = None,
) -> PlanarProblem:
    """Assemble a :class:`PlanarProblem` from a run.

    Args:
        odometry_poses: ``(T, 4, 4)`` the scans' ``.pose`` estimates (the odometry).
        initial_poses: ``(T, 4, 4)`` initial values of the poses (the filter's estimates).
        plane_measurements: ``(k, landmark, z, R)`` per plane factor.
        initial_landmarks: id → ``[n_W, d_W]``; a landmark without one is initialized from its
            first measurement at its pose's initial value (eq 32).
        settings: the run's :class:`~sigmaslam.pipeline.planar.SlamSettings` as a dict (its noise).
    """
    odo = np.asarray(odometry_poses, dtype=float)
    init = np.asarray(initial_poses, dtype=float)
    noise = noise_settings(settings)
    u = odometry_increment(odo[:-1], odo[1:]) if len(odo) > 1 else np.zeros((0, 6))
    Q = np.array([noise.odometry_covariance(ui) for ui in u]).reshape(-1, 6, 6)
    sp, sa = noise.initial_sigma
    P0 = np.diag([sp**2] * 3 + [sa**2] * 3)
    meas = sorted(plane_measurements, key=lambda m: m[0])
    landmarks = {int(k): np.asarray(v, dtype=float) for k, v in (initial_landmarks or {}).items()}
    for k, lid, z, _ in meas:
        if int(lid) not in landmarks:
            landmarks[int(lid)] = plane_in_world(init[k], np.asarray(z, dtype=float))
    return PlanarProblem(
        prior_pose=odo[0].copy(), prior_covariance=P0,
        odometry=relative_pose(odo[:-1], odo[1:]).reshape(-1, 4, 4), odometry_u=u, odometry_covariance=Q,
        plane_scan=np.array([m[0] for m in meas], dtype=int),
        plane_landmark=np.array([m[1] for m in meas], dtype=int),
        plane_z=np.array([m[2] for m in meas], dtype=float).reshape(-1, 4),
        plane_noise=np.array([m[3] for m in meas], dtype=float).reshape(-1, 4, 4),
        initial_poses=init.copy(), initial_landmarks=landmarks, association=association,
        dropped=dict(dropped or {}), prior_on_tangent=settings.get("motion") in TANGENT_MOTIONS,
    )
