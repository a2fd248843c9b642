"""Poses between time stamps: linear in translation, SLERP in rotation.

A pose stream (odometry messages, a ``/tf`` edge, a TUM file) is sampled at its own times; a scan
needs the pose at its stamp. Between the samples ``t_i ≤ t ≤ t_{i+1}``, with ``α = (t − t_i) /
(t_{i+1} − t_i)``: ``p(t) = (1 − α) p_i + α p_{i+1}`` and ``q(t) = q_i (q_i⁻¹ q_{i+1})^α``, the
constant-rate rotation from ``q_i`` to ``q_{i+1}`` along the shorter arc (spherical linear
interpolation). A stamp equal to a sample returns that sample's pose. Stamps outside
``[t_0, t_{N−1}]`` have no pose (reported, never extrapolated).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from ..geometry import make_pose, matrix_to_quaternion, quaternion_to_matrix

Array = NDArray[np.float64]

__all__ = ["interpolate_poses", "slerp"]


def slerp(q0: ArrayLike, q1: ArrayLike, alpha: ArrayLike) -> Array:
    """Spherical linear interpolation of unit quaternions ``[qx qy qz qw]`` (``(..., 4)`` each) at
    fractions ``alpha`` ``(...)``: ``q0`` at 0, ``q1`` at 1, the shorter arc between (``q1`` is
    negated when ``q0·q1 < 0``). Nearly equal quaternions (angle < 1e-6 rad) are blended linearly
    and renormalized, which is exact to first order there."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    a = np.asarray(alpha, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    sin_t = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / sin_t)
    w1 = np.where(small, a, np.sin(a * theta) / sin_t)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate_poses(times: ArrayLike, poses: ArrayLike,
                      query: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
    """Poses ``(M, 4, 4)`` at the times ``query`` ``(M,)`` from samples ``poses`` ``(N, 4, 4)`` at
    increasing ``times`` ``(N,)``, and a mask ``(M,)`` of the query times inside ``[t_0, t_{N−1}]``.

    Outside the span the pose is NaN and the mask False. Equal consecutive times are allowed (the
    later sample wins at that time). Use times relative to a nearby origin (e.g. nanoseconds since
    the first message, as float) so that ``α`` keeps its precision.
    """
    t = np.asarray(times, dtype=float)
    T = np.asarray(poses, dtype=float)
    tq = np.asarray(query, dtype=float)
    if t.ndim != 1 or T.shape != (t.size, 4, 4):
        raise ParameterError(f"need times (N,) and poses (N, 4, 4), got {t.shape} and {T.shape}")
    if t.size == 0:
        return np.full((tq.size, 4, 4), np.nan), np.zeros(tq.size, dtype=bool)
    if np.any(np.diff(t) < 0) or not np.all(np.isfinite(t)):
        raise ParameterError("pose times must be finite and non-decreasing")
    inside = (tq >= t[0]) & (tq <= t[-1])
    out = np.full((tq.size, 4, 4), np.nan)
    if not inside.any():
        return out, inside
    tin = tq[inside]
    # segment i with t_i <= tq < t_{i+1}; the last sample time maps onto the last segment's end
    i = np.clip(np.searchsorted(t, tin, side="right") - 1, 0, max(t.size - 2, 0))
    j = np.minimum(i + 1, t.size - 1)
    span = t[j] - t[i]
    alpha = np.where(span > 0, (tin - t[i]) / np.where(span > 0, span, 1.0), 1.0)
    alpha = np.clip(alpha, 0.0, 1.0)
    q = matrix_to_quaternion(T[:, :3, :3])
    rot = quaternion_to_matrix(slerp(q[i], q[j], alpha))
    exact_i, exact_j = alpha == 0.0, alpha == 1.0  # a stamp on a sample: that sample's rotation, as given
    rot[exact_i] = T[i[exact_i], :3, :3]
    rot[exact_j] = T[j[exact_j], :3, :3]
    a = alpha[:, None]
    pos = (1.0 - a) * T[i, :3, 3] + a * T[j, :3, 3]
    out[inside] = make_pose(rot, pos)
    return out, inside
