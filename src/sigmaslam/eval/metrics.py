"""Error metrics of an estimated trajectory against ground truth, and filter-consistency tests.

Every function is vectorized: trajectories are arrays with the step axis second to last
(positions ``(..., T, 3)``, rotations ``(..., T, 3, 3)``, poses ``(..., T, 4, 4)``), and any leading
axes (e.g. Monte Carlo runs) are carried through. What is computed, in symbols:

* position error norm  e_p(k) = ‖p̂_k − p_k‖ (the paper's Figs 1, 6);
* rotation error norm  e_R(k) = ∠(R̂_kᵀ R_k), the angle of the rotation taking the estimate to the
  truth, in [0, π] (the paper's Fig. 7);
* APE: e_p and e_R of the estimate A·T̂_k against T_k, A an optional Umeyama alignment (none by
  default: sigmaslam's estimates live in the dataset's world frame);
* RPE over Δ steps: the error of the relative motion, E_k = (T_k⁻¹T_{k+Δ})⁻¹ (T̂_k⁻¹T̂_{k+Δ});
* NEES  ε_k = (x̂_k − x_k)ᵀ P_k⁻¹ (x̂_k − x_k), χ²(n) when the filter is consistent; the average of M
  runs satisfies M·ε̄ ~ χ²(M n), which gives the two-sided band (Bar-Shalom, Li, Kirubarajan §5.4);
* NIS  ν_kᵀ S_k⁻¹ ν_k of innovations ν with covariance S, the same test on measurements;
* the paired difference of two filters over the same runs, with a Student-t confidence interval.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import quantiles as stats  # χ² and t quantiles without importing scipy.stats (slow)
from ..errors import ParameterError
from ..geometry import make_pose, pose_inverse, rot_z, rotation_angle, wrap_angle

Array = NDArray[np.float64]

__all__ = [
    "ErrorStatistics",
    "NeesSummary",
    "PairedDifference",
    "PoseError",
    "absolute_pose_error",
    "chi2_band",
    "error_statistics",
    "fraction_inside",
    "heading_error",
    "nees",
    "nees_in_band",
    "nees_summary",
    "nis",
    "paired_difference",
    "planar_pose",
    "position_error_norm",
    "relative_pose_error",
    "rotation_error_norm",
    "state_error",
    "umeyama_alignment",
]


# --------------------------------------------------------------------------- per-step error norms

def position_error_norm(p_est: ArrayLike, p_true: ArrayLike) -> Array:
    """e_p = ‖p̂ − p‖ over the last axis: ``(..., T, d)`` → ``(..., T)`` (d = 2 or 3)."""
    p_est, p_true = np.asarray(p_est, dtype=float), np.asarray(p_true, dtype=float)
    if p_est.shape[-1] != p_true.shape[-1]:
        raise ParameterError(f"position dimensions differ: {p_est.shape} vs {p_true.shape}")
    return np.linalg.norm(p_est - p_true, axis=-1)


def rotation_error_norm(R_est: ArrayLike, R_true: ArrayLike) -> Array:
    """e_R = ∠(R̂ᵀR) in radians, in [0, π]: ``(..., 3, 3)`` → ``(...)``."""
    R_est, R_true = np.asarray(R_est, dtype=float), np.asarray(R_true, dtype=float)
    return rotation_angle(np.swapaxes(R_est, -1, -2) @ R_true)


def heading_error(theta_est: ArrayLike, theta_true: ArrayLike) -> Array:
    """|wrap(θ̂ − θ)| in radians, in [0, π]: the planar rotation error norm."""
    return np.abs(wrap_angle(np.asarray(theta_est, dtype=float) - np.asarray(theta_true, dtype=float)))


def state_error(x_est: ArrayLike, x_true: ArrayLike, angle_indices: Sequence[int] = ()) -> Array:
    """x̂ − x over the last axis, with the components in ``angle_indices`` wrapped to [−π, π)."""
    e = np.asarray(x_est, dtype=float) - np.asarray(x_true, dtype=float)
    idx = list(angle_indices)
    if idx:
        e = e.copy()
        e[..., idx] = wrap_angle(e[..., idx])
    return e


@dataclass(frozen=True)
class ErrorStatistics:
    """Summary of a non-negative error series e_1..e_T: mean, max, RMSE, final value, count."""

    mean: float
    max: float
    rmse: float
    final: float
    n: int

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


def error_statistics(errors: ArrayLike) -> ErrorStatistics:
    """mean = Σe/T, max, RMSE = √(Σe²/T) and the final value of an error series (NaNs ignored).

    A multi-dimensional input is flattened (e.g. ``(M, T)`` gives the statistics over all runs
    and steps); use :func:`numpy.mean` along an axis first for per-step averages.
    """
    e = np.asarray(errors, dtype=float).ravel()
    finite = e[np.isfinite(e)]
    if finite.size == 0:
        nan = float("nan")
        return ErrorStatistics(nan, nan, nan, nan, 0)
    return ErrorStatistics(
        mean=float(np.mean(finite)),
        max=float(np.max(finite)),
        rmse=float(np.sqrt(np.mean(finite**2))),
        final=float(e[-1]),
        n=int(finite.size),
    )


# --------------------------------------------------------------------------- APE / RPE

def planar_pose(xytheta: ArrayLike) -> Array:
    """4×4 poses (z = 0, rotation about z) of planar poses ``[x, y, θ]``: ``(..., 3)`` → ``(..., 4, 4)``."""
    q = np.asarray(xytheta, dtype=float)
    t = np.concatenate([q[..., :2], np.zeros((*q.shape[:-1], 1))], axis=-1)
    return make_pose(rot_z(q[..., 2]), t)


def umeyama_alignment(source: ArrayLike, target: ArrayLike, with_scale: bool = False
                      ) -> tuple[Array, Array, float]:
    """Least-squares similarity (R, t, s) minimizing Σ‖target_i − (s R source_i + t)‖² (Umeyama 1991).

    ``source`` and ``target`` are ``(T, d)`` corresponding points. With the centred points X, Y,
    Σ = YᵀX/T = U D Vᵀ, R = U S Vᵀ with S = diag(1, .., det(UVᵀ)), s = tr(DS)/σ²_X, t = μ_Y − s R μ_X.
    """
    X, Y = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    if X.shape != Y.shape or X.ndim != 2:
        raise ParameterError(f"alignment needs two (T, d) arrays of equal shape, got {X.shape}, {Y.shape}")
    if X.shape[0] < 2:
        raise ParameterError("alignment needs at least two corresponding positions")
    mu_x, mu_y = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mu_x, Y - mu_y
    sigma = Yc.T @ Xc / X.shape[0]
    U, D, Vt = np.linalg.svd(sigma)
    S = np.ones(X.shape[1])
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[-1] = -1.0
    R = (U * S) @ Vt
    var_x = float(np.mean(np.sum(Xc**2, axis=1)))
    s = float(np.sum(D * S) / var_x) if with_scale and var_x > 0.0 else 1.0
    t = mu_y - s * R @ mu_x
    return R, t, s


@dataclass
class PoseError:
    """Per-step translation error (m) and rotation error (rad) of APE or RPE, with their statistics.

    ``alignment`` is the 4×4 transform applied to the estimate before comparing (identity when
    none), ``scale`` its scale factor (1 for SE(3)).
    """

    translation: Array
    rotation: Array
    alignment: Array
    scale: float = 1.0

    @property
    def translation_stats(self) -> ErrorStatistics:
        return error_statistics(self.translation)

    @property
    def rotation_stats(self) -> ErrorStatistics:
        return error_statistics(self.rotation)

    def to_dict(self, per_step: bool = False) -> dict:
        out: dict = {
            "translation": self.translation_stats.to_dict(),
            "rotation": self.rotation_stats.to_dict(),
        }
        if not np.allclose(self.alignment, np.eye(4)) or self.scale != 1.0:
            out["alignment"] = self.alignment.tolist()
            out["scale"] = self.scale
        if per_step:
            out["translation_per_step"] = self.translation.tolist()
            out["rotation_per_step"] = self.rotation.tolist()
        return out


def _as_poses(T: ArrayLike, name: str) -> Array:
    T = np.asarray(T, dtype=float)
    if T.ndim < 3 or T.shape[-2:] != (4, 4):
        raise ParameterError(f"{name}: expected poses of shape (T, 4, 4), got {T.shape}")
    return T


def absolute_pose_error(T_est: ArrayLike, T_true: ArrayLike, align: str | None = None) -> PoseError:
    """APE of poses ``(T, 4, 4)``: e_p(k) = ‖t̂'_k − t_k‖ and e_R(k) = ∠(R̂'_kᵀ R_k).

    The primed estimate is A·T̂_k with A the alignment: none (``align=None``, the default, for
    estimates already in the truth's frame), ``"se3"`` (Umeyama rigid fit of the positions) or
    ``"sim3"`` (with scale, for monocular-style trajectories). Without alignment, leading batch
    axes (runs) are allowed: ``(..., T, 4, 4)``.
    """
    T_est, T_true = _as_poses(T_est, "estimate"), _as_poses(T_true, "truth")
    if T_est.shape != T_true.shape:
        raise ParameterError(f"estimate and truth differ in length: {T_est.shape} vs {T_true.shape}")
    A, s = np.eye(4), 1.0
    if align is not None:
        if align not in ("se3", "sim3"):
            raise ParameterError(f"unknown alignment {align!r} (use None, 'se3' or 'sim3')")
        if T_est.ndim != 3:
            raise ParameterError("alignment needs one trajectory (T, 4, 4); align batched runs one by one")
        R, t, s = umeyama_alignment(T_est[..., :3, 3].reshape(-1, 3), T_true[..., :3, 3].reshape(-1, 3),
                                    with_scale=align == "sim3")
        A = make_pose(R, t)
    R_est = A[:3, :3] @ T_est[..., :3, :3]
    t_est = s * np.einsum("ij,...j->...i", A[:3, :3], T_est[..., :3, 3]) + A[:3, 3]
    return PoseError(
        translation=position_error_norm(t_est, T_true[..., :3, 3]),
        rotation=rotation_error_norm(R_est, T_true[..., :3, :3]),
        alignment=A,
        scale=s,
    )


def relative_pose_error(T_est: ArrayLike, T_true: ArrayLike, delta: int = 1) -> PoseError:
    """RPE over ``delta`` steps: E_k = (T_k⁻¹ T_{k+Δ})⁻¹ (T̂_k⁻¹ T̂_{k+Δ}), k = 1..T−Δ.

    Translation error ‖trans(E_k)‖, rotation error ∠(rot(E_k)); independent of any global frame.
    """
    T_est, T_true = _as_poses(T_est, "estimate"), _as_poses(T_true, "truth")
    if T_est.shape != T_true.shape:
        raise ParameterError(f"estimate and truth differ in length: {T_est.shape} vs {T_true.shape}")
    if delta < 1 or delta >= T_est.shape[-3]:
        raise ParameterError(f"RPE delta must be in 1..{T_est.shape[-3] - 1}, got {delta}")
    rel_est = pose_inverse(T_est[..., :-delta, :, :]) @ T_est[..., delta:, :, :]
    rel_true = pose_inverse(T_true[..., :-delta, :, :]) @ T_true[..., delta:, :, :]
    E = pose_inverse(rel_true) @ rel_est
    return PoseError(
        translation=np.linalg.norm(E[..., :3, 3], axis=-1),
        rotation=rotation_angle(E[..., :3, :3]),
        alignment=np.eye(4),
    )


# --------------------------------------------------------------------------- NEES / NIS

def _quadratic_form(e: Array, P: Array, singular: str = "raise") -> Array:
    """eᵀ P⁻¹ e over leading axes, by a Cholesky solve (no explicit inverse).

    ``singular="nan"`` gives NaN where P is not positive definite instead of raising.
    """
    if P.shape[-2:] != (e.shape[-1], e.shape[-1]):
        raise ParameterError(f"covariance shape {P.shape} does not match error shape {e.shape}")
    if singular not in ("raise", "nan"):
        raise ParameterError(f"singular must be 'raise' or 'nan', got {singular!r}")
    P = 0.5 * (P + np.swapaxes(P, -1, -2))
    shape = np.broadcast_shapes(e.shape[:-1], P.shape[:-2])
    e_b = np.broadcast_to(e, (*shape, e.shape[-1]))
    P_b = np.broadcast_to(P, (*shape, *P.shape[-2:]))
    try:
        L = np.linalg.cholesky(P_b)
    except np.linalg.LinAlgError as exc:
        if singular == "raise":
            raise ParameterError("covariance is not positive definite; NEES/NIS undefined") from exc
        vals = np.linalg.eigvalsh(P_b)
        ok = vals[..., 0] > 1e-12 * np.maximum(np.abs(vals[..., -1]), 1e-300)
        out = np.full(shape, np.nan)
        if np.any(ok):
            out[ok] = _quadratic_form(e_b[ok], P_b[ok])
        return out
    y = np.linalg.solve(L, e_b[..., None])[..., 0]
    return np.sum(y * y, axis=-1)


def nees(x_est: ArrayLike, x_true: ArrayLike, P: ArrayLike, angle_indices: Sequence[int] = (),
         singular: str = "raise") -> Array:
    """Normalized estimation error squared ε = (x̂ − x)ᵀ P⁻¹ (x̂ − x), with angles wrapped.

    ``x_est``, ``x_true`` ``(..., n)`` and ``P`` ``(..., n, n)`` broadcast together; pass the block
    of interest (e.g. the vehicle position, or the 6-DoF pose with ``angle_indices=(3, 4, 5)``).
    A P that is not positive definite raises :class:`ParameterError`, or gives NaN at that step
    with ``singular="nan"`` (e.g. an exactly known initial pose).
    """
    e = state_error(x_est, x_true, angle_indices)
    return _quadratic_form(e, np.asarray(P, dtype=float), singular)


def pose_tangent_error(x_est: ArrayLike, x_true: ArrayLike) -> Array:
    """``x ⊟ x̂`` on SO(3) × R³ for 6-DoF states ``[p, α, β, γ]`` ``(..., 6)``: ``[p − p̂, Log(R̂ᵀ R)]``,
    the error in the tangent space of the filter's manifold formulation (``R = R̂ Exp(δθ)``,
    :class:`~sigmaslam.slam.manifolds.RotationTranslation`); ``‖Log(R̂ᵀ R)‖`` is the rotation error angle."""
    from ..slam.manifolds import RotationTranslation

    M = RotationTranslation()
    return M.local(M.from_rpy_state(x_true), M.from_rpy_state(x_est))


def pose_nees(x_est: ArrayLike, x_true: ArrayLike, P: ArrayLike, tangent: bool,
              singular: str = "raise") -> Array:
    """NEES of 6-DoF poses ``[p, α, β, γ]``: with ``tangent`` the covariance is on the tangent space
    (``ε = eᵀ P⁻¹ e``, ``e`` of :func:`pose_tangent_error`), else on the roll/pitch/yaw vector
    (:func:`nees` with the angles wrapped)."""
    if tangent:
        return _quadratic_form(pose_tangent_error(x_est, x_true), np.asarray(P, dtype=float), singular)
    return nees(x_est, x_true, P, angle_indices=(3, 4, 5), singular=singular)


def nis(innovation: ArrayLike, S: ArrayLike, singular: str = "raise") -> Array:
    """Normalized innovation squared νᵀ S⁻¹ ν of innovations ``(..., k)`` with covariances ``(..., k, k)``.

    Pass innovations already formed with the observation model's residual (angles wrapped).
    """
    return _quadratic_form(np.asarray(innovation, dtype=float), np.asarray(S, dtype=float), singular)


def chi2_band(dof: int, n_runs: int = 1, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band [r₁, r₂] for the average of ``n_runs`` independent χ²(dof) values.

    M·ε̄ ~ χ²(M·dof), so r₁,₂ = χ²⁻¹_{M·dof}((1 ∓ confidence)/2) / M. With ``n_runs`` = M = 1 this is
    the band of one run's NEES; the same formula bounds a time-average of K NIS values (M = K).
    """
    if dof < 1 or n_runs < 1 or not 0.0 < confidence < 1.0:
        raise ParameterError(f"chi2_band needs dof ≥ 1, n_runs ≥ 1, 0 < confidence < 1 "
                             f"(got {dof}, {n_runs}, {confidence})")
    alpha = 1.0 - confidence
    k = dof * n_runs
    lo, hi = stats.chi2.ppf([alpha / 2.0, 1.0 - alpha / 2.0], k)
    return float(lo / n_runs), float(hi / n_runs)


def nees_in_band(per_scan: Sequence[float | None], band: tuple[float, float], first: int = 1) -> dict:
    """One run's NEES sequence against its ``band``, over scans ``first, first + 1, …`` (scan 0 of a
    planar run is its given first pose): the fractions inside, below (too cautious) and above (too
    confident) the band, an undefined value (None or NaN) counted as outside; the time average of
    the defined values; how many were undefined; how many scans were counted."""
    v = np.array([np.nan if x is None else x for x in per_scan[first:]], dtype=float)
    finite = np.isfinite(v)
    inside = finite & (v >= band[0]) & (v <= band[1])
    below, above = finite & (v < band[0]), finite & (v > band[1])

    def share(mask: np.ndarray) -> float:
        return float(np.mean(mask)) if v.size else float("nan")

    return {"n_scans": int(v.size), "fraction_inside": share(inside), "fraction_below": share(below),
            "fraction_above": share(above),
            "time_average": float(np.mean(v[finite])) if finite.any() else float("nan"),
            "undefined": int(np.sum(~finite))}


def fraction_inside(values: ArrayLike, band: tuple[float, float]) -> float:
    """Fraction of finite ``values`` with r₁ ≤ value ≤ r₂."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan")
    return float(np.mean((v >= band[0]) & (v <= band[1])))


@dataclass
class NeesSummary:
    """NEES of M runs over T steps against its χ² band.

    Attributes:
        per_step: ε̄_k, the average over runs at each step ``(T,)``.
        band: the 95% band of ε̄_k (for M runs, see :func:`chi2_band`).
        band_single: the band of one run's ε_k.
        time_average: the mean of ε̄_k over steps (≈ dof when consistent).
        fraction_inside: the fraction of steps whose ε̄_k lies inside ``band``.
        dof: degrees of freedom n; ``n_runs``: M.
    """

    per_step: Array
    band: tuple[float, float]
    band_single: tuple[float, float]
    time_average: float
    fraction_inside: float
    dof: int
    n_runs: int
    confidence: float

    def to_dict(self, per_step: bool = False) -> dict:
        out = {
            "dof": self.dof,
            "n_runs": self.n_runs,
            "confidence": self.confidence,
            "time_average": self.time_average,
            "band": list(self.band),
            "band_single_run": list(self.band_single),
            "fraction_inside": self.fraction_inside,
        }
        if per_step:
            out["per_step"] = self.per_step.tolist()
        return out


def nees_summary(values: ArrayLike, dof: int, confidence: float = 0.95) -> NeesSummary:
    """Consistency summary of NEES values ``(T,)`` (one run) or ``(M, T)`` (M runs, step-aligned).

    ε̄_k is averaged over runs (NaNs, e.g. steps without truth, ignored); the band is the two-sided
    ``confidence`` band of an M-run average; fraction_inside counts steps with ε̄_k inside it.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        v = v[None, :]
    if v.ndim != 2:
        raise ParameterError(f"NEES values must be (T,) or (M, T), got shape {v.shape}")
    m = v.shape[0]
    with np.errstate(invalid="ignore"):
        counts = np.sum(np.isfinite(v), axis=0)
        per_step = np.where(counts > 0, np.nansum(v, axis=0) / np.maximum(counts, 1), np.nan)
    band = chi2_band(dof, m, confidence)
    finite = per_step[np.isfinite(per_step)]
    return NeesSummary(
        per_step=per_step,
        band=band,
        band_single=chi2_band(dof, 1, confidence),
        time_average=float(np.mean(finite)) if finite.size else float("nan"),
        fraction_inside=fraction_inside(per_step, band),
        dof=int(dof),
        n_runs=m,
        confidence=confidence,
    )


# --------------------------------------------------------------------------- paired comparison

@dataclass(frozen=True)
class PairedDifference:
    """Paired difference d_i = a_i − b_i of a metric over the same runs (lower is better).

    ``mean`` is d̄, ``ci`` the Student-t interval d̄ ± t_{n−1,(1+c)/2} s_d/√n, ``verdict`` one of
    ``"<a> lower"``, ``"<b> lower"`` or ``"no significant difference"``.
    """

    name_a: str
    name_b: str
    mean: float
    ci: tuple[float, float]
    std: float
    n: int
    confidence: float
    verdict: str
    a_better_fraction: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ci"] = list(self.ci)
        return d

    def sentence(self, unit: str = "") -> str:
        """One line, e.g. ``rspkf − ukf: −0.12 m (95% CI −0.2 … −0.05, n = 50): rspkf lower``."""
        u = f" {unit}" if unit else ""
        pct = round(100 * self.confidence)
        return (f"{self.name_a} − {self.name_b}: {self.mean:+.4g}{u} ({pct}% CI {self.ci[0]:+.4g} … "
                f"{self.ci[1]:+.4g}, n = {self.n}): {self.verdict}")


def paired_difference(a: ArrayLike, b: ArrayLike, confidence: float = 0.95,
                      names: tuple[str, str] = ("a", "b")) -> PairedDifference:
    """Mean and t confidence interval of the per-run differences a_i − b_i (runs paired by index).

    Runs where either value is NaN are dropped. The verdict says which is lower when the interval
    excludes zero. With common random numbers across filters this interval is much tighter than
    comparing the two means separately.
    """
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if a.shape != b.shape:
        raise ParameterError(f"paired difference needs equally many runs, got {a.size} and {b.size}")
    keep = np.isfinite(a) & np.isfinite(b)
    d = a[keep] - b[keep]
    n = int(d.size)
    if n == 0:
        nan = float("nan")
        return PairedDifference(names[0], names[1], nan, (nan, nan), nan, 0, confidence,
                                "no data", nan)
    mean = float(np.mean(d))
    if n < 2:
        std, ci = float("nan"), (float("nan"), float("nan"))
    else:
        std = float(np.std(d, ddof=1))
        half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1)) * std / np.sqrt(n)
        ci = (mean - half, mean + half)
    if n >= 2 and ci[1] < 0.0:
        verdict = f"{names[0]} lower"
    elif n >= 2 and ci[0] > 0.0:
        verdict = f"{names[1]} lower"
    elif n >= 2 and std == 0.0 and mean == 0.0:
        verdict = "identical"
    else:
        verdict = "no significant difference"
    return PairedDifference(names[0], names[1], mean, ci, std, n, confidence, verdict,
                            float(np.mean(d < 0.0)))
