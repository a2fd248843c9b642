"""Numerically safe linear algebra for covariances (bottom layer: numpy/scipy only).

Everything here accepts a leading batch axis: ``(n, n)`` or ``(B, n, n)`` matrices. No explicit
inverse is ever formed; solves go through Cholesky factors, with an eigen-decomposition fallback
for matrices that are only positive *semi*-definite (a vehicle with zero initial covariance, a
rank-deficient plane covariance).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def symmetrize(P: Array) -> Array:
    """``(P + Pᵀ) / 2`` over the last two axes."""
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def _eigh_sqrt(P: Array) -> Array:
    lam, V = np.linalg.eigh(symmetrize(P))
    return V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]


def sqrt_psd(P: Array) -> Array:
    """A square root ``S`` with ``S Sᵀ = P`` (lower Cholesky factor when P is positive definite).

    Falls back to the symmetric eigen-decomposition (negative eigenvalues clipped to zero) when the
    Cholesky factorization fails, so a singular or slightly indefinite P still gives a valid set of
    sigma points instead of an exception.
    """
    try:
        return np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return _eigh_sqrt(P)


def solve_psd(A: Array, B: Array, rcond: float = 1e-12) -> Array:
    """Solve ``A X = B`` for symmetric positive (semi-)definite ``A`` without forming ``A⁻¹``.

    A Cholesky factorization tests positive definiteness first; when ``A`` is singular the
    minimum-norm (pseudo-inverse) solution on the range of ``A`` is returned, which is the correct
    regression gain ``P_ss⁺ P_sy`` of a Gaussian whose sub-block has zero variance in some
    directions (a vehicle with zero initial covariance).
    """
    try:
        np.linalg.cholesky(A)  # raises when A (or any member of a batch) is not PD
        return np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        lam, V = np.linalg.eigh(symmetrize(A))
        top = np.max(np.abs(lam), axis=-1, keepdims=True)
        inv = np.where(lam > rcond * np.maximum(top, 1e-300), 1.0 / np.where(lam == 0, 1.0, lam), 0.0)
        Vt_B = np.swapaxes(V, -1, -2) @ B
        return V @ (inv[..., :, None] * Vt_B)


def is_psd(M: Array, rtol: float = 1e-10) -> bool:
    """Whether every member of ``M`` is positive semi-definite up to ``rtol · max|diag|``.

    One Cholesky of ``M + rtol · max|diag| · I`` (cheap), instead of an eigen-decomposition.
    """
    scale = np.max(np.abs(np.diagonal(M, axis1=-2, axis2=-1)), axis=-1, initial=0.0)
    jitter = rtol * np.maximum(scale, 1e-300)
    try:
        np.linalg.cholesky(M + jitter[..., None, None] * np.eye(M.shape[-1]))
        return True
    except np.linalg.LinAlgError:
        return False


def clip_eigenvalues(M: Array, floor: Array | float) -> Array:
    """``V · max(Λ, floor) · Vᵀ`` of symmetric ``M``: every eigenvalue lifted to at least ``floor``."""
    lam, V = np.linalg.eigh(symmetrize(M))
    lam = np.maximum(lam, np.asarray(floor, dtype=float)[..., None])
    return (V * lam[..., None, :]) @ np.swapaxes(V, -1, -2)


def project_psd(M: Array, floor: float = 0.0) -> tuple[Array, NDArray[np.bool_]]:
    """Nearest symmetric matrix with eigenvalues ``≥ floor`` and a mask of which members changed.

    A member is changed only when its smallest eigenvalue is below ``-tol`` with
    ``tol = 1e-10 · max|λ|`` (plus ``floor``): round-off is left alone. The common case (already
    PSD) costs one Cholesky factorization.
    """
    Ms = symmetrize(M)
    if floor == 0.0 and is_psd(Ms):
        return Ms, np.zeros(Ms.shape[:-2], dtype=bool)
    lam, V = np.linalg.eigh(Ms)
    top = np.max(np.abs(lam), axis=-1)
    bad = lam[..., 0] < floor - 1e-10 * np.maximum(top, 1e-300)
    if not np.any(bad):
        return Ms, np.asarray(bad)
    fixed = (V * np.clip(lam, floor, None)[..., None, :]) @ np.swapaxes(V, -1, -2)
    if Ms.ndim == 2:
        return fixed, np.asarray(bad)
    out = np.where(bad[:, None, None], fixed, Ms)
    return out, bad


def block_diag(A: Array, B: Array) -> Array:
    """Block-diagonal ``[[A, 0], [0, B]]`` over the last two axes (batch axes broadcast)."""
    lead = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    na, nb = A.shape[-1], B.shape[-1]
    out = np.zeros((*lead, na + nb, na + nb))
    out[..., :na, :na] = A
    out[..., na:, na:] = B
    return out
