"""Gaussian filter operations on ``(x, P)`` with any moment-matching rule (paper §2.3, §3.2-3.3).

* :func:`predict` — time update, eqs 8-10 / 17, control noise handled by augmenting the state with
  the control (eq 22) and optional additive process noise (eq 7);
* :func:`update` — measurement update, eqs 11-13 / 18 / 24-25;
* :func:`augment_moments` / :func:`augment` — state augmentation with new components
  ``y = g(x_s, z)``, eq 26.

**Sub-states.** Each operation may act on a sub-state ``s`` (``indices``): the rule runs on
``(x_s, P_ss)`` only and the result reaches the rest ``r`` of the state by statistical linear
regression, ``P_ry = P_rs P_ss⁻¹ P_sy`` — exact for the Gaussian conditional, and what makes a SLAM
update O(n²) and a prediction O(n). ``indices=None`` is the full-state formulation.

**In place.** :func:`predict` and :func:`update` overwrite ``x`` and ``P`` (so a prediction really
costs O(n), not an O(n²) copy); :func:`augment` returns new, larger arrays.

**Batch axis.** ``x (B, n)`` and ``P (B, n, n)`` hold B independent problems advancing in
lock-step (same indices); controls, measurements and noise may be per problem (leading ``B``) or
shared.

**Covariance health.** Rules with negative weights (the stochastic rule's ``w_0``) can produce a
joint covariance that is not positive semi-definite. Every operation checks the conditional
covariance it adds (the Schur complement ``P_yy − P_ys P_ss⁻¹ P_sy``, i.e. the noise part) and, if it
is indefinite, projects it onto the PSD cone; such repairs are counted in :class:`CovarianceHealth`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from . import compiled
from .choices import ROBUST_KINDS
from .errors import ParameterError
from .gaussian.base import MomentRule, Residual, TransformResult
from .linalg import block_diag, clip_eigenvalues, is_psd, project_psd, solve_psd, symmetrize

Array = NDArray[np.float64]
#: ``joseph="auto"`` switches to the Joseph form above this condition number of ``S``
JOSEPH_CONDITION = 1e8
#: ... and when the standard form would leave the observed block indefinite beyond this relative
#: tolerance (checked for observed blocks of up to DEFINITENESS_CHECK_MAX components)
DEFINITENESS_RTOL = 1e-12
DEFINITENESS_CHECK_MAX = 64
_NO_INDICES = np.zeros(0, dtype=np.intp)
#: index arrays up to this size are validated with Python's builtins (see :func:`_indices`)
_FEW_INDICES = 32
_F64 = np.dtype(np.float64)
LOG_2PI = float(np.log(2.0 * np.pi))
#: relative round-off a stored prior carries per component pair, in units of ε·n_s (see
#: :func:`_roundoff_margin`)
ROUNDOFF_FACTOR = 2.0
_EPS = float(np.finfo(np.float64).eps)


@dataclass
class CovarianceHealth:
    """Counts of covariance repairs: how often a rule's output had to be made PSD."""

    checks: int = 0
    repairs: int = 0
    by_operation: dict[str, int] = field(default_factory=dict)

    def record(self, operation: str, n_checked: int, n_repaired: int) -> None:
        self.checks += n_checked
        if n_repaired:
            self.repairs += n_repaired
            self.by_operation[operation] = self.by_operation.get(operation, 0) + n_repaired

    def as_dict(self) -> dict:
        return {"checks": self.checks, "repairs": self.repairs, "by_operation": dict(self.by_operation)}


@dataclass(slots=True)
class UpdateRecord:
    """What a measurement update saw: innovation ``ν = z ⊖ ẑ``, its covariance ``S = P_zz + R``,
    the normalized innovation squared ``NIS = νᵀ S⁻¹ ν`` and the Gaussian log-likelihood.

    For a robust update (``update(..., robust=...)``) these stay the values of the original,
    unweighted innovation; ``weights`` holds the final weight of each measurement block
    (``(m,)`` or ``(B, m)``) and ``robust_iterations`` the fixed-point iterations made
    (``None`` and 0 for a Gaussian update).
    """

    innovation: Array
    innovation_cov: Array
    nis: Array | float
    log_likelihood: Array | float
    predicted: Array
    n_iterations: int | NDArray[np.int64] = 1
    weights: Array | None = None
    robust_iterations: int = 0




@dataclass(frozen=True, slots=True)
class RobustLoss:
    """An M-estimation loss for :func:`update` (``robust=``), applied per measurement block.

    With ``r`` the Mahalanobis norm of a block's residual in units of its noise ``R_i``
    (``r² = e_iᵀ R_i⁻¹ e_i``, ``k_i`` components), the weight ``w = ψ(r)/r`` is

    * ``"huber"``: ``w = 1`` for ``r ≤ c`` and ``c/r`` beyond (``ρ(r) = r²/2``, resp.
      ``c r − c²/2``), ``c = threshold``; default (``None``) ``c = √χ²_{k_i}(0.95)``, the 95 %
      quantile of the norm of a noise vector ``N(0, R_i)`` in those units (1.96 for ``k_i = 1``,
      2.45 for 2, 2.80 for 3);
    * ``"student_t"``: ``w = (ν + k_i)/(ν + r²)`` with ``ν = dof``
      (``ρ(r) = (ν + k_i)/2 · log(1 + r²/ν)``, the negative log-density of a multivariate t).

    The weights are iterated to the fixed point ``w = ω(r(w))`` until the largest change of a
    weight is at most ``tol``, or ``max_iterations`` times (:func:`robust_noise`).
    """

    kind: str = "huber"
    threshold: float | None = None
    dof: float = 4.0
    max_iterations: int = 50
    tol: float = 1e-8

    def __post_init__(self) -> None:
        if self.kind not in ROBUST_KINDS:
            raise ParameterError(f"robust loss kind must be one of {', '.join(ROBUST_KINDS)}, "
                                 f"got {self.kind!r}")
        if self.threshold is not None and not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ParameterError(f"robust threshold must be a positive number, got {self.threshold}")
        if not (np.isfinite(self.dof) and self.dof > 0):
            raise ParameterError(f"robust dof must be a positive number, got {self.dof}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 1:
            raise ParameterError(f"robust max_iterations must be a positive integer, "
                                 f"got {self.max_iterations}")
        if not (np.isfinite(self.tol) and self.tol > 0):
            raise ParameterError(f"robust tol must be a positive number, got {self.tol}")

    def thresholds(self, sizes: NDArray[np.intp]) -> Array:
        """The Huber threshold ``c`` of each block (the given one, or the per-size default)."""
        if self.threshold is not None:
            return np.full(sizes.shape, float(self.threshold))
        from scipy.special import chdtri

        return np.sqrt(chdtri(sizes.astype(float), 0.05))

    def weight(self, r: Array, sizes: NDArray[np.intp]) -> Array:
        """``w = ψ(r)/r`` for block residual norms ``r (…, m)`` of blocks of ``sizes (m,)``."""
        if self.kind == "huber":
            c = self.thresholds(sizes)
            return np.where(r <= c, 1.0, c / np.where(r > 0.0, r, 1.0))
        return (self.dof + sizes) / (self.dof + r * r)


def _as_state(x: Array, P: Array) -> tuple[bool, int]:
    if not isinstance(x, np.ndarray) or not isinstance(P, np.ndarray):
        raise ParameterError("state and covariance must be numpy arrays (they are updated in place)")
    if x.ndim not in (1, 2) or P.shape != (*x.shape, x.shape[-1]):
        raise ParameterError(f"state of shape {x.shape} and covariance of shape {P.shape} do not match")
    return x.ndim == 2, x.shape[-1]


def _sub(x: Array, P: Array, s: NDArray[np.intp]) -> tuple[Array, Array]:
    return x[..., s], P[..., s[:, None], s[None, :]]


def _complement(n: int, s: NDArray[np.intp]) -> NDArray[np.intp]:
    mask = np.ones(n, dtype=bool)
    mask[s] = False
    return np.flatnonzero(mask)


def _indices(indices, n: int) -> NDArray[np.intp] | None:
    if indices is None:
        return None
    s = np.asarray(indices, dtype=np.intp).ravel()
    if s.size <= _FEW_INDICES:  # Python's min, max and set are quicker on a few numbers
        v = s.tolist()
        valid = bool(v) and min(v) >= 0 and max(v) < n and len(set(v)) == len(v)
    else:
        valid = s.min() >= 0 and s.max() < n and np.unique(s).size == s.size
    if not valid:
        raise ParameterError(f"sub-state indices must be distinct and within [0, {n})")
    return None if s.size == n and np.array_equal(s, np.arange(n)) else s


def _blocks(n: int, s: NDArray[np.intp]) -> tuple:
    """How to index the sub-state ``s`` and the rest ``r``: ``(s₁, s_i, s_j, r_i, r_j)`` such that
    ``x[..., s₁]`` is ``x_s``, ``P[..., s_i, s_j]`` is ``P_ss`` and ``P[..., r_i, s_j]`` is ``P_rs``.
    Slices when ``s`` is the leading block ``0 … n_s − 1`` (the vehicle of a SLAM state: views, no
    gathering), else broadcasting index arrays."""
    ns = s.size
    if s[0] == 0 and s[-1] == ns - 1 and s.tolist() == list(range(ns)):
        head, rest = slice(0, ns), slice(ns, n)
        return head, head, head, rest, rest
    r = _complement(n, s)
    return s, s[:, None], s[None, :], r[:, None], r[None, :]


def _regress_and_guard(
    rule: MomentRule, n_input: int, Pss: Array, Psy: Array, Pyy: Array, need_gain: bool, op: str,
    health: CovarianceHealth | None,
) -> tuple[Array | None, Array]:
    """The regression gain ``P_ss⁻¹ P_sy`` (when needed) and ``P_yy`` made consistent with it.

    For rules that can have negative weights the conditional covariance ``P_yy − P_ys P_ss⁻¹ P_sy``
    (the noise part of the joint) is projected onto the PSD cone and the repair counted; ``P_yy``
    is returned symmetrized either way. One dispatch: :func:`_regression_kernel` where it
    applies, else :func:`_regression_reference`.
    """
    guard = _needs_guard(rule, n_input)
    if not (guard or need_gain):
        return None, _symmetric_output(rule, Pyy)
    return compiled.choose(_regression_kernel, _regression_reference, rule, guard, Pss, Psy, Pyy, op,
                           health)


def _regression_reference(
    rule: MomentRule, guard: bool, Pss: Array, Psy: Array, Pyy: Array, op: str,
    health: CovarianceHealth | None,
) -> tuple[Array, Array]:
    """numpy: ``G = P_ss⁺ P_sy`` (Cholesky solve, pseudo-inverse when ``P_ss`` is singular) and,
    with ``guard``, ``P_yy`` plus the PSD repair of ``C = P_yy − P_syᵀ G``, symmetrized."""
    gain = solve_psd(Pss, Psy)
    if guard:
        cond = Pyy - np.swapaxes(Psy, -1, -2) @ gain
        fixed, bad = project_psd(cond)
        if health is not None:
            health.record(op, int(np.size(bad)), int(np.count_nonzero(bad)))
        return gain, symmetrize(Pyy + (fixed - symmetrize(cond)))
    return gain, _symmetric_output(rule, Pyy)


def _regression_kernel(
    rule: MomentRule, guard: bool, Pss: Array, Psy: Array, Pyy: Array, op: str,
    health: CovarianceHealth | None,
) -> tuple[Array, Array] | None:
    """:func:`compiled.regression_guard` for a guarded single problem of at most
    :data:`~compiled.MAX_DIMENSION` components; ``None`` otherwise or when ``P_ss`` is not
    positive definite (the reference's pseudo-inverse is needed)."""
    if not (guard and Pss.ndim == 2 and max(Pss.shape[0], Pyy.shape[0]) <= compiled.MAX_DIMENSION):
        return None
    ok, gain, Pyy_out, repaired = compiled.regression_guard(
        np.ascontiguousarray(Pss), np.ascontiguousarray(Psy), np.ascontiguousarray(Pyy))
    if not ok:
        return None
    if health is not None:
        health.record(op, 1, int(repaired))
    return gain, Pyy_out


def _roundoff_margin(Pss: Array, gain: Array, Pyy: Array) -> Array:
    """``P_yy + δ · Gᵀ D_s G`` with ``D_s = diag(P_ss)``, ``G`` the regression gain and
    ``δ = ROUNDOFF_FACTOR · n_s² · ε``: the prior's round-off carried through the regression.

    A regression writes the new joint as the congruence ``A P Aᵀ`` (``A`` replaces the sub-state
    rows by ``Gᵀ``) plus the conditional covariance. The stored prior is PSD only up to its own
    round-off ``E``, whose entries are bounded by a few ε of ``√(d_i d_j)`` (each entry is an inner
    product of terms bounded so by Cauchy-Schwarz); on the sub-state that gives
    ``E ≥ −γ n_s D_s``. ``A`` maps that error to ``−γ n_s Gᵀ D_s G`` in the new block. When ``G``
    contracts a large prior variance (an EKF leaving gimbal lock maps a 1e7 rad² roll-yaw variance
    to 1e-4) that error is no longer small against the result, and the prior's indefiniteness at
    ε·‖P‖ becomes λmin/λmax ≈ −1e-6 of the new, small covariance (found in the stress test).
    Adding the bound keeps the new joint ``A (P + γ n_s D_s) Aᵀ + C`` PSD whenever the prior was
    PSD up to its round-off. Elsewhere ``Gᵀ D_s G`` is of the order of ``P_yy`` and the change is
    ``~2 n_s² ε`` relative (1.6e-14 for a 6-D vehicle): round-off. O(n_s² n_y).
    """
    return compiled.choose(_roundoff_margin_kernel, _roundoff_margin_reference, Pss, gain, Pyy)


def _roundoff_margin_reference(Pss: Array, gain: Array, Pyy: Array) -> Array:
    ns = Pss.shape[-1]
    root = np.sqrt(np.maximum(np.diagonal(Pss, axis1=-2, axis2=-1), 0.0))[..., :, None] * gain
    return Pyy + (ROUNDOFF_FACTOR * ns * ns * _EPS) * (np.swapaxes(root, -1, -2) @ root)


def _roundoff_margin_kernel(Pss: Array, gain: Array, Pyy: Array) -> Array | None:
    """:func:`compiled.roundoff_margin` for one problem or a batch of equal leading shapes (``None``
    otherwise: broadcast operands go to the reference)."""
    delta = ROUNDOFF_FACTOR * Pss.shape[-1] ** 2 * _EPS
    if gain.ndim == 3 and Pss.ndim == Pyy.ndim == 3 and Pss.shape[0] == gain.shape[0] == Pyy.shape[0]:
        return compiled.roundoff_margin(Pss, gain, Pyy, delta)
    if gain.ndim == Pss.ndim == Pyy.ndim == 2:
        return compiled.roundoff_margin(Pss[None], gain[None], Pyy[None], delta)[0]
    return None


def _symmetric_output(rule: MomentRule, Pyy: Array) -> Array:
    """``P_yy`` symmetrized, unless the rule declares its output exactly symmetric
    (:attr:`MomentRule.symmetric_output`; the noise is added symmetrized)."""
    return Pyy if getattr(rule, "symmetric_output", False) else symmetrize(Pyy)


def _measurement(z: Array, lead: tuple[int, ...], k: int) -> Array:
    """``z`` as a float array of shape ``(*lead, k)`` (finiteness: :func:`_require_finite`)."""
    if type(z) is not np.ndarray or z.dtype is not _F64:
        z = np.asarray(z, dtype=float)
    return z if z.shape == (*lead, k) else np.broadcast_to(z, (*lead, k))


def _require_finite(a: Array, a_name: str, b: Array | None = None, b_name: str = "") -> None:
    """Raise ``ParameterError("<name> contains NaN or Inf")`` for the first of ``a``, ``b`` that is
    not finite (one compiled check of both in the common, valid case)."""
    if compiled.AVAILABLE:  # the compiled predicate directly: one call, the same answer
        if compiled.finite_pair(a, a if b is None else b):
            return
    elif compiled.all_finite(a, b):
        return
    raise ParameterError(f"{a_name if not compiled.all_finite(a) else b_name} contains NaN or Inf")


def _loses_definiteness(Pss: Array, W: Array, s: NDArray[np.intp] | None) -> bool:
    """Whether the standard form would leave the observed block ``P_ss − W_s W_sᵀ`` indefinite
    beyond :data:`DEFINITENESS_RTOL` (a measurement that removes nearly all the variance in some
    direction: cancellation); checked only up to :data:`DEFINITENESS_CHECK_MAX` components."""
    if Pss.shape[-1] > DEFINITENESS_CHECK_MAX:
        return False
    Ws = W if s is None else W[..., s, :]
    return not is_psd(symmetrize(Pss) - Ws @ np.swapaxes(Ws, -1, -2), rtol=DEFINITENESS_RTOL)


def _noise_sum_reference(C: Array, noise: Array, name: str, z: Array | None = None) -> Array:
    """``sym(C + noise)`` for a rule's covariance ``C (…, k, k)`` and a noise covariance of the
    shape :func:`_broadcast_cov` checked, after the input check: ``ParameterError("<name> contains
    NaN or Inf")`` unless the noise (and the measurement ``z``, when given: ``"measurement …"``
    first) is finite. The numpy reference of :func:`_noise_sum_kernel`."""
    if z is None:
        _require_finite(noise, name)
    else:
        _require_finite(z, "measurement", noise, name)
    return symmetrize(C + noise)


def _noise_sum_kernel(C: Array, noise: Array, name: str, z: Array | None = None) -> Array | None:
    """:func:`compiled.symmetric_sum` (:func:`compiled.innovation_sum` with ``z``) for a single
    ``(k, k)`` problem, ``k ≤ MAX_DIMENSION``: the sum and the finiteness check in one call.
    ``None`` when it does not apply or an input is not finite (the reference raises the error)."""
    k = C.shape[-1]
    if C.ndim != 2 or noise.shape != (k, k) or k > compiled.MAX_DIMENSION:
        return None
    out = np.empty((k, k))
    finite = compiled.symmetric_sum(C, noise, out) if z is None else compiled.innovation_sum(C, noise, z, out)
    return out if finite else None


def _broadcast_cov(C: Array, k: int, lead: tuple[int, ...], name: str, check: bool = True) -> Array:
    """A noise covariance validated (shape ``(k, k)`` or ``(*lead, k, k)``; finite unless the
    caller checks that itself with ``check=False``) and broadcast to ``(*lead, k, k)``."""
    if type(C) is not np.ndarray or C.dtype is not _F64:
        C = np.asarray(C, dtype=float)
    if not (lead or check) and C.shape == (k, k):  # a single problem's noise, checked by the caller
        return C
    if C.shape[-2:] != (k, k):
        raise ParameterError(f"{name} must be {k}×{k}, got shape {C.shape}")
    if check:
        _require_finite(C, name)
    return C if C.shape[:-2] == lead else np.broadcast_to(C, (*lead, k, k))


def _needs_guard(rule: MomentRule, n: int) -> bool:
    """Whether the rule can return a joint covariance that is not PSD (negative weights), as it
    declares by :meth:`MomentRule.indefinite_possible`; a rule without it is guarded."""
    check = getattr(rule, "indefinite_possible", None)
    return True if check is None else bool(check(n))


def predict(
    rule: MomentRule,
    x: Array,
    P: Array,
    f: Callable[..., Array],
    *,
    u: Array | None = None,
    Q: Array | None = None,
    additive_noise: Array | None = None,
    indices=None,
    residual: Residual | None = None,
    normalize: Callable[[Array], Array] | None = None,
    health: CovarianceHealth | None = None,
) -> TransformResult:
    """Time update ``x⁻ = E[f(x, u)]``, ``P⁻ = Cov[f(x, u)] + Q_add`` (eqs 8-10, 17, 22-23), in place.

    Args:
        f: process model. With a control ``u``, ``f(x_s, u)`` on stacked points
            ``(N, n_s), (N, n_u) -> (N, n_s)``; without, ``f(x_s)``.
        u, Q: control mean and its noise covariance; the rule runs on the augmented
            ``[x_s, u] ~ N([x̄_s, u], blockdiag(P_ss, Q))`` (eq 22), so non-additive control noise is
            propagated through ``f``.
        additive_noise: covariance added to the predicted sub-state (the ``w`` of eq 7).
        indices: the sub-state ``s`` the model changes (the vehicle); ``None`` for the full state.
        residual: ``a ⊖ b`` on the state (angle components wrapped) for the predicted mean.
        normalize: applied to the predicted mean (e.g. wrap the heading).
    Returns:
        The rule's :class:`~sigmaslam.gaussian.TransformResult` (its ``cross`` w.r.t. ``[x_s, u]``).
    """
    _, n = _as_state(x, P)
    s = _indices(indices, n)
    if s is None:
        xs, Pss = x, P
    else:
        s1, si, sj, ri, rj = _blocks(n, s)
        xs, Pss = x[..., s1].copy(), P[..., si, sj].copy()
    ns = xs.shape[-1]
    lead = x.shape[:-1]
    if u is not None:
        u = np.broadcast_to(np.asarray(u, dtype=float), (*lead, np.shape(u)[-1]))
        nu = u.shape[-1]
        Qb = _broadcast_cov(Q if Q is not None else np.zeros((nu, nu)), nu, lead, "control noise Q")
        m_a = np.concatenate([xs, u], axis=-1)
        P_a = block_diag(Pss, Qb)

        def f_a(points: Array) -> Array:
            return f(points[..., :ns], points[..., ns:])

        res = rule.transform(f_a, m_a, P_a, residual=residual)
    else:
        res = rule.transform(f, xs, Pss, residual=residual)
    y, Pyy, Pay = res.mean, res.cov, res.cross
    if y.shape[-1] != ns:
        raise ParameterError(f"process model returned {y.shape[-1]} components for a sub-state of {ns}")
    Psy = Pay[..., :ns, :]
    if additive_noise is not None:
        Pyy = compiled.choose(_noise_sum_kernel, _noise_sum_reference, Pyy,
                              _broadcast_cov(additive_noise, ns, lead, "process noise", check=False),
                              "process noise")
    if normalize is not None:
        y = normalize(y)

    gain, Pyy = _regress_and_guard(rule, ns + (0 if u is None else u.shape[-1]), Pss, Psy, Pyy,
                                   s is not None, "predict", health)
    if s is None:
        x[...] = y
        P[...] = Pyy
        return res
    Pyy = _roundoff_margin(Pss, gain, Pyy)
    Pry = P[..., ri, sj] @ gain
    x[..., s1] = y
    P[..., si, sj] = Pyy
    P[..., ri, sj] = Pry
    P[..., si, rj] = np.swapaxes(Pry, -1, -2)
    return res


def update(
    rule: MomentRule,
    x: Array,
    P: Array,
    h: Callable[[Array], Array],
    z: Array,
    R: Array,
    *,
    indices=None,
    residual: Residual | None = None,
    joseph: bool | str = "auto",
    health: CovarianceHealth | None = None,
    robust: RobustLoss | None = None,
    blocks: Sequence[int] | None = None,
) -> UpdateRecord:
    """Measurement update (eqs 11-13, 18, 24-25), in place.

    ``ẑ = E[h(x_s)]``, ``S = P_zz + R``, ``P_xz`` from the rule (on ``s``) carried to the whole state
    by regression, ``K = P_xz S⁻¹`` through a Cholesky solve, ``x⁺ = x⁻ + K ν`` and
    ``P⁺ = P⁻ − K S Kᵀ``, symmetrized. With ``joseph=True`` the covariance is
    ``(I − KH) P (I − KH)ᵀ + K R Kᵀ`` with the statistically linearized ``H = P_zs P_ss⁻¹``, computed
    as a congruence in two O(n²k) products (``A P`` then ``(A P) Aᵀ``), which stays PSD under
    round-off where the standard form can lose it. ``joseph="auto"`` (default) uses it when ``S`` is
    ill-conditioned (condition number above 1e8, read off its Cholesky factor) or when the standard
    form would leave the observed block ``P_ss − K_s S K_sᵀ`` indefinite (cancellation). For sigma-point rules
    the Joseph covariance is at least the standard one (it uses ``H P Hᵀ ≤ P_zz``): a conservative
    fallback.

    The inputs are checked once (state shapes, indices; finite ``z`` and ``R`` with the noise sum
    ``S = sym(P_zz + R)``, in the same compiled pass); the gain and covariance step then runs as one
    dispatch, the compiled :func:`_kalman_kernel` where it applies
    and the numpy :func:`_kalman_reference` otherwise (see docs/filters.md).

    Args:
        h: observation model on sub-state points ``(N, n_s) -> (N, k)``.
        z: the measurement ``(k,)`` or ``(B, k)``.
        R: measurement noise ``(k, k)`` or ``(B, k, k)``.
        indices: the sub-state the observation depends on (vehicle + observed landmarks).
        residual: ``a ⊖ b`` on measurements (bearing wrap), for ``ẑ`` and ``ν``.
        robust: ``None`` (default) for the Gaussian update; a :class:`RobustLoss` for an
            M-estimation update that down-weights outlying measurement blocks by iterating the
            effective noise in measurement space (:func:`robust_noise`), then makes one update with it.
        blocks: with ``robust``, the sizes ``k_i`` of the stacked measurements (summing to ``k``),
            each weighted by its own residual; default one block of all ``k`` components.

    Returns:
        The :class:`UpdateRecord`. With ``robust``, its ``innovation_cov``, ``nis`` and
        ``log_likelihood`` are those of the *original* innovation (``S = P_zz + R``, Gaussian), so
        they stay comparable with a Gaussian run and usable for gating; ``weights`` holds the
        final per-block weights and ``robust_iterations`` the fixed-point iterations.
    """
    batched, n = _as_state(x, P)
    s = _indices(indices, n)
    xs, Pss = (x, P) if s is None else _sub(x, P, s)
    lead = x.shape[:-1]
    res = rule.transform(h, xs, Pss, residual=residual)
    zhat, Pzz, Psz = res.mean, res.cov, res.cross
    k = zhat.shape[-1]
    # Input checks, once, for both paths: shapes here, finiteness of z and R with S = sym(P_zz + R)
    z = _measurement(z, lead, k)
    R = _broadcast_cov(R, k, lead, "measurement noise R", check=False)
    S = compiled.choose(_noise_sum_kernel, _noise_sum_reference, Pzz, R, "measurement noise R", z)
    sizes = _block_sizes(blocks, k) if robust is not None else None

    # gain = P_ss⁻¹ P_sz = H_sᵀ of the statistical linearization
    gain, S = _regress_and_guard(rule, xs.shape[-1], Pss, Psz, S, s is not None, "update", health)
    if s is None:
        Pxz = Psz
    else:
        Pxz = P[..., :, s] @ gain
        Pxz[..., s, :] = Psz
    nu = z - zhat if residual is None else np.asarray(residual(z, zhat), dtype=float)
    if robust is None:
        S, nis, log_det = compiled.choose(_kalman_kernel, _kalman_reference, x, P, Pxz, S, nu, R, gain,
                                          Pss, Psz, s, joseph, health)
        loglik = -0.5 * (nis + log_det + k * LOG_2PI)
        return UpdateRecord(nu, S, nis, loglik, zhat, res.n_iterations)

    S, L = _innovation_factor(S, lead, health)
    white = np.linalg.solve(L, nu[..., None])[..., 0]
    nis = np.sum(white**2, axis=-1)
    log_det = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    loglik = -0.5 * (nis + log_det + k * LOG_2PI)
    R_w, S_w, weights, iterations = robust_noise(robust, S, R, nu, sizes)
    compiled.choose(_kalman_kernel, _kalman_reference, x, P, Pxz, S_w, nu, R_w, gain, Pss, Psz, s,
                    joseph, health)
    if not batched:
        nis, loglik = float(nis), float(loglik)
    return UpdateRecord(nu, S, nis, loglik, zhat, res.n_iterations, weights, iterations)


def _block_sizes(blocks: Sequence[int] | None, k: int) -> NDArray[np.intp]:
    if blocks is None:
        return np.array([k], dtype=np.intp)
    sizes = np.asarray(blocks)
    if sizes.ndim != 1 or sizes.size == 0 or not np.issubdtype(sizes.dtype, np.integer) \
            or sizes.min() < 1 or sizes.sum() != k:
        raise ParameterError(f"measurement blocks must be positive integer sizes summing to k={k}, "
                             f"got {blocks}")
    return sizes.astype(np.intp)


def robust_noise(
    loss: RobustLoss, S: Array, R: Array, nu: Array, sizes: NDArray[np.intp]
) -> tuple[Array, Array, Array, int]:
    """Effective noise ``R_w`` of an M-estimation update, by iterated reweighting in measurement space.

    **The residual.** For the joint Gaussian of the state, the noise ``v`` and ``z = h(x) + v``
    that the rule's moments define (``ẑ``, ``P_zz``, ``P_xz`` computed once), with noise covariance
    ``R_w``: ``Cov(v, z) = R_w`` and ``Cov(z) = S_w = P_zz + R_w``, so the posterior mean of the
    noise — the residual the update leaves — is

        e = E[v | z] = R_w S_w⁻¹ ν.

    In the linear(ized) model ``z = ẑ + H (x − x̄) + v`` with ``H P Hᵀ = P_zz`` this is exactly
    ``z − ẑ − H (x_w − x̄)`` at the updated mean ``x_w = x̄ + P_xz S_w⁻¹ ν``:
    ``ν − H P_xz S_w⁻¹ ν = (S_w − P_zz) S_w⁻¹ ν = R_w S_w⁻¹ ν``. It needs only ``k``-dimensional
    algebra: no new sigma points and no O(n²) work per iteration.

    **The iteration.** With ``D = diag(w_i^{-1/2} I_{k_i})`` over the blocks, ``R_w = D R D``
    (``R_i / w_i`` for a block-diagonal ``R``) and ``S_w = S + (R_w − R)`` (so a PSD repair of
    ``S`` by the filter's guard is kept). Starting from ``w = 1`` (the Gaussian update):
    ``e = R_w S_w⁻¹ ν``, ``r_i = ‖L_i⁻¹ e_i‖`` (``L_i L_iᵀ = R_i``, the block's own noise), and
    ``w_i ← ω(r_i)`` (:meth:`RobustLoss.weight`), until ``max_i |Δw_i| ≤ tol`` or
    ``max_iterations``.

    **The fixed point.** In the linear-Gaussian case, weights with ``w_i = ω(r_i(x_w))`` make
    ``x_w`` a stationary point of ``J(x) = ½‖x − x̄‖²_{P⁻¹} + Σ_i ρ(r_i(x))``: the weighted
    normal equations ``P⁻¹(x − x̄) = Σ_i H_iᵀ R_i⁻¹ w_i e_i`` that ``x_w`` solves are ``∇J = 0``
    when ``w_i = ψ(r_i)/r_i``. This is iteratively reweighted least squares; as ``ρ(√t)`` is
    concave in ``t`` for both losses, each step minimizes a quadratic majorizer of ``J`` and ``J``
    decreases monotonically (Huber: ``J`` strictly convex, the unique minimizer; Student-t: a
    stationary point, a local minimum in practice).

    Args:
        S: ``P_zz + R`` as the update computed it (``(…, k, k)``, positive definite).
        R: the validated measurement noise (broadcast to ``S``'s batch shape).
        nu: the innovation ``(…, k)``.
        sizes: block sizes ``k_i`` summing to ``k``.
    Returns:
        ``(R_w, S_w, w, iterations)``, ``w`` of shape ``(…, m)`` for ``m`` blocks.
    """
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp)
    block = np.repeat(np.arange(sizes.size), sizes)
    same = block[:, None] == block[None, :]
    try:  # one factor of the block-diagonal part of R gives every block's L_i
        L_R = np.linalg.cholesky(np.where(same, R, 0.0))
    except np.linalg.LinAlgError:
        raise ParameterError("a robust update needs every block of the measurement noise R "
                             "to be positive definite") from None
    weights = np.ones((*nu.shape[:-1], sizes.size))
    R_w, S_w = R, S
    iterations, change = 0, np.inf
    while iterations < loss.max_iterations and change > loss.tol:
        iterations += 1
        e = (R_w @ np.linalg.solve(S_w, nu[..., None]))[..., 0]
        u = np.linalg.solve(L_R, e[..., None])[..., 0]
        r = np.sqrt(np.add.reduceat(u * u, starts, axis=-1))
        new = loss.weight(r, sizes)
        change = float(np.max(np.abs(new - weights)))
        weights = new
        d = np.repeat(1.0 / np.sqrt(weights), sizes, axis=-1)  # (…, k)
        R_w = R * (d[..., :, None] * d[..., None, :])
        S_w = symmetrize(S + (R_w - R))
    return R_w, S_w, weights, iterations


def _innovation_factor(
    S: Array, lead: tuple[int, ...], health: CovarianceHealth | None
) -> tuple[Array, Array]:
    """``(S, L)`` with ``L Lᵀ = S``. A prior that is PSD only up to round-off plus an
    ill-conditioned R can leave S slightly indefinite (for any rule): its eigenvalues are then
    lifted to a relative floor of 1e-12 and the repair counted (``"innovation"``)."""
    try:
        return S, np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        scale = np.max(np.abs(np.diagonal(S, axis1=-2, axis2=-1)), axis=-1)
        S = clip_eigenvalues(S, 1e-12 * np.maximum(scale, 1e-300))
        if health is not None:
            health.record("innovation", 0, int(np.prod(lead)) if lead else 1)
        return S, np.linalg.cholesky(S)


def _kalman_reference(
    x: Array, P: Array, Pxz: Array, S: Array, nu: Array, R: Array, gain: Array | None, Pss: Array,
    Psz: Array, s: NDArray[np.intp] | None, joseph: bool | str, health: CovarianceHealth | None,
) -> tuple[Array, Array | float, Array | float]:
    """numpy gain and covariance step (eqs 11-13), in place, any batch shape.

    ``S = L Lᵀ`` (repaired if not PD, :func:`_innovation_factor`), ``W = P_xz L⁻ᵀ``,
    ``x += W L⁻¹ ν`` and ``P −= W Wᵀ`` (``= K S Kᵀ``), or the Joseph form when asked or when
    ``joseph="auto"`` finds ``S`` ill-conditioned or the observed block losing definiteness.
    Returns ``(S, NIS, log det S)`` (floats for a single problem).
    """
    lead = x.shape[:-1]
    S, L = _innovation_factor(S, lead, health)
    # K = P_xz S⁻¹ = W L⁻¹ with W = P_xz L⁻ᵀ; then K S Kᵀ = W Wᵀ.
    W = np.swapaxes(np.linalg.solve(L, np.swapaxes(Pxz, -1, -2)), -1, -2)  # (…, n, k)
    white = np.linalg.solve(L, nu[..., None])[..., 0]  # L⁻¹ ν
    x += (W @ white[..., None])[..., 0]
    if joseph == "auto":
        diag = np.diagonal(L, axis1=-2, axis2=-1)
        joseph = bool(np.any((diag.max(axis=-1) / diag.min(axis=-1)) ** 2 > JOSEPH_CONDITION)) \
            or _loses_definiteness(Pss, W, s)
    if joseph:
        K = np.swapaxes(np.linalg.solve(np.swapaxes(L, -1, -2), np.swapaxes(W, -1, -2)), -1, -2)
        if gain is None:
            gain = solve_psd(Pss, Psz)
        AP = P - K @ np.swapaxes(Pxz, -1, -2)  # (I − K H) P, since P Hᵀ = P_xz
        APHt = (AP if s is None else AP[..., :, s]) @ gain  # (I − K H) P Hᵀ
        P[...] = AP - APHt @ np.swapaxes(K, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)
    else:
        P -= W @ np.swapaxes(W, -1, -2)
    P[...] = symmetrize(P)
    nis = np.sum(white**2, axis=-1)
    log_det = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    if not lead:
        nis, log_det = float(nis), float(log_det)
    return S, nis, log_det


def _kalman_kernel(
    x: Array, P: Array, Pxz: Array, S: Array, nu: Array, R: Array, gain: Array | None, Pss: Array,
    Psz: Array, s: NDArray[np.intp] | None, joseph: bool | str, health: CovarianceHealth | None,
) -> tuple[Array, float, float] | None:
    """:func:`compiled.kalman_update` for a single float64 problem without ``joseph=True``;
    ``None`` (nothing written) otherwise, or when the kernel finds ``S`` not PD, a NaN, or calls
    for the Joseph form (``joseph="auto"``: ill-conditioned ``S``, cancellation in the observed
    block, checked up to :data:`DEFINITENESS_CHECK_MAX` components)."""
    if x.ndim != 1 or joseph is True or x.dtype is not _F64 or P.dtype is not _F64:
        return None
    auto = joseph == "auto"
    check = auto and Pss.shape[-1] <= DEFINITENESS_CHECK_MAX
    status, nis, log_det = compiled.kalman_update(  # any memory layout
        x, P, Pxz, S, nu,
        JOSEPH_CONDITION if auto else np.inf, s if check and s is not None else _NO_INDICES,
        check and s is None, DEFINITENESS_RTOL)
    return (S, nis, log_det) if status == compiled.UPDATE_OK else None


def augment_moments(
    rule: MomentRule,
    x: Array,
    P: Array,
    g: Callable[[Array, Array], Array],
    z: Array,
    R: Array,
    *,
    indices=None,
    residual: Residual | None = None,
    health: CovarianceHealth | None = None,
) -> tuple[Array, Array, Array]:
    """Moments of new state components ``y = g(x_s, z)`` with ``z ~ N(z, R)`` (eq 26).

    The rule runs on ``[x_s, z] ~ N([x̄_s, z], blockdiag(P_ss, R))``; the cross-covariance to the
    whole state is ``P_xy = P_xs P_ss⁻¹ P_sy``. Returns ``(ȳ, P_yy, P_xy)`` with ``P_xy`` of shape
    ``(…, n, n_y)``.
    """
    _, n = _as_state(x, P)
    s = _indices(indices, n)
    xs, Pss = (x, P) if s is None else _sub(x, P, s)
    ns = xs.shape[-1]
    lead = x.shape[:-1]
    k = np.shape(z)[-1]
    z = _measurement(z, lead, k)
    Rb = _broadcast_cov(R, k, lead, "measurement noise R", check=False)
    _require_finite(z, "measurement", Rb, "measurement noise R")

    def g_a(points: Array) -> Array:
        return g(points[..., :ns], points[..., ns:])

    res = rule.transform(g_a, np.concatenate([xs, z], axis=-1), block_diag(Pss, Rb), residual=residual)
    y, Pyy, Pay = res.mean, res.cov, res.cross
    Psy = Pay[..., :ns, :]
    gain, Pyy = _regress_and_guard(rule, ns + k, Pss, Psy, Pyy, s is not None, "augment", health)
    if s is None:
        return y, Pyy, Psy
    Pyy = _roundoff_margin(Pss, gain, Pyy)
    Pxy = P[..., :, s] @ gain
    Pxy[..., s, :] = Psy
    return y, Pyy, Pxy


def augment(
    rule: MomentRule,
    x: Array,
    P: Array,
    g: Callable[[Array, Array], Array],
    z: Array,
    R: Array,
    *,
    indices=None,
    residual: Residual | None = None,
    health: CovarianceHealth | None = None,
) -> tuple[Array, Array]:
    """Append ``y = g(x_s, z)`` to the state (eq 26): returns the new ``(x, P)``.

    ``P_new = [[P, P_xy], [P_yx, P_yy]]`` with the moments of :func:`augment_moments`.
    """
    y, Pyy, Pxy = augment_moments(
        rule, x, P, g, z, R, indices=indices, residual=residual, health=health
    )
    x_new = np.concatenate([x, y], axis=-1)
    top = np.concatenate([P, Pxy], axis=-1)
    bottom = np.concatenate([np.swapaxes(Pxy, -1, -2), Pyy], axis=-1)
    return x_new, np.concatenate([top, bottom], axis=-2)
