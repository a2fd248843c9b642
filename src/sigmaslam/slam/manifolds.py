"""State blocks that are not vector spaces: the pose on SO(3) × R³ and the plane on S² × R.

A block is described by a *manifold* object: the numbers its mean is stored as (``mean_size``), the
dimension of the space its covariance lives in (``tangent_size``), and two maps between them,

* ``retract(x, δ) = x ⊞ δ`` — the point reached from ``x`` by the tangent vector ``δ``;
* ``local(y, x) = y ⊟ x`` — the tangent vector at ``x`` that reaches ``y``
  (``retract(x, local(y, x)) = y`` and ``local(retract(x, δ), x) = δ``).

A Gaussian on the block is ``y = x̂ ⊞ δ`` with ``δ ~ N(0, P)`` in the tangent space at the mean ``x̂``
(the concentrated Gaussian of the UKF on manifolds, Brossard, Barrau & Bonnabel 2020). The SLAM
engine (:mod:`sigmaslam.slam.engine`) runs every rule on the tangent coordinates of this chart:
a rule's points ``δ_i`` are retracted, the model is evaluated on the manifold, and its outputs are
taken back with ``local`` at a reference point. All maps are vectorized over leading axes.

Conventions:

* :class:`RotationTranslation` (the vehicle): mean ``[p, q]`` with the unit quaternion
  ``q = [q_x, q_y, q_z, q_w]`` (``q_w ≥ 0``, the order of :func:`~sigmaslam.geometry.matrix_to_quaternion`)
  of ``R``; tangent ``δ = [δp, δθ]`` with ``p = p̂ + δp`` (world frame) and ``R = R̂ Exp(δθ)``
  (right perturbation: ``δθ`` in the vehicle frame).
* :class:`OrientedPlane` (a plane landmark or measurement ``n·x + d = 0``): mean ``[n, d]`` with
  ``‖n‖ = 1``; tangent ``δ = [δa, δb, δd]`` with ``n = Exp_n̂(B(n̂) [δa, δb])`` (the exponential map of
  the sphere, ``B`` the tangent basis of :func:`~sigmaslam.slam.planes.tangent_basis`) and
  ``d = d̂ + δd`` — the minimal parametrization of GTSAM's ``OrientedPlane3``.
* :class:`Euclidean`: ``R^k``, optionally with angle components wrapped to [-π, π).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..geometry import (
    matrix_to_quaternion,
    matrix_to_rpy,
    quaternion_to_matrix,
    rpy_to_matrix,
    so3_exp,
    wrap_angle,
)

Array = NDArray[np.float64]

#: ``|n_z|`` below which :func:`tangent_basis` builds ``t1`` from the z axis (from the x axis above)
TANGENT_SWITCH = 0.9
#: below this angle (rad) the exponential and logarithm maps use their Taylor series
_SMALL = 1e-6


class Euclidean:
    """``R^k`` as a block: ``x ⊞ δ = x + δ``, ``y ⊟ x = y − x`` (``angles`` wrapped to [-π, π))."""

    euclidean = True

    def __init__(self, size: int, angles: Sequence[int] = ()):
        self.mean_size = self.tangent_size = int(size)
        self.angles = tuple(angles)

    def retract(self, x: ArrayLike, delta: ArrayLike) -> Array:
        y = np.asarray(x, dtype=float) + np.asarray(delta, dtype=float)
        if self.angles:
            y[..., self.angles] = wrap_angle(y[..., self.angles])
        return y

    def local(self, y: ArrayLike, x: ArrayLike) -> Array:
        d = np.asarray(y, dtype=float) - np.asarray(x, dtype=float)
        if self.angles:
            d[..., self.angles] = wrap_angle(d[..., self.angles])
        return d


# ------------------------------------------------------------------------------------ rotations


def skew(v: ArrayLike) -> Array:
    """Cross-product matrices ``[v]×`` of vectors ``v`` (``(..., 3)`` → ``(..., 3, 3)``)."""
    v = np.asarray(v, dtype=float)
    K = np.zeros((*v.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2] = -v[..., 2], v[..., 1]
    K[..., 1, 0], K[..., 1, 2] = v[..., 2], -v[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -v[..., 1], v[..., 0]
    return K




def quaternion_product(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product ``a ⊗ b`` of quaternions ``[x, y, z, w]`` (``R(a ⊗ b) = R(a) R(b)``).

    When one factor is a single quaternion (the mean, against stacked points) the product is one
    matrix product with its 4×4 left (``a ⊗ b = L(a) b``) or right (``a ⊗ b = R(b) a``) matrix.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == 1 and b.ndim > 1:
        x, y, z, w = a.tolist()
        return b @ np.array([[w, z, -y, -x], [-z, w, x, -y], [y, -x, w, -z], [x, y, z, w]])
    if b.ndim == 1 and a.ndim > 1:
        x, y, z, w = b.tolist()
        return a @ np.array([[w, -z, y, -x], [z, w, -x, -y], [-y, x, w, -z], [x, y, z, w]])
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def unit_quaternion_matrix(q: ArrayLike) -> Array:
    """``R`` of unit quaternions ``[x, y, z, w]``: ``R = (2w² − 1) I + 2 v vᵀ + 2 w [v]×`` (``v`` the
    vector part; no renormalization, unlike :func:`~sigmaslam.geometry.quaternion_to_matrix`)."""
    q = np.asarray(q, dtype=float)
    v, w = q[..., :3], q[..., 3]
    R = 2.0 * v[..., :, None] * v[..., None, :]
    d = 2.0 * w * w - 1.0
    wv = 2.0 * w[..., None] * v
    R[..., 0, 0] += d
    R[..., 1, 1] += d
    R[..., 2, 2] += d
    R[..., 0, 1] -= wv[..., 2]
    R[..., 1, 0] += wv[..., 2]
    R[..., 0, 2] += wv[..., 1]
    R[..., 2, 0] -= wv[..., 1]
    R[..., 1, 2] -= wv[..., 0]
    R[..., 2, 1] += wv[..., 0]
    return R


def quaternion_exp(w: ArrayLike) -> Array:
    """Unit quaternion ``Exp(w) = [sin(θ/2) w/θ, cos(θ/2)]`` (θ = ‖w‖) of rotation vectors ``w``."""
    w = np.asarray(w, dtype=float)
    th = np.sqrt(np.sum(w * w, axis=-1))
    small = th < _SMALL
    # sin(θ/2)/θ = 1/2 − θ²/48 + …  (the series is exact to round-off below _SMALL)
    s = np.where(small, 0.5 - th**2 / 48.0, np.sin(0.5 * th) / np.where(small, 1.0, th))
    return np.concatenate([s[..., None] * w, np.cos(0.5 * th)[..., None]], axis=-1)


def quaternion_log(q: ArrayLike) -> Array:
    """Rotation vector ``w`` with ``Exp(w) = ±q`` and ``‖w‖ ≤ π`` (the principal logarithm)."""
    q = np.asarray(q, dtype=float)
    sign = np.where(q[..., 3:4] < 0.0, -1.0, 1.0)
    v, c = sign * q[..., :3], sign[..., 0] * q[..., 3]
    s = np.sqrt(np.sum(v * v, axis=-1))
    th = 2.0 * np.arctan2(s, c)                      # in [0, π]: accurate for every angle
    small = s < _SMALL
    # θ/s = 2/c · (1 − s²/(3c²) + …) for small s (then c ≈ 1)
    cs = np.where(small, c, 1.0)
    k = np.where(small, 2.0 / cs * (1.0 - s**2 / (3.0 * cs**2)), th / np.where(small, 1.0, s))
    return k[..., None] * v


def so3_right_jacobian(w: ArrayLike) -> Array:
    """``J_r(w)`` of SO(3): ``Exp(w + ε) = Exp(w) Exp(J_r(w) ε) + O(ε²)``.

    ``J_r = I − (1 − cos θ)/θ² [w]× + (θ − sin θ)/θ³ [w]×²`` (series ``½ − θ²/24``, ``1/6 − θ²/120``
    below θ = 1e-4, exact there to round-off).
    """
    w = np.asarray(w, dtype=float)
    th = np.sqrt(np.sum(w * w, axis=-1))
    small = th < 1e-4
    ts = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th**2 / 24.0, 2.0 * np.sin(0.5 * ts) ** 2 / ts**2)
    b = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ts - np.sin(ts)) / ts**3)
    K = skew(w)
    return np.eye(3) - a[..., None, None] * K + b[..., None, None] * (K @ K)


class RotationTranslation:
    """The vehicle pose on SO(3) × R³: mean ``[p, q]`` (7 numbers), tangent ``[δp, δθ]`` (6), with
    ``p = p̂ + δp`` and ``R = R̂ Exp(δθ)`` (module docstring)."""

    euclidean = False
    mean_size = 7
    tangent_size = 6

    def retract(self, x: ArrayLike, delta: ArrayLike) -> Array:
        x = np.asarray(x, dtype=float)
        delta = np.asarray(delta, dtype=float)
        q = quaternion_product(x[..., 3:7], quaternion_exp(delta[..., 3:6]))
        q *= np.copysign(1.0 / np.sqrt(np.sum(q * q, axis=-1, keepdims=True)), q[..., 3:4])  # unit, q_w ≥ 0
        return np.concatenate([x[..., :3] + delta[..., :3], q], axis=-1)

    def local(self, y: ArrayLike, x: ArrayLike) -> Array:
        y = np.asarray(y, dtype=float)
        x = np.asarray(x, dtype=float)
        q_inv = np.concatenate([-x[..., 3:6], x[..., 6:7]], axis=-1)
        w = quaternion_log(quaternion_product(q_inv, y[..., 3:7]))
        return np.concatenate([y[..., :3] - x[..., :3], w], axis=-1)

    def transport(self, delta: ArrayLike) -> Array:
        """``∂ local(x ⊞ (δ + ε), x ⊞ δ) / ∂ε`` at ε = 0 (6×6): the covariance of ``x ⊞ δ`` in its
        own tangent space is ``J P Jᵀ`` when ``P`` is that of ``δ`` at ``x``; ``J = blockdiag(I, J_r(δθ))``.

        (:func:`so3_right_jacobian`)."""
        delta = np.asarray(delta, dtype=float)
        J = np.broadcast_to(np.eye(6), (*delta.shape[:-1], 6, 6)).copy()
        J[..., 3:, 3:] = so3_right_jacobian(delta[..., 3:6])
        return J

    # --- the mean as the pipelines read it ------------------------------------------------
    @staticmethod
    def from_rpy_state(x: ArrayLike) -> Array:
        """``[p, q]`` of 6-DoF states ``[p, α, β, γ]``."""
        x = np.asarray(x, dtype=float)
        return np.concatenate([x[..., :3], matrix_to_quaternion(rpy_to_matrix(x[..., 3:6]))], axis=-1)

    @staticmethod
    def to_rpy_state(x: ArrayLike) -> Array:
        """``[p, α, β, γ]`` of means ``[p, q]`` (the roll/pitch/yaw are a read-out only)."""
        x = np.asarray(x, dtype=float)
        return np.concatenate([x[..., :3], matrix_to_rpy(quaternion_to_matrix(x[..., 3:7]))], axis=-1)

    @staticmethod
    def rotation(x: ArrayLike) -> Array:
        """``R`` of means ``[p, q]``."""
        return unit_quaternion_matrix(np.asarray(x, dtype=float)[..., 3:7])


class RotationTranslationScale(RotationTranslation):
    """The pose with the odometer's scale error: mean ``[p, q, s]`` (8 numbers), tangent
    ``[δp, δθ, δs]`` (7); the pose part as :class:`RotationTranslation`, ``s = ŝ + δs``."""

    mean_size = 8
    tangent_size = 7

    def retract(self, x: ArrayLike, delta: ArrayLike) -> Array:
        x = np.asarray(x, dtype=float)
        delta = np.asarray(delta, dtype=float)
        pose = super().retract(x[..., :7], delta[..., :6])
        s = x[..., 7:8] + delta[..., 6:7]
        return np.concatenate([pose, np.broadcast_to(s, (*pose.shape[:-1], 1))], axis=-1)

    def local(self, y: ArrayLike, x: ArrayLike) -> Array:
        y = np.asarray(y, dtype=float)
        x = np.asarray(x, dtype=float)
        pose = super().local(y[..., :7], x[..., :7])
        ds = y[..., 7:8] - x[..., 7:8]
        return np.concatenate([pose, np.broadcast_to(ds, (*pose.shape[:-1], 1))], axis=-1)

    def transport(self, delta: ArrayLike) -> Array:
        """``blockdiag(I, J_r(δθ), 1)`` (:meth:`RotationTranslation.transport`)."""
        delta = np.asarray(delta, dtype=float)
        J = np.broadcast_to(np.eye(7), (*delta.shape[:-1], 7, 7)).copy()
        J[..., :6, :6] = super().transport(delta[..., :6])
        return J


# ------------------------------------------------------------------------------------ planes


def tangent_basis(n: ArrayLike) -> Array:
    """Orthonormal bases ``[t1 t2]`` of the planes orthogonal to unit normals ``n`` (``(..., 3, 2)``).

    ``t1`` is built from the coordinate axis least aligned with ``n``; for a vertical wall this is
    the horizontal direction along the wall, for a floor the world x axis.
    """
    n = np.asarray(n, dtype=float)
    n = n / np.sqrt(np.sum(n * n, axis=-1, keepdims=True))
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    use_z = np.abs(nz) < TANGENT_SWITCH
    # t1 = e_z × n = (−n_y, n_x, 0) or, near the poles, e_x × n = (0, −n_z, n_y), normalized; written
    # out component by component (np.cross and np.stack cost more than the arithmetic on tiny arrays)
    out = np.empty((*n.shape, 2))
    inv = 1.0 / np.sqrt(np.where(use_z, nx * nx, nz * nz) + ny * ny)
    a = np.where(use_z, -ny, 0.0) * inv
    b = np.where(use_z, nx, -nz) * inv
    c = np.where(use_z, 0.0, ny) * inv
    out[..., 0, 0], out[..., 1, 0], out[..., 2, 0] = a, b, c
    out[..., 0, 1] = ny * c - nz * b      # t2 = n × t1
    out[..., 1, 1] = nz * a - nx * c
    out[..., 2, 1] = nx * b - ny * a
    return out




def sphere_exp(n: ArrayLike, v: ArrayLike) -> Array:
    """``Exp_n(v) = cos‖v‖ n + sin‖v‖ v/‖v‖`` for unit ``n`` and tangent vectors ``v ⊥ n`` (3-D)."""
    n = np.asarray(n, dtype=float)
    v = np.asarray(v, dtype=float)
    th = np.sqrt(np.sum(v * v, axis=-1))
    small = th < _SMALL
    sinc = np.where(small, 1.0 - th**2 / 6.0, np.sin(th) / np.where(small, 1.0, th))
    out = np.cos(th)[..., None] * n + sinc[..., None] * v
    return out / np.sqrt(np.sum(out * out, axis=-1, keepdims=True))


def sphere_log(m: ArrayLike, n: ArrayLike) -> Array:
    """``Log_n(m)``: the tangent vector at unit ``n`` of length ``∠(n, m)`` pointing toward unit ``m``."""
    m = np.asarray(m, dtype=float)
    n = np.asarray(n, dtype=float)
    c = np.sum(m * n, axis=-1)
    u = m - c[..., None] * n
    s = np.sqrt(np.sum(u * u, axis=-1))
    th = np.arctan2(s, c)
    small = (s < _SMALL) & (c > 0.0)
    # θ/s = (1 − s²/(3c²) + …)/c for small s (then c ≈ 1)
    cs = np.where(small, c, 1.0)
    k = np.where(small, (1.0 - s**2 / (3.0 * cs**2)) / cs, th / np.where(small, 1.0, s))
    return k[..., None] * u


class OrientedPlane:
    """A plane on S² × R: mean ``[n, d]`` (4 numbers, ``‖n‖ = 1``), tangent ``[δa, δb, δd]`` (3),
    ``n = Exp_n̂(B(n̂) [δa, δb])``, ``d = d̂ + δd`` (module docstring)."""

    euclidean = False
    mean_size = 4
    tangent_size = 3

    @staticmethod
    def basis(x: ArrayLike) -> Array:
        """``B(n̂)`` (``(..., 3, 2)``) of means ``[n, d]``."""
        return tangent_basis(np.asarray(x, dtype=float)[..., :3])

    def retract(self, x: ArrayLike, delta: ArrayLike, basis: Array | None = None) -> Array:
        """``x ⊞ δ``; ``basis``: ``B(n̂)`` of ``x`` if already computed."""
        x = np.asarray(x, dtype=float)
        delta = np.asarray(delta, dtype=float)
        B = self.basis(x) if basis is None else basis
        v = B[..., 0] * delta[..., 0:1] + B[..., 1] * delta[..., 1:2]      # B [δa, δb]
        n = sphere_exp(x[..., :3], v)
        return np.concatenate([n, (x[..., 3] + delta[..., 2])[..., None]], axis=-1)

    def local(self, y: ArrayLike, x: ArrayLike, basis: Array | None = None) -> Array:
        """``y ⊟ x``; ``basis``: ``B(n̂)`` of ``x`` if already computed."""
        y = np.asarray(y, dtype=float)
        x = np.asarray(x, dtype=float)
        B = self.basis(x) if basis is None else basis
        v = sphere_log(y[..., :3], x[..., :3])
        out = np.empty((*np.broadcast_shapes(y.shape, x.shape)[:-1], 3))
        out[..., 0] = np.sum(B[..., 0] * v, axis=-1)                        # Bᵀ v
        out[..., 1] = np.sum(B[..., 1] * v, axis=-1)
        out[..., 2] = y[..., 3] - x[..., 3]
        return out

    def embedding(self, x: ArrayLike, basis: Array | None = None) -> Array:
        """``T = ∂(x ⊞ δ)/∂δ`` at δ = 0 (``(..., 4, 3)`` = blockdiag(B(n̂), 1)): the ambient
        covariance of ``[n, d]`` is ``T P Tᵀ``."""
        B = self.basis(x) if basis is None else basis
        T = np.zeros((*B.shape[:-2], 4, 3))
        T[..., :3, :2] = B
        T[..., 3, 2] = 1.0
        return T

    def chart_noise(self, R: ArrayLike, x: ArrayLike, basis: Array | None = None) -> Array:
        """The covariance ``Tᵀ R T`` (3×3), in the tangent coordinates at ``x``, of a plane whose
        ambient ``[n, d]`` covariance is ``R`` (4×4; its radial normal part is dropped)."""
        T = self.embedding(x, basis)
        C = np.swapaxes(T, -1, -2) @ np.asarray(R, dtype=float) @ T
        return 0.5 * (C + np.swapaxes(C, -1, -2))

    @staticmethod
    def basis_changes(x: ArrayLike, y: ArrayLike) -> NDArray[np.bool_]:
        """Whether ``B`` switches construction between ``x`` and ``y = x ⊞ δ`` (``|n_z|`` crossing 0.9,
        see :func:`tangent_basis`): the new tangent coordinates are then rotated against the old
        ones, and the covariance must be transported whatever the size of ``δ``."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        return (np.abs(x[..., 2]) < TANGENT_SWITCH) != (np.abs(y[..., 2]) < TANGENT_SWITCH)

    def transport(self, delta: ArrayLike, x: ArrayLike, basis: Array | None = None,
                  moved_basis: Array | None = None) -> Array:
        """``J = ∂ local(x ⊞ (δ + ε), x ⊞ δ) / ∂ε`` at ε = 0 (3×3, vectorized over planes), exactly.

        With ``v = B(n̂) δ_ab`` (θ = ‖v‖) the geodesic from ``n̂`` turns about ``ω = n̂ × v``; the
        differential of ``Exp_n̂`` at ``v`` carries a tangent vector along ``v`` by the rotation
        ``Exp(ω)`` and one along ``ω`` by ``Exp(ω)`` scaled with ``sin θ/θ``, so
        ``J_ab = B(y)ᵀ (Exp(ω) − c ω ωᵀ) B(n̂)`` with ``c = (1 − sin θ/θ)/θ²`` (series
        ``1/6 − θ²/120`` below θ = 1e-4) and ``y = x ⊞ δ``; ``J_d = 1``. ``basis`` / ``moved_basis``:
        ``B`` at ``x`` and at ``x ⊞ δ`` if already computed."""
        x = np.asarray(x, dtype=float)
        delta = np.asarray(delta, dtype=float)
        B = self.basis(x) if basis is None else basis
        v = np.einsum("...ij,...j->...i", B, delta[..., :2])
        n = x[..., :3]
        w = np.cross(n, v)
        th = np.sqrt(np.sum(v * v, axis=-1))
        small = th < 1e-4
        ts = np.where(small, 1.0, th)
        c = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (1.0 - np.sin(ts) / ts) / ts**2)
        G = so3_exp(w) - c[..., None, None] * (w[..., :, None] * w[..., None, :])
        if moved_basis is None:
            moved_basis = self.basis(sphere_exp(n, v))
        J = np.zeros((*delta.shape[:-1], 3, 3))
        J[..., :2, :2] = np.swapaxes(moved_basis, -1, -2) @ G @ B
        J[..., 2, 2] = 1.0
        return J
