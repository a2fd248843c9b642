"""The filter's noise covariances carried to GTSAM's tangent spaces (first order, exact at the mean).

The filter parameterizes a 6-DoF pose as ``[p, α, β, γ]`` with ``R = Rz(γ) Ry(β) Rx(α)`` and puts
its noise on those coordinates (odometry ``u = [δp, δα, δβ, δγ]`` with ``Q``, eq 22; the first pose
with ``P₀``). GTSAM perturbs a ``Pose3`` on the right, ``T ⊕ ξ = T · Exp(ξ)`` with
``ξ = [ω, v]`` (rotation first). To first order

    R(θ + δθ) = R(θ) (I + [E(θ) δθ]×),      t + δt = t + R(θ) v,

so ``ξ = J δ`` with ``J = [[0, E(θ)], [R(θ)ᵀ, 0]]`` and the tangent covariance is ``J Q Jᵀ``.
``E(θ)`` maps Euler-angle rates to body angular velocity; its columns are ``vee(Rᵀ ∂R/∂θ_k)``:
``e_x``, ``Rx(α)ᵀ e_y`` and ``Rᵀ e_z`` (from ``∂R/∂α = R[e_x]×``, ``∂R/∂β = R[Rx(α)ᵀe_y]×``,
``∂R/∂γ = [e_z]×R``). A ``BetweenFactor<Pose3>`` on ``ΔT(u)`` has the error
``Log(ΔT(u)⁻¹ T₁⁻¹T₂) ≈ J w`` for the odometry noise ``w``, so its noise model is ``J(u) Q J(u)ᵀ``;
a ``PriorFactor<Pose3>`` at ``T₀`` gets ``J(x₀) P₀ J(x₀)ᵀ``.

The same holds in the plane: a ``Pose2`` increment ``[δx, δy, δθ]`` with covariance ``Q`` has the
tangent covariance ``J Q Jᵀ``, ``J = blockdiag(R(δθ)ᵀ, 1)``.

A plane measurement ``z = [n_L, d_L]`` with the 4×4 noise ``R`` of eq 31 maps to
``OrientedPlane3``'s 3-dof error ``[Bᵀ δn, δd]`` (``B`` the 3×2 tangent basis of ``Unit3(n_L)``):
``R₃ = B₄ᵀ R B₄`` with ``B₄ = blockdiag(B, 1)``. The radial part of ``R`` (the isotropic floor
along ``n``) has no counterpart on the unit sphere and is dropped.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import rot_x, rpy_to_matrix

Array = NDArray[np.float64]


def euler_rate_matrix(rpy: ArrayLike) -> Array:
    """``E(θ)`` with ``R(θ + δθ) ≈ R(θ) Exp(E(θ) δθ)`` for ``R = Rz(γ)Ry(β)Rx(α)`` (``(..., 3, 3)``)."""
    rpy = np.asarray(rpy, dtype=float)
    R = rpy_to_matrix(rpy)
    E = np.zeros((*rpy.shape[:-1], 3, 3))
    E[..., 0, 0] = 1.0
    E[..., :, 1] = np.swapaxes(rot_x(rpy[..., 0]), -1, -2)[..., :, 1]  # Rx(α)ᵀ e_y
    E[..., :, 2] = np.swapaxes(R, -1, -2)[..., :, 2]                  # Rᵀ e_z
    return E


def pose3_tangent_jacobian(x: ArrayLike) -> Array:
    """``J(x) = ∂ξ/∂x`` at a pose state ``x = [p, α, β, γ]``: ``ξ = [ω, v] = [E δθ, Rᵀ δp]`` (6×6)."""
    x = np.asarray(x, dtype=float)
    J = np.zeros((*x.shape[:-1], 6, 6))
    J[..., :3, 3:] = euler_rate_matrix(x[..., 3:6])
    J[..., 3:, :3] = np.swapaxes(rpy_to_matrix(x[..., 3:6]), -1, -2)
    return J


def pose3_tangent_covariance(x: ArrayLike, covariance: ArrayLike) -> Array:
    """Covariance of ``ξ = [ω, v]`` (GTSAM's ``Pose3`` order) from the covariance of ``[p, α, β, γ]``."""
    J = pose3_tangent_jacobian(x)
    C = J @ np.asarray(covariance, dtype=float) @ np.swapaxes(J, -1, -2)
    return 0.5 * (C + np.swapaxes(C, -1, -2))


def manifold_tangent_covariance(pose: ArrayLike, covariance: ArrayLike) -> Array:
    """Covariance of ``ξ = [ω, v]`` from one on the manifold formulation's tangent ``[δp, δθ]``
    (``p = p̂ + δp``, ``R = R̂ Exp(δθ)``, :class:`~sigmaslam.slam.manifolds.RotationTranslation`) at the
    4×4 ``pose``: the rotation parts coincide and ``v = R̂ᵀ δp``, so ``J = [[0, I], [R̂ᵀ, 0]]``."""
    T = np.asarray(pose, dtype=float)
    J = np.zeros((6, 6))
    J[:3, 3:] = np.eye(3)
    J[3:, :3] = T[:3, :3].T
    C = J @ np.asarray(covariance, dtype=float) @ J.T
    return 0.5 * (C + C.T)


def pose2_tangent_covariance(u: ArrayLike, covariance: ArrayLike) -> Array:
    """Covariance of ``Pose2``'s tangent ``[v_x, v_y, ω]`` from that of an increment ``[δx, δy, δθ]``."""
    u = np.asarray(u, dtype=float)
    c, s = np.cos(u[..., 2]), np.sin(u[..., 2])
    J = np.zeros((*u.shape[:-1], 3, 3))
    J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1] = c, s, -s, c  # R(δθ)ᵀ
    J[..., 2, 2] = 1.0
    C = J @ np.asarray(covariance, dtype=float) @ np.swapaxes(J, -1, -2)
    return 0.5 * (C + np.swapaxes(C, -1, -2))


def plane_tangent_covariance(basis: ArrayLike, covariance: ArrayLike) -> Array:
    """``R₃ = B₄ᵀ R B₄``: the 4×4 ``[n, d]`` noise in ``OrientedPlane3``'s error coordinates.

    ``basis`` is the 3×2 tangent basis of the measured normal (``gtsam.Unit3(n).basis()``).
    """
    B4 = np.zeros((4, 3))
    B4[:3, :2] = np.asarray(basis, dtype=float)
    B4[3, 2] = 1.0
    C = B4.T @ np.asarray(covariance, dtype=float) @ B4
    return 0.5 * (C + C.T)
