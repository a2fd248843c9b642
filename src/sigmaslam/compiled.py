"""Compiled kernels (numba, optional) for the small dense steps of the filter core.

A filter step on a small state is a few dozen numpy calls on arrays of a few dozen numbers, so its
cost is the ~1 µs of dispatch per call, not arithmetic. These kernels fuse such groups into one
call each:

* :func:`sigma_points` / :func:`sigma_points_batch` — Cholesky ``S Sᵀ = P`` and the points
  ``χ_i = m + S ξ_i`` (eq 3);
* :func:`moments` / :func:`centred_moments` / :func:`moments_batch` — the weighted reduction of
  eq 4;
* :func:`central_difference_points` / :func:`linearized_moments` — the EKF's numerical Jacobian
  and ``J P Jᵀ``, ``P Jᵀ``;
* :func:`gram_schmidt_q` — the orthogonal factor of a QR with positive ``diag R``, which for a
  standard-normal matrix is a Haar-random orthogonal matrix (Algorithm 1, step 2);
  :func:`stochastic_points` and :func:`draw_estimates` — the stacked point set of ``N`` draws and
  the per-draw estimates with the error estimate (steps 3-6);
* :func:`symmetric_sum` — ``sym(P_y + noise)`` with a finiteness check of the noise;
  :func:`innovation_sum` — the same for ``S = P_zz + R`` with the check of the measurement too;
* :func:`regression_guard` — the regression gain and the PSD guard of the conditional covariance;
* :func:`kalman_update` — the Cholesky-based gain and ``x⁺ = x⁻ + K ν``, ``P⁺ = P⁻ − K S Kᵀ``
  (eqs 11-13), in place;
* :func:`all_finite` — the finiteness check of an input, in one call.

Each kernel reports failure (a matrix that is not positive definite, a NaN) through a status
instead of raising, and then leaves its inputs untouched, so the caller falls back to the checked
numpy implementation, which repairs or raises the proper error. The numpy implementations are
the reference: both give the same result to round-off (tested).

**One dispatch.** A caller writes each step twice — a numpy reference function and a kernel
function that returns ``None`` when the kernel does not apply (shape, dtype, batch) or reports
failure — and calls :func:`choose`, the only place that reads :data:`AVAILABLE`. Inputs are
checked before the step that uses them, so both functions see the same, validated arguments; the
finiteness of a noise covariance is checked by the noise sum itself (:func:`symmetric_sum`,
:func:`innovation_sum` report it, the numpy reference raises).

numba is the ``fast`` extra (``pip install 'sigmaslam[fast]'``). Without it, or with the
environment variable ``SIGMASLAM_JIT=0``, :data:`AVAILABLE` is false and every caller uses numpy.
Compiled code is cached on disk (numba's ``cache=True``), so only the first run compiles.

**Loaded on first use.** Importing this module does not import numba: :data:`AVAILABLE` only
says that numba is installed and not switched off. Each kernel is a :class:`_LazyKernel` until
the first call of any kernel, which imports numba (~0.3 s of CPU) and compiles or loads from the
cache (~0.45 s for the set the filter uses) — :func:`load`. A process that never calls a kernel
(a planar run, which runs the filter on numpy: ``docs/filters.md``, "When the kernels pay") never
imports numba.
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


def _switched_off() -> bool:
    return os.environ.get("SIGMASLAM_JIT", "1").strip().lower() in ("0", "false", "no", "off")


#: whether numba is installed and not switched off by ``SIGMASLAM_JIT=0`` (numba not yet imported)
INSTALLED = not _switched_off() and importlib.util.find_spec("numba") is not None
#: whether the compiled kernels are in use (read at call time, so tests can switch it off)
AVAILABLE = INSTALLED
#: the numba module once :func:`load` has imported it, else ``None``
numba: Any = None
#: largest state dimension for the fused kernels; above it numpy's BLAS calls are as fast
MAX_DIMENSION = 64
#: largest work (multiply-adds, ``N·n²`` for the points, ``N·(n + k)·k`` for the reduction) of a
#: single problem for the points and moment kernels: below it a step is bound by numpy's per-call
#: dispatch, which the fused kernel saves; above it both are bound by the arithmetic and the kernel
#: is no faster (measured, ``docs/filters.md``, "When the kernels pay"), so numpy's BLAS serves
MAX_WORK = 2**19
#: largest n for which Gram-Schmidt beats LAPACK's QR for Haar matrices (measured, see benchmarks)
MAX_HAAR_DIMENSION = 40

#: below this many multiply-adds a product is computed in loops (a BLAS call costs more)
_LOOP_PRODUCT = 4096
#: :func:`kalman_update` status codes
UPDATE_OK, UPDATE_NOT_PD, UPDATE_ILL_CONDITIONED, UPDATE_NOT_FINITE = 0, 1, 2, 3


#: numba fastmath flags that allow vectorizing sums (round-off order only; NaN/Inf semantics kept)
_REASSOCIATE = {"reassoc", "contract"}

#: every kernel: name → (Python function, numba options)
_SOURCES: dict[str, tuple[Callable, dict]] = {}
#: name → the compiled dispatcher (or the Python function when numba failed to import), after load
_COMPILED: dict[str, Callable] = {}


class _LazyKernel:
    """Stands for the kernel ``name`` until :func:`load`; calling it loads the kernels first."""

    def __init__(self, fn: Callable) -> None:
        self.__name__, self.__doc__, self.__wrapped__ = fn.__name__, fn.__doc__, fn

    def __call__(self, *args):
        if not _COMPILED:
            load()
        return _COMPILED[self.__name__](*args)

    def __repr__(self) -> str:
        return f"<kernel {self.__name__} (not loaded)>"


def _jit(**options):
    def wrap(fn):
        _SOURCES[fn.__name__] = (fn, options)
        return _LazyKernel(fn)

    return wrap


def load() -> bool:
    """Import numba and put the compiled kernels in place of the lazy ones (once); whether numba
    is in use. Each dispatcher compiles, or loads from numba's cache, on its first call; the
    kernels calling each other resolve their callees here, at their own compilation. A module
    attribute that is no longer a :class:`_LazyKernel` (a test's spy) is left as it is. When
    numba fails to import, the kernels are the plain Python functions (the same results, slowly)
    and :data:`AVAILABLE` turns false, so the callers use numpy from then on."""
    global numba, AVAILABLE
    if _COMPILED:
        return numba is not None
    try:
        import numba as nb  # lazy: ~0.3 s of CPU, only for a process that calls a kernel
    except ImportError:
        nb = None
    space = globals()
    for name, (fn, options) in _SOURCES.items():
        if nb is not None:
            _COMPILED[name] = nb.njit(cache=True, nogil=True, **options)(fn)
        else:
            _COMPILED[name] = fn
        if isinstance(space.get(name), _LazyKernel):
            space[name] = _COMPILED[name]
    numba = nb
    if nb is None:
        AVAILABLE = False
    return nb is not None


def jit(fn: Callable) -> Callable | None:
    """``fn`` compiled by numba (cached on disk) when the kernels are in use, else ``None``; for
    kernels outside this module (the LZF decoder of :mod:`sigmaslam.datasets.lzf`)."""
    if not (AVAILABLE and load()):
        return None
    return numba.njit(cache=True, nogil=True)(fn)


@_jit()
def _cholesky_lower(A, L):  # pragma: no cover - compiled
    """Lower Cholesky factor of ``A`` into ``L``; False (``L`` partial) unless ``A`` is finite PD."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for p in range(j):
            d -= L[j, p] * L[j, p]
        if not d > 0.0:  # also catches NaN
            return False
        d = np.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            L[i, j] = s / d
    return True


@_jit()
def _forward_substitute(L, b, out):  # pragma: no cover - compiled
    """``out = L⁻¹ b`` for lower-triangular ``L`` (vectors may be strided views)."""
    for i in range(b.shape[0]):
        s = b[i]
        for p in range(i):
            s -= L[i, p] * out[p]
        out[i] = s / L[i, i]


@_jit()
def sigma_points(m, P, xi, X, dX):  # pragma: no cover - compiled
    """Points ``χ_i = m + S ξ_i`` (eq 3) into ``X`` and their deviations ``S ξ_i`` into ``dX``
    (both ``(N, n)``), with ``S`` the lower Cholesky factor of ``P``. Returns False (outputs
    undefined) when ``P`` is not positive definite or ``m`` or ``P`` is not finite."""
    n = m.shape[0]
    L = np.zeros((n, n))
    ok = _cholesky_lower(P, L)
    for i in range(n):
        ok = ok and np.isfinite(m[i])
        for j in range(i + 1, n):  # the factorization reads only the lower triangle
            ok = ok and np.isfinite(P[i, j])
    if not ok:
        return False
    N = xi.shape[0]
    if N * n * n > _LOOP_PRODUCT:
        dX[:, :] = np.dot(xi, L.T)
    else:
        for r in range(N):
            for i in range(n):
                s = 0.0
                for p in range(i + 1):
                    s += xi[r, p] * L[i, p]
                dX[r, i] = s
    for r in range(N):
        for i in range(n):
            X[r, i] = m[i] + dX[r, i]
    return True


@_jit()
def _product_tn(A, B):  # pragma: no cover - compiled
    """``AᵀB`` for ``A (N, a)``, ``B (N, b)``: loops when small, BLAS otherwise."""
    N, a = A.shape
    b = B.shape[1]
    if N * a * b > _LOOP_PRODUCT:
        return np.dot(A.T, B)
    C = np.zeros((a, b))
    for r in range(N):
        for i in range(a):
            v = A[r, i]
            for j in range(b):
                C[i, j] += v * B[r, j]
    return C


@_jit()
def _symmetric_product(A, B):  # pragma: no cover - compiled
    """``(AᵀB + BᵀA)/2`` for ``A, B (N, k)``."""
    C = _product_tn(A, B)
    k = C.shape[0]
    for i in range(k):
        for j in range(i + 1, k):
            c = 0.5 * (C[i, j] + C[j, i])
            C[i, j] = c
            C[j, i] = c
    return C


@_jit()
def moments(dX, Y, wm, wc, y, P_y, P_xy):  # pragma: no cover - compiled
    """Eq 4 for points ``Y (N, k)`` with deviations ``dX = χ − m``, into ``y``, ``P_y``, ``P_xy``:
    ``ȳ = Σ wm_i y_i``, ``P_y = Σ wc_i (y_i − ȳ)(y_i − ȳ)ᵀ`` (symmetric),
    ``P_xy = Σ wc_i (χ_i − m)(y_i − ȳ)ᵀ``."""
    N, k = Y.shape
    y[:] = 0.0
    for r in range(N):
        for j in range(k):
            y[j] += wm[r] * Y[r, j]
    Pc, Pxc = centred_moments(dX, Y - y, wc)
    P_y[:, :] = Pc
    P_xy[:, :] = Pxc


@_jit()
def centred_moments(dX, dY, wc):  # pragma: no cover - compiled
    """``P_y = Σ wc_i dY_i dY_iᵀ`` (symmetric) and ``P_xy = Σ wc_i dX_i dY_iᵀ`` for deviations
    ``dY (N, k)`` already centred (and angle-wrapped) by the caller."""
    wdY = dY * wc.reshape(-1, 1)
    return _symmetric_product(wdY, dY), _product_tn(dX, wdY)


@_jit()
def symmetric_sum(A, B, C):  # pragma: no cover - compiled
    """``C = (A + Aᵀ + B + Bᵀ)/2``; returns whether ``B`` (a noise covariance) is finite."""
    k = A.shape[0]
    finite = True
    for i in range(k):
        for j in range(i, k):
            finite = finite and np.isfinite(B[i, j]) and np.isfinite(B[j, i])
            c = 0.5 * (A[i, j] + A[j, i] + B[i, j] + B[j, i])
            C[i, j] = c
            C[j, i] = c
    return finite


@_jit()
def innovation_sum(A, B, z, C):  # pragma: no cover - compiled
    """:func:`symmetric_sum` ``C = sym(A + B)`` of a predicted-measurement covariance and its noise;
    returns whether ``B`` and the measurement ``z`` are finite (the update's input check, fused)."""
    finite = symmetric_sum(A, B, C)
    for v in z:
        finite = finite and np.isfinite(v)
    return finite


@_jit()
def kalman_update(x, P, Pxz, S, nu, max_condition, check, check_all, rtol):  # pragma: no cover
    """In place ``x += K ν``, ``P ← sym(P) − K S Kᵀ`` with ``K = P_xz S⁻¹`` (eqs 11-13).

    Through ``S = L Lᵀ``: ``W = P_xz L⁻ᵀ``, ``K ν = W (L⁻¹ ν)`` and ``K S Kᵀ = W Wᵀ``; only the
    upper triangle of ``P`` is computed and mirrored. Returns ``(status, NIS, log det S)``; on any
    status but :data:`UPDATE_OK` nothing is written: S not PD, a NaN, or
    :data:`UPDATE_ILL_CONDITIONED` (the Joseph form is called for) when the condition number of S
    exceeds ``max_condition`` or the block ``P_cc − W_c W_cᵀ`` of the components ``check`` (all of
    them with ``check_all``) would not be PSD up to ``rtol`` (cancellation).
    """
    n, k = Pxz.shape
    L = np.zeros((k, k))
    if not _cholesky_lower(S, L):
        return UPDATE_NOT_PD, 0.0, 0.0
    dmin, dmax = L[0, 0], L[0, 0]
    for i in range(k):
        dmin = min(dmin, L[i, i])
        dmax = max(dmax, L[i, i])
    if (dmax / dmin) ** 2 > max_condition:
        return UPDATE_ILL_CONDITIONED, 0.0, 0.0
    white = np.empty(k)  # L⁻¹ ν
    _forward_substitute(L, nu, white)
    W = np.empty((n, k))  # rows: L⁻¹ P_xz[r]
    for r in range(n):
        _forward_substitute(L, Pxz[r], W[r])
    finite = True
    for i in range(k):
        finite = finite and np.isfinite(white[i])
    for r in range(n):
        for i in range(k):
            finite = finite and np.isfinite(W[r, i])
    if not finite:
        return UPDATE_NOT_FINITE, 0.0, 0.0
    c = n if check_all else check.shape[0]
    if c > 0:
        C = np.empty((c, c))
        for a in range(c):
            ia = a if check_all else check[a]
            for b in range(a, c):
                ib = b if check_all else check[b]
                s = 0.5 * (P[ia, ib] + P[ib, ia])
                for i in range(k):
                    s -= W[ia, i] * W[ib, i]
                C[a, b] = s
                C[b, a] = s
        if not _is_psd(C, rtol):
            return UPDATE_ILL_CONDITIONED, 0.0, 0.0
    for r in range(n):
        s = 0.0
        for i in range(k):
            s += W[r, i] * white[i]
        x[r] += s
    for r in range(n):
        for c in range(r, n):
            s = 0.5 * (P[r, c] + P[c, r])
            for i in range(k):
                s -= W[r, i] * W[c, i]
            P[r, c] = s
            P[c, r] = s
    nis, log_det = 0.0, 0.0
    for i in range(k):
        nis += white[i] * white[i]
        log_det += 2.0 * np.log(L[i, i])
    return UPDATE_OK, nis, log_det


@_jit(fastmath=True)
def gram_schmidt_q(Z):  # pragma: no cover - compiled
    """``Q`` of ``Z = Q R`` with ``diag R > 0`` for each ``Z[b] (n, n)``, by modified Gram-Schmidt,
    orthogonal to round-off: a column is orthogonalized a second time when the first pass removed
    more than half its norm (Kahan-Parlett "twice is enough"), where cancellation can lose
    orthogonality.

    For standard-normal ``Z`` this is the Haar-distributed ``Q`` (the same matrix LAPACK's QR gives
    after its sign correction).
    """
    B, n, _ = Z.shape
    Q = np.empty_like(Z)
    A = np.empty((n, n))
    v = np.empty(n)
    for b in range(B):
        for j in range(n):  # A's rows are the orthonormalized columns of Z[b]
            before = 0.0
            for i in range(n):
                v[i] = Z[b, i, j]
                before += v[i] * v[i]
            for _ in range(2):
                for p in range(j):
                    d = 0.0
                    for i in range(n):
                        d += A[p, i] * v[i]
                    for i in range(n):
                        v[i] -= d * A[p, i]
                s = 0.0
                for i in range(n):
                    s += v[i] * v[i]
                if s > 0.25 * before:
                    break
                before = s
            s = np.sqrt(s)
            for i in range(n):
                A[j, i] = v[i] / s
        for i in range(n):
            for j in range(n):
                Q[b, i, j] = A[j, i]
    return Q


@_jit()
def _cholesky_solve(L, B):  # pragma: no cover - compiled
    """``X = (L Lᵀ)⁻¹ B`` by forward and back substitution, for ``B (n, k)``."""
    n, k = B.shape
    X = np.empty((n, k))
    for c in range(k):
        _forward_substitute(L, B[:, c], X[:, c])
        for i in range(n - 1, -1, -1):
            s = X[i, c]
            for p in range(i + 1, n):
                s -= L[p, i] * X[p, c]
            X[i, c] = s / L[i, i]
    return X


@_jit()
def _symmetrized(A):  # pragma: no cover - compiled
    return 0.5 * (A + A.T)


@_jit()
def _is_psd(M, rtol):  # pragma: no cover - compiled
    """Cholesky of ``M + rtol · max|diag M| · I`` succeeds (as :func:`sigmaslam.linalg.is_psd`)."""
    n = M.shape[0]
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(M[i, i]))
    J = M.copy()
    for i in range(n):
        J[i, i] += rtol * max(scale, 1e-300)
    return _cholesky_lower(J, np.zeros((n, n)))


@_jit()
def regression_guard(Pss, Psy, Pyy):  # pragma: no cover - compiled
    """The regression gain ``G = P_ss⁻¹ P_sy`` and ``P_yy`` with its conditional part made PSD.

    The conditional covariance ``C = P_yy − P_syᵀ G`` is left alone when it is PSD up to
    ``1e-10 · max|diag C|``; otherwise, if its smallest eigenvalue is below ``−1e-10 · max|λ|``, it
    is replaced by its projection ``V max(Λ, 0) Vᵀ`` (as :func:`sigmaslam.linalg.project_psd`).
    Returns ``(ok, G, sym(P_yy) + fix, repaired)``; ``ok`` is False when ``P_ss`` is not positive
    definite (the caller then uses the pseudo-inverse).
    """
    ns = Pss.shape[0]
    L = np.zeros((ns, ns))
    if not _cholesky_lower(Pss, L):
        return False, np.zeros((0, 0)), np.zeros((0, 0)), False
    gain = _cholesky_solve(L, Psy)
    C = _symmetrized(Pyy - np.dot(Psy.T, gain))
    out = _symmetrized(Pyy)
    if _is_psd(C, 1e-10):
        return True, gain, out, False
    lam, V = np.linalg.eigh(C)
    top = 0.0
    for v in lam:
        top = max(top, abs(v))
    if not lam[0] < -1e-10 * max(top, 1e-300):
        return True, gain, out, False
    fixed = np.dot(V * np.maximum(lam, 0.0), V.T)
    return True, gain, out + _symmetrized(fixed) - C, True


@_jit()
def roundoff_margin(Pss, gain, Pyy, delta):  # pragma: no cover - compiled
    """``P_yy + δ Gᵀ diag(P_ss)₊ G`` for ``B`` problems ``(B, n_s, n_s)``, ``(B, n_s, n_y)``,
    ``(B, n_y, n_y)`` (the filter's round-off margin of a regression, see
    :func:`sigmaslam.filter._roundoff_margin`). Returns a new array."""
    B, ns, ny = gain.shape
    out = np.empty((B, ny, ny))
    d = np.empty(ns)
    for b in range(B):
        for s in range(ns):
            d[s] = delta * max(Pss[b, s, s], 0.0)
        for i in range(ny):
            for j in range(i, ny):
                acc = 0.0
                for s in range(ns):
                    acc += d[s] * gain[b, s, i] * gain[b, s, j]
                out[b, i, j] = Pyy[b, i, j] + acc
                if j > i:
                    out[b, j, i] = Pyy[b, j, i] + acc
    return out


@_jit()
def stochastic_points(Q, rho2):  # pragma: no cover - compiled
    """The stacked unit points of ``N`` draws of the stochastic set (Algorithm 1, steps 2-5).

    Row 0 is the shared centre ``ξ_0 = 0``; draw ``d`` occupies rows ``1 + 2n·d …``: first
    ``ρ_d Q_d e_i`` (``i = 1..n``), then their negatives. Returns ``(ξ, w_0, w_i)`` with
    ``w_0 = 1 − n/ρ²`` and ``w_i = 1/(2ρ²)`` per draw.
    """
    N, n, _ = Q.shape
    xi = np.zeros((1 + 2 * n * N, n))
    w0 = np.empty(N)
    wi = np.empty(N)
    for d in range(N):
        rho = np.sqrt(rho2[d])
        w0[d] = 1.0 - n / rho2[d]
        wi[d] = 1.0 / (2.0 * rho2[d])
        base = 1 + 2 * n * d
        for i in range(n):
            for j in range(n):
                v = rho * Q[d, j, i]
                xi[base + i, j] = v
                xi[base + n + i, j] = -v
    return xi, w0, wi


@_jit()
def draw_estimates(dev, w0, wi):  # pragma: no cover - compiled
    """Per-draw estimates and the weights of the stacked set with every draw weighted ``1/N``.

    ``dev (2n·N, k)`` are ``g(χ_{d,±i}) ⊖ g(m)`` in draw order. Returns ``SR (N, k)`` with
    ``SR_d = w_i,d Σ_i dev_{d,±i}`` (step 6 as a deviation from ``g(m)``), the weights
    ``(1 + 2n·N,)`` and ``‖V_N‖ = ‖var(SR_d)/N‖`` (∞ for a single draw).
    """
    N = w0.shape[0]
    per = dev.shape[0] // N
    k = dev.shape[1]
    SR = np.zeros((N, k))
    w = np.empty(1 + per * N)
    w[0] = 0.0
    for d in range(N):
        for j in range(per):
            for c in range(k):
                SR[d, c] += dev[d * per + j, c]
            w[1 + d * per + j] = wi[d] / N
        for c in range(k):
            SR[d, c] *= wi[d]
        w[0] += w0[d] / N
    if N < 2:
        return SR, w, np.inf
    total = 0.0
    for c in range(k):
        mean = 0.0
        for d in range(N):
            mean += SR[d, c]
        mean /= N
        var = 0.0
        for d in range(N):
            var += (SR[d, c] - mean) ** 2
        var /= (N - 1) * N
        total += var * var
    return SR, w, np.sqrt(total)


@_jit(fastmath=_REASSOCIATE)
def sigma_points_batch(m, P, xi):  # pragma: no cover - compiled
    """:func:`sigma_points` for ``B`` problems: ``m (B, n)``, ``P (B, n, n)`` and unit points
    ``ξ (1 or B, N, n)``; ``ok`` is False unless every ``P[b]`` is positive definite and finite."""
    B, n = m.shape
    N = xi.shape[1]
    X = np.empty((B, N, n))
    dX = np.empty((B, N, n))
    L = np.zeros((n, n))
    for b in range(B):
        if not _cholesky_lower(P[b], L):
            return X, dX, False
        for i in range(n):
            if not np.isfinite(m[b, i]):
                return X, dX, False
            for j in range(i + 1, n):
                if not np.isfinite(P[b, i, j]):
                    return X, dX, False
        xb = xi[b if xi.shape[0] > 1 else 0]
        for r in range(N):
            for i in range(n):
                s = 0.0
                for p in range(i + 1):
                    s += xb[r, p] * L[i, p]
                dX[b, r, i] = s
                X[b, r, i] = m[b, i] + s
    return X, dX, True


@_jit(fastmath=_REASSOCIATE)
def moments_batch(dX, Y, wm, wc):  # pragma: no cover - compiled
    """:func:`moments` for ``B`` problems: ``dX (B, N, n)``, ``Y (B, N, k)``, weights ``(1 or B, N)``."""
    B, N, k = Y.shape
    n = dX.shape[2]
    y = np.zeros((B, k))
    Py = np.zeros((B, k, k))
    Pxy = np.zeros((B, n, k))
    d = np.empty(k)
    for b in range(B):
        wmb = wm[b if wm.shape[0] > 1 else 0]
        wcb = wc[b if wc.shape[0] > 1 else 0]
        for r in range(N):
            for j in range(k):
                y[b, j] += wmb[r] * Y[b, r, j]
        for r in range(N):
            w = wcb[r]
            for j in range(k):
                d[j] = Y[b, r, j] - y[b, j]
            for i in range(k):
                v = w * d[i]
                for j in range(i, k):
                    Py[b, i, j] += v * d[j]
            for i in range(n):
                v = w * dX[b, r, i]
                for j in range(k):
                    Pxy[b, i, j] += v * d[j]
        for i in range(k):
            for j in range(i + 1, k):
                Py[b, j, i] = Py[b, i, j]
    return y, Py, Pxy


def choose(kernel: Callable[..., T | None], reference: Callable[..., T], *args) -> T:
    """``kernel(*args)`` when the compiled kernels are in use and it returns a result, else
    ``reference(*args)``.

    The kernel function returns ``None`` when its kernel does not apply to the arguments or
    reported failure by its status; it has then written nothing, so the reference starts from the
    same inputs. :data:`AVAILABLE` is read at call time (tests switch it off).
    """
    if AVAILABLE:
        out = kernel(*args)
        if out is not None:
            return out
    return reference(*args)


@_jit()
def _finite_1(a):  # pragma: no cover - compiled
    for v in a.flat:  # any layout (broadcast views included)
        if not np.isfinite(v):
            return False
    return True


@_jit()
def finite_pair(a, b):  # pragma: no cover - compiled
    """Whether every entry of ``a`` and of ``b`` is finite (compiled; see :func:`all_finite`)."""
    return _finite_1(a) and _finite_1(b)


def all_finite(a: np.ndarray, b: np.ndarray | None = None) -> bool:
    """Whether every entry of the float arrays ``a`` (and ``b``) is finite: one compiled call when
    the kernels are in use (a predicate: the same answer either way), else ``np.isfinite``."""
    if AVAILABLE:
        return _finite_1(a) if b is None else finite_pair(a, b)
    return bool(np.isfinite(a).all()) and (b is None or bool(np.isfinite(b).all()))


@contextmanager
def disabled() -> Iterator[None]:
    """Within the block, every caller uses the numpy implementations (for comparisons)."""
    global AVAILABLE
    saved, AVAILABLE = AVAILABLE, False
    try:
        yield
    finally:
        AVAILABLE = saved


def describe() -> str:
    """The numerical backend of this process: ``"compiled kernels (numba X.Y)"`` once a kernel has
    been loaded and they are in use, else numpy only and why (numba is not imported for this)."""
    if AVAILABLE and numba is not None:
        return f"compiled kernels (numba {numba.__version__})"
    if AVAILABLE:
        return "numpy only (compiled kernels available, not used)"
    if not INSTALLED:
        return "numpy only (kernels switched off)" if _switched_off() else "numpy only (numba not installed)"
    if _COMPILED and numba is None:
        return "numpy only (numba failed to import)"
    return "numpy only (kernels switched off)"


@_jit()
def central_difference_points(m, h, X):  # pragma: no cover - compiled
    """``X (2n + 1, n)``: ``m``, then ``m + h_i e_i``, then ``m − h_i e_i`` (central differences)."""
    n = m.shape[0]
    for r in range(2 * n + 1):
        for j in range(n):
            X[r, j] = m[j]
    for i in range(n):
        X[1 + i, i] += h[i]
        X[1 + n + i, i] -= h[i]


@_jit()
def linearized_moments(diff, h, P, J, P_y, P_xy):  # pragma: no cover - compiled
    """EKF moments from central differences ``diff (n, k) = f(m + h_i e_i) ⊖ f(m − h_i e_i)``:
    ``J = diffᵀ / 2h`` into ``J (k, n)``, ``P_xy = P Jᵀ`` and ``P_y = J P Jᵀ`` (symmetric)."""
    n, k = diff.shape
    for i in range(n):
        for a in range(k):
            J[a, i] = diff[i, a] / (2.0 * h[i])
    for r in range(n):
        for a in range(k):
            s = 0.0
            for i in range(n):
                s += P[r, i] * J[a, i]
            P_xy[r, a] = s
    for a in range(k):
        for b in range(a, k):
            s = 0.0
            for i in range(n):
                s += J[a, i] * P_xy[i, b]
            P_y[a, b] = s
    for a in range(k):
        for b in range(a + 1, k):
            P_y[b, a] = P_y[a, b]
