"""What every moment-matching rule shares: the result type and the weighted-moment reduction.

A rule approximates, for ``x ~ N(m, P)`` and ``y = f(x)``, the moments of the paper's eq 1:

    ȳ = E[f(x)],   P_y = E[(y − ȳ)(y − ȳ)ᵀ],   P_xy = E[(x − m)(y − ȳ)ᵀ].

Sigma-point rules (eqs 2-6 and Algorithm 1) place points ``χ_i = m + S ξ_i`` with ``S Sᵀ = P``
and weights ``w_i`` and reduce them as in eq 4. All arrays may carry a leading batch axis ``B``
(independent problems advancing in lock-step); ``f`` is then called once on all ``B · N`` points.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from .. import compiled
from ..errors import ParameterError
from ..linalg import sqrt_psd

Array = NDArray[np.float64]
#: the float64 dtype (compared by identity: quicker than ``dtype != np.float64``)
_F64 = np.dtype(np.float64)
#: ``residual(a, b) -> a − b`` with angles wrapped; broadcasts over leading axes.
Residual = Callable[[Array, Array], Array]
#: ``mean(Y, w) -> ȳ`` for points ``Y (..., N, k)`` and weights ``w (..., N)`` summing to one.
MeanFunction = Callable[[Array, Array], Array]
Function = Callable[[Array], Array]


@dataclass(slots=True)
class TransformResult:
    """Moments of ``y = f(x)``; unpacks as ``m_y, P_y, P_xy = result``.

    Attributes:
        mean: ``ȳ``, shape ``(k,)`` or ``(B, k)``.
        cov: ``P_y``, shape ``(k, k)`` or ``(B, k, k)`` (no noise added).
        cross: ``P_xy``, shape ``(n, k)`` or ``(B, n, k)``.
        n_iterations: iterations of the stochastic rule used (int, or ``(B,)`` when batched); 1 for
            deterministic rules.
        error: the stochastic rule's error estimate ``‖V_N‖`` of the mean (squared standard error),
            ``None`` for deterministic rules.
        n_evaluations: how many points ``f`` was evaluated at (per problem).
    """

    mean: Array
    cov: Array
    cross: Array
    n_iterations: int | NDArray[np.int64] = 1
    error: float | Array | None = None
    n_evaluations: int = 0

    def __iter__(self):
        return iter((self.mean, self.cov, self.cross))


class MomentRule(Protocol):
    """The interface every rule implements (EKF linearization, UKF, CKF, stochastic integration).

    Besides :meth:`transform`, the filter operations ask a rule two things:

    * :meth:`indefinite_possible` — whether its joint covariance of ``[x, f(x)]`` can fail to be
      positive semi-definite for an input of dimension ``n`` (negative weights); the filter then
      checks and repairs the conditional covariance (the PSD guard);
    * :attr:`symmetric_output` — whether the ``P_y`` it returns is exactly symmetric, so the
      filter need not symmetrize it again.
    """

    name: str
    #: whether ``transform(...).cov`` is exactly symmetric (bit for bit)
    symmetric_output: bool

    def indefinite_possible(self, n: int) -> bool:
        """Whether the joint covariance can be indefinite for an input of dimension ``n``."""
        ...

    def transform(
        self,
        f: Function,
        m: Array,
        P: Array,
        residual: Residual | None = None,
        mean: MeanFunction | None = None,
    ) -> TransformResult: ...


def check_shapes(m: Array, P: Array) -> tuple[Array, Array, bool]:
    """Validate the shapes of ``(m, P)``; return float arrays and whether batched."""
    if type(m) is not np.ndarray or m.dtype is not _F64:
        m = np.asarray(m, dtype=float)
    if type(P) is not np.ndarray or P.dtype is not _F64:
        P = np.asarray(P, dtype=float)
    if m.ndim not in (1, 2) or P.shape != (*m.shape, m.shape[-1]):
        raise ParameterError(f"mean of shape {m.shape} and covariance of shape {P.shape} do not match")
    return m, P, m.ndim == 2


def check_inputs(m: Array, P: Array) -> tuple[Array, Array, bool]:
    """Validate shapes and finiteness of ``(m, P)``; return float arrays and whether batched."""
    m, P, batched = check_shapes(m, P)
    if not (np.isfinite(m).all() and np.isfinite(P).all()):
        raise ParameterError("mean or covariance contains NaN or Inf")
    return m, P, batched


def evaluate(f: Function, X: Array) -> Array:
    """Evaluate ``f`` once on all points ``X (..., N, n)``, reshaped to ``(B·N, n)``."""
    lead = X.shape[:-1]
    if len(lead) == 1:
        Y = f(X)
    else:
        Y = f(X.reshape(-1, X.shape[-1]))
    if type(Y) is not np.ndarray or Y.dtype is not _F64:
        Y = np.asarray(Y, dtype=float)
    if Y.ndim == 1:
        Y = Y[:, None]
    count = math.prod(lead)
    if Y.ndim != 2 or Y.shape[0] != count:
        raise ParameterError(f"model returned an array of shape {Y.shape} for {count} points")
    return Y if len(lead) == 1 else Y.reshape(*lead, Y.shape[-1])


def weighted_mean(Y: Array, w: Array, residual: Residual | None, mean: MeanFunction | None) -> Array:
    """``ȳ = Σ w_i y_i`` (eq 4), or with a residual, ``y_ref + Σ w_i (y_i ⊖ y_ref)``.

    The residual form is valid for any weights summing to one, negative ones included (unlike the
    circular mean of sines and cosines), as long as the points spread less than π around the
    reference point ``y_ref = y_0``.
    """
    if mean is not None:
        return np.asarray(mean(Y, w), dtype=float)
    if residual is None:
        return np.einsum("...n,...nk->...k", w, Y)
    ref = Y[..., :1, :]
    return ref[..., 0, :] + np.einsum("...n,...nk->...k", w, residual(Y, ref))


def sigma_points(m: Array, S: Array, xi: Array) -> tuple[Array, Array]:
    """Points ``χ_i = m + S ξ_i`` and their deviations ``S ξ_i`` for unit points ``ξ (…, N, n)``."""
    dX = xi @ np.swapaxes(S, -1, -2)
    return m[..., None, :] + dX, dX


def points_of(m: Array, P: Array, xi: Array) -> tuple[Array, Array, Array, Array]:
    """Validated ``(m, P)`` (of shapes :func:`check_shapes` accepts) and the points
    ``χ_i = m + S ξ_i``, ``S Sᵀ = P`` (eq 3), with their deviations.

    When ``P`` (every member of a batch) is positive definite the compiled kernel does the
    factorization and the points in one call (a single problem: when its ``N·n²`` is at most
    :data:`~sigmaslam.compiled.MAX_WORK`); otherwise (a singular or indefinite ``P``, NaNs,
    numba absent) numpy validates, falls back to an eigen-decomposition square root, or raises.
    """
    batched = m.ndim == 2
    if compiled.AVAILABLE and m.shape[-1] <= compiled.MAX_DIMENSION:
        if batched:
            X, dX, ok = compiled.sigma_points_batch(m, P, xi if xi.ndim == 3 else xi[None])
        elif xi.size * m.shape[-1] <= compiled.MAX_WORK:  # N·n²: dispatch-bound, the kernel pays
            X, dX = np.empty(xi.shape), np.empty(xi.shape)
            ok = compiled.sigma_points(m, P, xi, X, dX)
        else:
            ok = False
        if ok:
            return m, P, X, dX
    m, P, _ = check_inputs(m, P)
    X, dX = sigma_points(m, sqrt_psd(P), xi)
    return m, P, X, dX


def reduce_moments(
    dX: Array, Y: Array, wm: Array, wc: Array, residual: Residual | None, mean: MeanFunction | None
) -> tuple[Array, Array, Array]:
    """Eq 4: ``ȳ``, ``P_y`` and ``P_xy`` of evaluated points ``Y (…, N, k)`` with deviations ``dX``.

    Covariances are centred moments (``y_i − ȳ`` first); the cross-covariance uses
    ``χ_i − m = S ξ_i`` exactly. One dispatch (:func:`sigmaslam.compiled.choose`): the compiled
    reduction (:func:`_moments_kernel`) where it applies, else the numpy reference
    (:func:`_moments_reference`); both give the same moments to round-off.
    """
    return compiled.choose(_moments_kernel, _moments_reference, dX, Y, wm, wc, residual, mean)


def _moments_reference(
    dX: Array, Y: Array, wm: Array, wc: Array, residual: Residual | None, mean: MeanFunction | None
) -> tuple[Array, Array, Array]:
    """The numpy reduction of eq 4, any batch shape: ``ȳ`` by :func:`weighted_mean`,
    ``P_y = sym(Σ wc_i dY_i dY_iᵀ)``, ``P_xy = Σ wc_i dX_i dY_iᵀ`` with ``dY_i = y_i ⊖ ȳ``."""
    y_mean = weighted_mean(Y, wm, residual, mean)
    dY = residual(Y, y_mean[..., None, :]) if residual is not None else Y - y_mean[..., None, :]
    wdY = wc[..., :, None] * dY
    P_y = np.swapaxes(wdY, -1, -2) @ dY
    P_xy = np.swapaxes(dX, -1, -2) @ wdY
    return y_mean, 0.5 * (P_y + np.swapaxes(P_y, -1, -2)), P_xy


def _moments_kernel(
    dX: Array, Y: Array, wm: Array, wc: Array, residual: Residual | None, mean: MeanFunction | None
) -> tuple[Array, Array, Array] | None:
    """The compiled reduction: the whole of eq 4 in one call for a single problem or a batch
    without a residual or mean function; for a single problem with one, the (numpy) mean and the
    compiled centred moments. ``None`` (nothing computed) for a batch with a residual or mean,
    more than :data:`~sigmaslam.compiled.MAX_DIMENSION` outputs, or a single problem of more than
    :data:`~sigmaslam.compiled.MAX_WORK` multiply-adds ``N·(n + k)·k``."""
    if Y.ndim not in (2, 3) or Y.shape[-1] > compiled.MAX_DIMENSION:
        return None
    plain = residual is None and mean is None
    if Y.ndim == 3:
        if not plain:
            return None
        return compiled.moments_batch(dX, np.ascontiguousarray(Y), wm.reshape(-1, wm.shape[-1]),
                                      wc.reshape(-1, wc.shape[-1]))
    if Y.size * (dX.shape[1] + Y.shape[1]) > compiled.MAX_WORK:  # N·(n + k)·k
        return None  # arithmetic-bound: numpy's BLAS is as fast
    if plain:
        k, n = Y.shape[1], dX.shape[1]
        y, P_y, P_xy = np.empty(k), np.empty((k, k)), np.empty((n, k))
        compiled.moments(dX, np.ascontiguousarray(Y), wm, wc, y, P_y, P_xy)
        return y, P_y, P_xy
    y_mean = weighted_mean(Y, wm, residual, mean)
    dY = residual(Y, y_mean[None, :]) if residual is not None else Y - y_mean[None, :]
    return (y_mean, *compiled.centred_moments(dX, np.ascontiguousarray(dY, dtype=float), wc))


class SigmaPointRule:
    """Base of the deterministic sigma-point rules: subclasses give unit points and weights."""

    name = "sigma-point"
    #: the reduction of eq 4 returns a symmetrized (or symmetric by construction) ``P_y``
    symmetric_output = True

    def indefinite_possible(self, n: int) -> bool:
        """Whether a mean or covariance weight is negative for dimension ``n``."""
        _, wm, wc = self.unit_points(n)
        return bool(np.any(wm < 0) or np.any(wc < 0))

    def _make_points(self, n: int) -> tuple[Array, Array, Array]:
        raise NotImplementedError

    def unit_points(self, n: int) -> tuple[Array, Array, Array]:
        """Unit points ``ξ (N, n)``, mean weights and covariance weights ``(N,)`` (cached per n)."""
        cache = self.__dict__.setdefault("_points_cache", {})
        if n not in cache:
            cache[n] = tuple(np.asarray(a) for a in self._make_points(n))
            for a in cache[n]:
                a.setflags(write=False)
        return cache[n]

    def transform(
        self,
        f: Function,
        m: Array,
        P: Array,
        residual: Residual | None = None,
        mean: MeanFunction | None = None,
    ) -> TransformResult:
        """Moments of ``y = f(x)``, ``x ~ N(m, P)`` by eqs 3-4 (batched over a leading axis)."""
        m, P, _ = check_shapes(m, P)
        xi, wm, wc = self.unit_points(m.shape[-1])
        m, P, X, dX = points_of(m, P, xi)
        y, Py, Pxy = reduce_moments(dX, evaluate(f, X), wm, wc, residual, mean)
        return TransformResult(y, Py, Pxy, 1, None, xi.shape[0])
