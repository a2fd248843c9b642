"""The planar SLAM models of paper §4.2: 6-DoF vehicle, infinite-plane landmarks (eqs 20, 30-33).

State layout (eq 20): ``x = [x_v, m_1, …, m_N] ∈ R^{6+4N}`` with the vehicle
``x_v = [x, y, z, α, β, γ]`` (position p and roll, pitch, yaw; ``R = Rot(x_vo) = Rz(γ) Ry(β) Rx(α)``)
and each landmark ``m = [n_W, d_W]``: the infinite plane ``n_Wᵀ x + d_W = 0`` in the world frame, with
``‖n_W‖ = 1``.

Odometry ``u = [δx, δy, δz, δα, δβ, δγ]`` is the relative motion from the previous pose, expressed
in the previous vehicle frame: ``ΔT = T_{k-1}⁻¹ T_k``, translation ``δp`` and the roll/pitch/yaw of
``ΔR`` (:func:`odometry_increment`).

Two motion models share that control:

* :class:`SE3Motion` (default): exact rigid composition ``T_k = T_{k-1} · ΔT(u)``.
* :class:`AdditiveEulerMotion`: the paper's eq 30, ``p_k = p_{k-1} + Rot(x_vo,k-1) δp`` and
  ``[α β γ]_k = [α β γ]_{k-1} + [δα δβ δγ]``. Adding Euler angles composes rotations exactly only
  for a pure yaw change at zero roll and pitch; it is kept to compare with the paper.

:class:`PlaneObservation` is eq 31, :class:`PlaneAugmentation` eq 32, and :func:`transfer_extent`
eq 33. Every model is vectorized over leading axes (stacked sigma points).

Unit-norm constraint. A landmark's normal is renormalized after every update and augmentation (the
engine calls :meth:`PlaneObservation.constrain`) by
:func:`normalize_landmark_block`: ``(n, d) ← (n, d)/‖n‖`` with the covariance projected by the
Jacobian of that map, ``P ← J P Jᵀ``. The projection removes the radial variance of ``n``, which
would leave ``P`` singular (the 4×4 plane covariance has rank 3); a tiny radial floor
``σ_r² n nᵀ`` (``σ_r = 1e-6``) is put back so Cholesky factorizations never fail. The measured
plane's 4×4 covariance is rank 3 as well; :func:`plane_measurement_noise` adds a small documented
isotropic floor on the normal and on the distance, which keeps the 4-D measurement of eq 31
literal (all four rules then run the paper's model) with a positive definite innovation covariance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..choices import MOTIONS
from ..errors import ParameterError
from ..geometry import (
    matrix_to_quaternion,
    matrix_to_rpy,
    pose_to_state,
    relative_pose,
    rpy_to_matrix,
    wrap_angle,
)
from .manifolds import (
    OrientedPlane,
    RotationTranslation,
    RotationTranslationScale,
    quaternion_product,
    skew,
    tangent_basis,
    unit_quaternion_matrix,
)

Array = NDArray[np.float64]

#: vehicle state size (position + roll, pitch, yaw) and plane landmark size ([n, d])
VEHICLE_SIZE = 6
PLANE_SIZE = 4
#: standard deviation kept on a landmark normal's radial (norm) direction after projection
RADIAL_FLOOR = 1e-6

_EX = np.array([1.0, 0.0, 0.0])
_EY = np.array([0.0, 1.0, 0.0])
_EZ = np.array([0.0, 0.0, 1.0])


def vehicle_rotation(xv: ArrayLike) -> Array:
    """``R`` of vehicle means: ``[p, α, β, γ]`` (6 numbers, ``R = Rz(γ)Ry(β)Rx(α)``) or ``[p, q, …]``
    (7 or more, the unit quaternion of :class:`~sigmaslam.slam.manifolds.RotationTranslation`
    followed by any odometry-error states)."""
    xv = np.asarray(xv, dtype=float)
    if xv.shape[-1] >= RotationTranslation.mean_size:  # [p, q] (and any odometry-error states)
        return unit_quaternion_matrix(xv[..., 3:7])
    return rpy_to_matrix(xv[..., 3:6])


def rpy_to_quaternion(rpy: ArrayLike) -> Array:
    """Quaternion ``[x, y, z, w]`` of ``Rz(γ)Ry(β)Rx(α)`` (``q_z(γ) ⊗ q_y(β) ⊗ q_x(α)`` written out)."""
    h = 0.5 * np.asarray(rpy, dtype=float)
    cr, sr = np.cos(h[..., 0]), np.sin(h[..., 0])
    cp, sp = np.cos(h[..., 1]), np.sin(h[..., 1])
    cy, sy = np.cos(h[..., 2]), np.sin(h[..., 2])
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=-1)


def vehicle_rpy_state(xv: ArrayLike) -> Array:
    """``[p, α, β, γ]`` of vehicle means of either layout (:func:`vehicle_rotation`)."""
    xv = np.asarray(xv, dtype=float)
    if xv.shape[-1] >= RotationTranslation.mean_size:
        return RotationTranslation.to_rpy_state(xv[..., :7])
    return xv


def rpy_derivatives(rpy: ArrayLike) -> tuple[Array, Array, Array, Array]:
    """``R = Rz(γ)Ry(β)Rx(α)`` and its partial derivatives ``∂R/∂α, ∂R/∂β, ∂R/∂γ``.

    ``∂R/∂α = R [e_x]×``, ``∂R/∂β = R [Rx(α)ᵀ e_y]×``, ``∂R/∂γ = [e_z]× R``.
    """
    rpy = np.asarray(rpy, dtype=float)
    R = rpy_to_matrix(rpy)
    a = rpy[..., 0]
    axis_b = np.stack([np.zeros_like(a), np.cos(a), -np.sin(a)], axis=-1)  # Rx(α)ᵀ e_y
    dRa = R @ skew(_EX)
    dRb = R @ skew(axis_b)
    dRg = skew(_EZ) @ R
    return R, dRa, dRb, dRg


def odometry_increment(T_prev: ArrayLike, T_curr: ArrayLike) -> Array:
    """Odometry ``u = [δx δy δz δα δβ δγ]`` between two poses (``(..., 4, 4)`` each).

    ``ΔT = T_{k-1}⁻¹ T_k``; ``δp`` is its translation (the motion in the previous vehicle frame),
    ``[δα δβ δγ]`` the roll/pitch/yaw of its rotation ``ΔR = Rz(δγ)Ry(δβ)Rx(δα)``.
    """
    dT = relative_pose(T_prev, T_curr)
    return pose_to_state(dT)


class _VehicleMotion:
    """Shared attributes of the 6-DoF motion models (eq 19 with u of eq 30)."""

    state_size = VEHICLE_SIZE
    control_size = 6
    angle_indices = (3, 4, 5)

    def normalize(self, xv: Array) -> Array:
        """Wrap the Euler angles of vehicle states ``(..., 6)`` to [-π, π)."""
        out = np.array(xv, dtype=float, copy=True)
        out[..., 3:6] = wrap_angle(out[..., 3:6])
        return out


class SE3Motion(_VehicleMotion):
    """Exact rigid-motion composition ``T_k = T_{k-1} · ΔT(u)``.

    ``p_k = p_{k-1} + R_{k-1} δp``, ``R_k = R_{k-1} · Rz(δγ)Ry(δβ)Rx(δα)``, and the new angles are
    the roll/pitch/yaw of ``R_k``. With noise-free odometry from :func:`odometry_increment` it
    reproduces the poses exactly.
    """

    name = "se3"

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        xv = np.asarray(xv, dtype=float)
        u = np.asarray(u, dtype=float)
        R = rpy_to_matrix(xv[..., 3:6])
        p = xv[..., :3] + np.einsum("...ij,...j->...i", R, u[..., :3])
        Rk = R @ rpy_to_matrix(u[..., 3:6])
        return np.concatenate([p, matrix_to_rpy(Rk)], axis=-1)


class AdditiveEulerMotion(_VehicleMotion):
    """The paper's eq 30: ``p_k = p_{k-1} + Rot(x_vo,k-1) δp``, ``o_k = o_{k-1} + δo`` (wrapped).

    The paper writes ``Rot(x_vo,k)``; the increment ``δp`` is expressed in the previous frame, so
    the rotation of step ``k-1`` is used (the one known when the motion starts).
    """

    name = "euler"

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        xv = np.asarray(xv, dtype=float)
        u = np.asarray(u, dtype=float)
        R = rpy_to_matrix(xv[..., 3:6])
        p = xv[..., :3] + np.einsum("...ij,...j->...i", R, u[..., :3])
        o = wrap_angle(xv[..., 3:6] + u[..., 3:6])
        return np.concatenate([p, o], axis=-1)

    def jacobian(self, xv: ArrayLike, u: ArrayLike) -> tuple[Array, Array]:
        """``(∂f/∂x_v, ∂f/∂u)`` of eq 30, shapes ``(..., 6, 6)`` each."""
        xv = np.asarray(xv, dtype=float)
        u = np.asarray(u, dtype=float)
        R, dRa, dRb, dRg = rpy_derivatives(xv[..., 3:6])
        dp = u[..., :3]
        lead = np.broadcast_shapes(xv.shape[:-1], u.shape[:-1])
        Jx = np.broadcast_to(np.eye(6), (*lead, 6, 6)).copy()
        for k, dR in enumerate((dRa, dRb, dRg)):
            Jx[..., :3, 3 + k] = np.einsum("...ij,...j->...i", dR, dp)
        Ju = np.zeros((*lead, 6, 6))
        Ju[..., :3, :3] = R
        Ju[..., 3:, 3:] = np.eye(3)
        return Jx, Ju


class ManifoldMotion:
    """Rigid composition ``T_k = T_{k-1} · ΔT(u)`` on SO(3) × R³ (the default formulation).

    The mean is ``[p, q]`` (:class:`~sigmaslam.slam.manifolds.RotationTranslation`, covariance on the
    6-D tangent ``[δp, δθ]``, ``R = R̂ Exp(δθ)``): ``p_k = p_{k-1} + R_{k-1} δp`` and
    ``q_k = q_{k-1} ⊗ q(Rz(δγ)Ry(δβ)Rx(δα))``. The same motion as :class:`SE3Motion`; no Euler angle
    of the pose is ever formed, so nothing is singular at pitch ±90°.
    """

    name = "manifold"
    state_size = RotationTranslation.mean_size
    control_size = 6
    angle_indices = ()
    manifold = RotationTranslation()

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        xv = np.asarray(xv, dtype=float)
        u = np.asarray(u, dtype=float)
        q = xv[..., 3:7]
        p = xv[..., :3] + np.einsum("...ij,...j->...i", unit_quaternion_matrix(q), u[..., :3])
        qk = quaternion_product(q, rpy_to_quaternion(u[..., 3:6]))
        qk *= 1.0 / np.sqrt(np.sum(qk * qk, axis=-1, keepdims=True))
        if p.shape[:-1] != qk.shape[:-1]:
            lead = np.broadcast_shapes(p.shape[:-1], qk.shape[:-1])
            p, qk = np.broadcast_to(p, (*lead, 3)), np.broadcast_to(qk, (*lead, 4))
        return np.concatenate([p, qk], axis=-1)

    @staticmethod
    def initial_mean(pose: ArrayLike) -> Array:
        """``[p, q]`` of a 4×4 pose."""
        T = np.asarray(pose, dtype=float)
        return np.concatenate([T[..., :3, 3], matrix_to_quaternion(T[..., :3, :3])], axis=-1)


class ScaledManifoldMotion(ManifoldMotion):
    """:class:`ManifoldMotion` with the odometer's scale error as a state (``motion = "manifold-scale"``).

    The mean is ``[p, q, s]`` (:class:`~sigmaslam.slam.manifolds.RotationTranslationScale`): the
    odometer reports ``(1 + s) δp`` for a true translation ``δp`` (wheels that read long), so
    ``p_k = p_{k-1} + R_{k-1} δp_u / (1 + s)``, ``q_k`` as in :class:`ManifoldMotion` and ``s`` a random
    walk with variance ``walk² · ‖δp_u‖`` per step (a density: σ per √m driven, :meth:`process_noise`).
    The planes observe ``s`` through the positions it changes; with a prior ``N(0, σ_s²)`` the
    filter learns the scale online.
    """

    name = "manifold-scale"
    state_size = RotationTranslationScale.mean_size
    manifold = RotationTranslationScale()

    def __init__(self, walk: float = 1e-3):
        self.walk = float(walk)

    def __call__(self, xv: ArrayLike, u: ArrayLike) -> Array:
        xv = np.asarray(xv, dtype=float)
        u = np.asarray(u, dtype=float)
        s = xv[..., 7:8]
        dp = u[..., :3] / (1.0 + s)
        lead = np.broadcast_shapes(dp.shape[:-1], u.shape[:-1])
        scaled = np.concatenate([np.broadcast_to(dp, (*lead, 3)), np.broadcast_to(u[..., 3:6], (*lead, 3))],
                                axis=-1)
        pose = super().__call__(xv[..., :7], scaled)
        return np.concatenate([pose, np.broadcast_to(s, (*pose.shape[:-1], 1))], axis=-1)

    def process_noise(self, u: ArrayLike) -> Array:
        """The scale's random-walk variance of one step, on the 7-D tangent (zero on the pose)."""
        Q = np.zeros((7, 7))
        Q[6, 6] = self.walk**2 * float(np.linalg.norm(np.asarray(u, dtype=float)[..., :3]))
        return Q

    def initial_mean(self, pose: ArrayLike) -> Array:  # type: ignore[override]
        """``[p, q, 0]`` of a 4×4 pose."""
        return np.concatenate([ManifoldMotion.initial_mean(pose), [0.0]])


def make_motion(name: str):
    """The motion model called ``name``: ``"manifold"`` (default: SO(3) × R³, tangent covariance),
    ``"se3"`` (exact composition on the roll/pitch/yaw vector) or ``"euler"`` (the paper's eq 30)."""
    models = dict(zip(MOTIONS, (ManifoldMotion, ScaledManifoldMotion, SE3Motion, AdditiveEulerMotion),
                      strict=True))
    if name not in models:
        raise ParameterError(f"unknown motion model {name!r}: choose one of {', '.join(MOTIONS)}")
    return models[name]()


def make_plane_models(motion: str, scale_walk: float | None = None) -> tuple:
    """``(motion, observation, augmentation)`` of a formulation: on manifolds for ``"manifold"`` and
    ``"manifold-scale"`` (planes on S² × R, 3-D covariance blocks; ``scale_walk`` the latter's
    random walk), the 4-D planes of eq 20 for ``"se3"`` and ``"euler"``."""
    model = make_motion(motion)
    if scale_walk is not None and isinstance(model, ScaledManifoldMotion):
        model.walk = float(scale_walk)
    if isinstance(model, ManifoldMotion):
        return model, ManifoldPlaneObservation(), ManifoldPlaneAugmentation()
    return model, PlaneObservation(), PlaneAugmentation()


def initial_vehicle_mean(motion, pose: ArrayLike) -> Array:
    """The vehicle mean of a 4×4 pose in the layout of ``motion`` (``[p, q]`` or ``[p, α, β, γ]``)."""
    if isinstance(motion, ManifoldMotion):
        return motion.initial_mean(pose)
    return pose_to_state(pose)


class PlaneObservation:
    """Eq 31: a world plane ``m = [n_W, d_W]`` seen from vehicle ``x_v``.

    ``n_L = Rᵀ n_W`` and ``d_L = d_W + n_Wᵀ p`` with ``R = Rot(x_vo)``, ``p = x_vp``: the plane
    ``n_Lᵀ x_L + d_L = 0`` in the sensor frame, where ``x_W = R x_L + p``.
    """

    landmark_size = PLANE_SIZE
    measurement_size = PLANE_SIZE

    def __call__(self, xv: ArrayLike, xm: ArrayLike) -> Array:
        xv = np.asarray(xv, dtype=float)
        xm = np.asarray(xm, dtype=float)
        R = vehicle_rotation(xv)
        n_w = xm[..., :3]
        n_l = (n_w[..., None, :] @ R)[..., 0, :]  # Rᵀ n_W, as a row times R (einsum does not use BLAS)
        d_l = xm[..., 3] + np.sum(n_w * xv[..., :3], axis=-1)
        return np.concatenate([n_l, d_l[..., None]], axis=-1)

    def residual(self, a: ArrayLike, b: ArrayLike) -> Array:
        """Innovation ``a − b`` (no angles in a plane measurement)."""
        return np.asarray(a, dtype=float) - np.asarray(b, dtype=float)

    def constrain(self, x: Array, P: Array, start: int) -> None:
        """Unit-norm constraint on the landmark at ``start`` after an update (the engine calls it)."""
        normalize_landmark_block(x, P, start)

    def jacobian(self, xv: ArrayLike, xm: ArrayLike) -> tuple[Array, Array]:
        """``(∂h/∂x_v, ∂h/∂m)`` of eq 31, shapes ``(..., 4, 6)`` and ``(..., 4, 4)``."""
        xv = np.asarray(xv, dtype=float)
        xm = np.asarray(xm, dtype=float)
        R, dRa, dRb, dRg = rpy_derivatives(xv[..., 3:6])
        n_w = xm[..., :3]
        lead = np.broadcast_shapes(xv.shape[:-1], xm.shape[:-1])
        Hv = np.zeros((*lead, 4, 6))
        for k, dR in enumerate((dRa, dRb, dRg)):
            Hv[..., :3, 3 + k] = np.einsum("...ji,...j->...i", dR, n_w)
        Hv[..., 3, :3] = n_w
        Hm = np.zeros((*lead, 4, 4))
        Hm[..., :3, :3] = np.swapaxes(R, -1, -2)
        Hm[..., 3, :3] = xv[..., :3]
        Hm[..., 3, 3] = 1.0
        return Hv, Hm


class PlaneAugmentation:
    """Eq 32: a measured plane ``z = [n_L, d_L]`` put in the world frame from vehicle ``x_v``.

    ``n_W = R n_L``, ``d_W = d_L − n_Wᵀ p``; the exact inverse of :class:`PlaneObservation`. The
    output is renormalized to ``‖n_W‖ = 1`` by :meth:`normalize`.
    """

    landmark_size = PLANE_SIZE
    measurement_size = PLANE_SIZE

    def __call__(self, xv: ArrayLike, z: ArrayLike) -> Array:
        xv = np.asarray(xv, dtype=float)
        z = np.asarray(z, dtype=float)
        R = vehicle_rotation(xv)
        n_w = np.einsum("...ij,...j->...i", R, z[..., :3])
        d_w = z[..., 3] - np.einsum("...i,...i->...", n_w, xv[..., :3])
        return np.concatenate([n_w, d_w[..., None]], axis=-1)

    def normalize(self, xm: ArrayLike) -> Array:
        """``(n, d) / ‖n‖``: the same plane with a unit normal."""
        return normalize_plane(xm)

    def jacobian(self, xv: ArrayLike, z: ArrayLike) -> tuple[Array, Array]:
        """``(∂g/∂x_v, ∂g/∂z)`` of eq 32, shapes ``(..., 4, 6)`` and ``(..., 4, 4)``."""
        xv = np.asarray(xv, dtype=float)
        z = np.asarray(z, dtype=float)
        R, dRa, dRb, dRg = rpy_derivatives(xv[..., 3:6])
        p = xv[..., :3]
        n_w = np.einsum("...ij,...j->...i", R, z[..., :3])
        lead = np.broadcast_shapes(xv.shape[:-1], z.shape[:-1])
        Gv = np.zeros((*lead, 4, 6))
        for k, dR in enumerate((dRa, dRb, dRg)):
            dn = np.einsum("...ij,...j->...i", dR, z[..., :3])
            Gv[..., :3, 3 + k] = dn
            Gv[..., 3, 3 + k] = -np.einsum("...i,...i->...", dn, p)
        Gv[..., 3, :3] = -n_w
        Gz = np.zeros((*lead, 4, 4))
        Gz[..., :3, :3] = R
        Gz[..., 3, :3] = -np.einsum("...i,...ij->...j", p, R)
        Gz[..., 3, 3] = 1.0
        return Gv, Gz


class ManifoldPlaneObservation(PlaneObservation):
    """Eq 31 with the landmark and the measurement on S² × R
    (:class:`~sigmaslam.slam.manifolds.OrientedPlane`) and the vehicle mean ``[p, q]``: the engine
    runs the rules on tangent coordinates, so no unit-norm constraint needs restoring."""

    landmark_manifold = OrientedPlane()
    measurement_manifold = OrientedPlane()
    constrain = None

    def tangent_jacobian(self, xv: ArrayLike, xm: ArrayLike) -> tuple[Array, Array]:
        """``∂h(x̂_v ⊞ δ_v, x̂_m ⊞ δ_m)/∂δ`` at δ = 0: ``(..., 4, 6)`` and ``(..., 4, 3)``.

        With ``R = R̂ Exp(δθ)``, ``p = p̂ + δp``, ``n_W = Exp_n̂(B δ_ab)``: ``∂n_L/∂δθ = [n_L]×``,
        ``∂d_L/∂δp = n_Wᵀ``, ``∂n_L/∂δ_ab = Rᵀ B``, ``∂d_L/∂δ_ab = pᵀ B``, ``∂d_L/∂δd = 1``.
        """
        xv = np.asarray(xv, dtype=float)
        xm = np.asarray(xm, dtype=float)
        R = vehicle_rotation(xv)
        n_w = xm[..., :3]
        n_l = np.einsum("...ji,...j->...i", R, n_w)
        B = tangent_basis(n_w)
        lead = np.broadcast_shapes(xv.shape[:-1], xm.shape[:-1])
        Hv = np.zeros((*lead, 4, 6))
        Hv[..., :3, 3:] = skew(n_l)
        Hv[..., 3, :3] = n_w
        Hm = np.zeros((*lead, 4, 3))
        Hm[..., :3, :2] = np.swapaxes(R, -1, -2) @ B
        Hm[..., 3, :2] = np.einsum("...i,...ij->...j", xv[..., :3], B)
        Hm[..., 3, 2] = 1.0
        return Hv, Hm


class ManifoldPlaneAugmentation(PlaneAugmentation):
    """Eq 32 from a vehicle mean ``[p, q]``, the new landmark on S² × R."""


def normalize_plane(xm: ArrayLike) -> Array:
    """``[n, d] / ‖n‖`` for planes ``(..., 4)`` (the same plane, unit normal)."""
    xm = np.asarray(xm, dtype=float)
    return xm / np.linalg.norm(xm[..., :3], axis=-1, keepdims=True)


def normalization_jacobian(xm: ArrayLike) -> Array:
    """Jacobian ``J = ∂([n, d]/‖n‖)/∂[n, d]`` (``(..., 4, 4)``).

    With ``s = ‖n‖`` and ``n̂ = n/s``: ``∂n̂/∂n = (I − n̂n̂ᵀ)/s``, ``∂(d/s)/∂n = −(d/s²) n̂ᵀ``,
    ``∂(d/s)/∂d = 1/s``.
    """
    xm = np.asarray(xm, dtype=float)
    n = xm[..., :3]
    s = np.linalg.norm(n, axis=-1)
    nh = n / s[..., None]
    J = np.zeros((*xm.shape[:-1], 4, 4))
    J[..., :3, :3] = (np.eye(3) - nh[..., :, None] * nh[..., None, :]) / s[..., None, None]
    J[..., 3, :3] = -(xm[..., 3] / s**2)[..., None] * nh
    J[..., 3, 3] = 1.0 / s
    return J


def normalize_landmark_block(
    x: Array, P: Array, start: int, radial_floor: float = RADIAL_FLOOR
) -> tuple[Array, Array]:
    """Restore ``‖n‖ = 1`` for the landmark at ``x[..., start:start+4]``, in place (batch axes allowed).

    ``x_m ← x_m/‖n‖``; the covariance rows and columns of the block are projected with
    :func:`normalization_jacobian` (``P ← J P Jᵀ`` on the block, ``P_·m ← P_·m Jᵀ`` across), and
    ``radial_floor² n̂ n̂ᵀ`` is added to the normal block so ``P`` stays positive definite.
    """
    sl = slice(start, start + PLANE_SIZE)
    J = normalization_jacobian(x[..., sl])
    x[..., sl] = normalize_plane(x[..., sl])
    P[..., sl, :] = J @ P[..., sl, :]
    P[..., :, sl] = P[..., :, sl] @ np.swapaxes(J, -1, -2)
    nh = x[..., start : start + 3]
    P[..., start : start + 3, start : start + 3] += radial_floor**2 * (nh[..., :, None] * nh[..., None, :])
    return x, P


def plane_measurement_noise(
    covariance: ArrayLike,
    inflation: float = 1.0,
    normal_floor: float = np.deg2rad(0.5),
    distance_floor: float = 0.02,
) -> Array:
    """Measurement noise ``R`` of one plane ``[n_L, d_L]`` for eqs 24-26 (4×4, positive definite).

    ``R = inflation² · Σ_fit + diag(σ_n², σ_n², σ_n², σ_d²)``: the fit covariance (rank 3, from the
    extractor) scaled by a noise inflation that accounts for model error the least-squares fit
    does not see (walls that are not perfectly flat, segmentation), plus an isotropic floor
    ``σ_n`` (radians, on each normal component) and ``σ_d`` (metres).
    """
    C = np.asarray(covariance, dtype=float)
    floor = np.array([normal_floor, normal_floor, normal_floor, distance_floor]) ** 2
    R = inflation**2 * C + np.diag(floor)
    return 0.5 * (R + np.swapaxes(R, -1, -2))


#: planes whose sensor-frame normal is within this angle of vertical are "level" (ground, ceilings)
LEVEL_ANGLE_DEG = 30.0


def level_planes(z: ArrayLike) -> NDArray[np.bool_]:
    """Which planes ``z = [n_L, d_L]`` ``(M, 4)`` are within :data:`LEVEL_ANGLE_DEG` of level in the
    sensor frame (``|n_z| > cos 30°``: ground, ceilings), the planes the level normal floor is for."""
    return np.abs(np.asarray(z, dtype=float)[..., 2]) > np.cos(np.deg2rad(LEVEL_ANGLE_DEG))


def normal_floors(z: ArrayLike, noise) -> Array:
    """The floor on the normal's σ of each plane ``z``: ``noise.level_normal_floor`` for the
    :func:`level_planes`, ``noise.normal_floor`` for the others."""
    return np.where(level_planes(z), noise.level_normal_floor, noise.normal_floor)


def plane_measurements(planes: Sequence, noise) -> tuple[Array, Array]:
    """``z = [n_L, d_L]`` of each measured plane (eq 31) and its noise ``R``
    (:func:`plane_measurement_noise`).

    ``noise`` gives ``measurement_inflation``, ``normal_floor``, ``level_normal_floor`` (for planes
    within :data:`LEVEL_ANGLE_DEG` of level in the sensor frame: real ground bends gently, so one
    infinite plane fits it only locally) and ``distance_floor``. Returns ``(M, 4)`` and ``(M, 4, 4)``.
    """
    if not len(planes):
        return np.zeros((0, 4)), np.zeros((0, 4, 4))
    z = np.array([p.vector for p in planes])
    floors = normal_floors(z, noise)
    R = np.array([plane_measurement_noise(p.covariance, noise.measurement_inflation, f, noise.distance_floor)
                  for p, f in zip(planes, floors)])
    return z, R


def transfer_extent(xv: ArrayLike, centroid: ArrayLike, scatter: ArrayLike, hull: ArrayLike) -> tuple[
    Array, Array, Array
]:
    """Eq 33: a segment's extent from the sensor frame to the world frame at vehicle ``x_v``.

    ``G_W = R G_L + p``, ``C_W = R C_L Rᵀ`` and ``Δ_W = R Δ_L + p``. The paper writes
    ``C_W = Rot · C_L``; a covariance (scatter) matrix transforms as ``R C Rᵀ``, which is used here.
    """
    xv = np.asarray(xv, dtype=float)
    R = vehicle_rotation(xv)
    p = xv[:3]
    G = R @ np.asarray(centroid, dtype=float) + p
    C = R @ np.asarray(scatter, dtype=float) @ R.T
    H = np.asarray(hull, dtype=float).reshape(-1, 3) @ R.T + p
    return G, 0.5 * (C + C.T), H
