"""Noise calibration of a scan dataset against its truth (planar SLAM; no I/O, no filter runs).

``sigmaslam calibrate DATASET`` (docs/calibration.md, "Scan datasets") reads the scans, extracts
their planes and writes a ``run`` configuration; the filter-based parts (the evaluation and the
likelihood fit without truth) are in :mod:`sigmaslam.pipeline.calibrate_scans`.

**Odometry** (:func:`odometry_noise`). The per-step errors ``e_k = u_odo,k − u_true,k`` in the
filter's six components ``[δx δy δz δα δβ δγ]`` (:func:`~sigmaslam.pipeline.metrics.odometry_errors`)
get, per component, the robust centre ``c`` (the bias, standard error ``σ/√n``) and the robust
spread σ of :func:`~sigmaslam.eval.calibration.robust_scale` (slips and heavy tails do not inflate
it). The filter's ``Q = diag((σ_0 + s‖δp‖)²)`` has no bias state, so by default the written σ
folds the bias in as a root-mean-square, ``σ_0 = √(σ² + c²)`` (the defaults of
:class:`~sigmaslam.pipeline.planar.NoiseSettings` are root-mean-square errors, bias included).
The growth with the step length (``odometry_scale``) is the Theil-Sen line of
``|e − c| / Φ⁻¹(3/4)`` against the odometry's step length ``‖δp‖``: for ``e ~ N(c, σ(s)²)`` the
median of ``|e − c|`` is ``Φ⁻¹(3/4) σ(s)``, and the Theil-Sen slope (the median of the pairwise
slopes, breakdown 29 %) is a median line. It is used only when its interval (95 % over the six
components together: 1 − 0.05/6 each) lies above zero and its intercept is positive; then ``σ`` is
the intercept. A scale-like bias (the odometer reads long) shows in the
longitudinal relative error ``ρ_k = e_p,k · δp_k / ‖δp_k‖²`` (true increments); its robust centre
and standard error are reported.

**Planes** (:func:`fit_measurement_noise`; the residuals come from
:func:`sigmaslam.reference.truth.plane_residuals`). Each measured plane ``z`` of a scan is labelled
with its true plane (``world.json`` of a synthetic world, the matching of
:func:`~sigmaslam.reference.truth.label_planes`), which is put in the sensor frame of the true pose
(eq 31). The residual is ``e = z ⊟ z_true`` on the tangent of S² × R at the true plane (the
innovation coordinates of the manifold filter, 3 components) and the filter's noise there is
``R(a, f) = a² Tᵀ Σ_fit T + f² Tᵀ F T``: ``a`` the ``measurement_inflation``, ``F`` the floors
(``normal_floor`` or ``level_normal_floor``, and ``distance_floor``, as
:func:`~sigmaslam.slam.planes.plane_measurements` applies them), ``f`` a common factor on them
(:func:`floor_matrix`). The normalized squared residual ``r² = eᵀ R⁻¹ e`` of a consistent noise
model is χ²(3). ``a`` (and ``f``, when fitted) make the quartiles of ``r²`` those of χ²(3):
least squares on the log-quantiles at 1/4, 1/2, 3/4 (a wrong label, up to a quarter of the planes,
does not move them). With ``f`` fixed at 1 only ``a`` is fitted, to the median; when the floors
alone already give a median ``r²`` below χ²₃'s, no inflation can, and the floors are reported as
too large.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, stats

from ..errors import ParameterError
from ..slam.planes import normal_floors, odometry_increment
from .calibration import MAD_FACTOR, RobustScale, robust_scale

Array = NDArray[np.float64]

__all__ = ["MIN_PLANES", "MIN_STEPS", "ODOMETRY_NAMES", "MeasurementFit", "OdometryFit", "PlaneResiduals",
           "fit_measurement_noise", "floor_matrix", "normalized_residuals", "odometry_noise"]

#: the filter's odometry components
ODOMETRY_NAMES = ("dx", "dy", "dz", "dalpha", "dbeta", "dgamma")
ODOMETRY_UNITS = ("m", "m", "m", "rad", "rad", "rad")
#: fewest odometry steps with truth, and fewest labelled planes, a calibration accepts
MIN_STEPS = 10
MIN_PLANES = 20
#: the confidence of each component's slope interval: 95 % over the six components together (Bonferroni)
SLOPE_CONFIDENCE = 1.0 - 0.05 / 6
#: the quantiles of r² matched to χ²(3), and the bounds of the fitted factors
QUANTILES = (0.25, 0.5, 0.75)
FACTOR_BOUNDS = (1e-3, 1e3)
#: the tangent dimension of a plane measurement on S² × R
PLANE_DOF = 3


# ----------------------------------------------------------------------------- odometry


@dataclass
class OdometryFit:
    """The calibrated odometry noise of :func:`odometry_noise` (per component ``dx … dgamma``).

    Attributes:
        sigma: the written ``odometry_sigma`` (σ₀, with the bias folded in when ``fold_bias``).
        scale: the written ``odometry_scale`` (0 where the growth with step length is not significant).
        spread: the robust scale of each component's errors (centre = bias, σ, its standard error).
        bias_se: the standard error of each bias, ``σ/√n``.
        slope, slope_interval: the Theil-Sen slope of the σ line against the step length and its
            interval (:data:`SLOPE_CONFIDENCE`); intercept: its σ at a zero step.
        scale_used: whether the slope was significant (its interval above zero, a positive intercept).
        relative_bias, relative_bias_se: the robust centre of the longitudinal relative error ρ
            (a scale error of the odometer) and its standard error.
        steps: the number of steps; step_length: their median length (m).
        fold_bias: whether ``sigma`` includes the bias.
    """

    sigma: tuple[float, ...]
    scale: tuple[float, ...]
    spread: list[RobustScale]
    bias_se: tuple[float, ...]
    slope: tuple[float, ...]
    slope_interval: tuple[tuple[float, float], ...]
    intercept: tuple[float, ...]
    scale_used: tuple[bool, ...]
    relative_bias: float
    relative_bias_se: float
    steps: int
    step_length: float
    fold_bias: bool

    @property
    def scale_like_bias(self) -> bool:
        """Whether the relative longitudinal bias is more than 3 standard errors from zero."""
        return bool(abs(self.relative_bias) > 3.0 * self.relative_bias_se)

    def to_dict(self) -> dict:
        comps = {}
        for j, name in enumerate(ODOMETRY_NAMES):
            comps[name] = {**self.spread[j].as_dict(), "bias": self.spread[j].center,
                           "bias_se": self.bias_se[j],
                           "written_sigma": self.sigma[j], "written_scale": self.scale[j],
                           "slope": self.slope[j], "slope_interval": list(self.slope_interval[j]),
                           "intercept": self.intercept[j], "scale_used": self.scale_used[j]}
        return {"components": comps, "relative_bias": self.relative_bias,
                "relative_bias_se": self.relative_bias_se, "scale_like_bias": self.scale_like_bias,
                "steps": self.steps, "median_step_m": self.step_length, "fold_bias": self.fold_bias}


def _sigma_line(y: Array, s: Array) -> tuple[float, float, float, float]:
    """Theil-Sen ``y ≈ a + b s``: ``(a, b, b_low, b_high)`` with the :data:`SLOPE_CONFIDENCE` interval of
    ``b``; a slope of 0 with an infinite interval when the step lengths do not vary."""
    if np.ptp(s) <= 1e-9 * max(float(np.max(np.abs(s))), 1.0):
        return float(np.median(y)), 0.0, -math.inf, math.inf
    res = stats.theilslopes(y, s, alpha=SLOPE_CONFIDENCE)
    return float(res.intercept), float(res.slope), float(res.low_slope), float(res.high_slope)


def odometry_noise(errors: ArrayLike, odometry: ArrayLike, truth: ArrayLike, method: str = "trimmed",
                   fold_bias: bool = True) -> OdometryFit:
    """The odometry noise of the planar filter (module docstring): robust σ and bias per component,
    the significant growth with step length, the relative longitudinal bias. ``errors`` ``(T−1, 6)``
    are ``u_odometry − u_true`` (:func:`~sigmaslam.pipeline.metrics.odometry_errors`) of the odometry
    poses ``odometry`` ``(T, 4, 4)`` against the true poses ``truth`` of the same scans."""
    odo, gt = np.asarray(odometry, dtype=float), np.asarray(truth, dtype=float)
    e = np.asarray(errors, dtype=float)
    if odo.shape != gt.shape or odo.ndim != 3 or odo.shape[1:] != (4, 4):
        raise ParameterError(f"odometry and truth poses must be two (T, 4, 4) arrays, got {odo.shape} and "
                             f"{gt.shape}")
    if len(odo) - 1 < MIN_STEPS:
        raise ParameterError(f"only {max(len(odo) - 1, 0)} odometry steps with truth: the calibration needs "
                             f"at least {MIN_STEPS} (at least {MIN_STEPS + 1} scans)")
    if e.shape != (len(odo) - 1, 6):
        raise ParameterError(f"odometry errors must be ({len(odo) - 1}, 6), got {e.shape}")
    u_odo = odometry_increment(odo[:-1], odo[1:])
    u_true = odometry_increment(gt[:-1], gt[1:])
    s = np.linalg.norm(u_odo[:, :3], axis=1)
    spread = [robust_scale(e[:, j], method) for j in range(6)]
    sigma, scale, slopes, intervals, intercepts, used = [], [], [], [], [], []
    for j, sc in enumerate(spread):
        a, b, lo, hi = _sigma_line(np.abs(e[:, j] - sc.center) * MAD_FACTOR, s)
        # a growth only: Q cannot shrink with the step, and a line through a negative σ at ‖δp‖ = 0
        # extrapolates a short range of step lengths beyond what it supports
        significant = lo > 0.0 and a > 0.0
        base = a if significant else sc.sigma
        slope = b if significant else 0.0
        sigma.append(math.hypot(base, sc.center) if fold_bias else base)
        scale.append(slope)
        slopes.append(b)
        intervals.append((lo, hi))
        intercepts.append(a)
        used.append(significant)
    t_len = np.linalg.norm(u_true[:, :3], axis=1)
    moving = t_len > 1e-6
    if np.count_nonzero(moving) >= 3:
        rho = robust_scale(np.sum(e[moving, :3] * u_true[moving, :3], axis=1) / t_len[moving] ** 2, method)
        rel, rel_se = rho.center, rho.sigma / math.sqrt(rho.n)
    else:
        rel, rel_se = float("nan"), float("nan")
    return OdometryFit(tuple(float(v) for v in sigma), tuple(float(v) for v in scale), spread,
                       tuple(float(sc.sigma / math.sqrt(sc.n)) for sc in spread), tuple(slopes),
                       tuple(intervals), tuple(intercepts), tuple(used), float(rel), float(rel_se),
                       len(e), float(np.median(s)), fold_bias)


# ----------------------------------------------------------------------------- planes


@dataclass
class PlaneResiduals:
    """Measured planes against their true planes, on the tangent of S² × R at the true plane.

    Attributes:
        residual: ``(K, 3)`` ``z ⊟ z_true``.
        fit: ``(K, 3, 3)`` the extractor's fit covariance in those coordinates (``Tᵀ Σ_fit T``).
        floor: ``(K, 3, 3)`` the floors' covariance there (``Tᵀ F T``, F of the noise settings given).
        scan: ``(K,)`` the scan of each plane; level: whether it is level in the sensor frame.
        measured: planes measured in all; labelled: those with a true plane (= K).
    """

    residual: Array
    fit: Array
    floor: Array
    scan: NDArray[np.int64]
    level: NDArray[np.bool_]
    measured: int = 0

    @property
    def labelled(self) -> int:
        return int(self.residual.shape[0])


def floor_matrix(z: Array, noise) -> Array:
    """``F = diag(σ_n², σ_n², σ_n², σ_d²)`` of each plane ``z`` ``(M, 4)``, σ_n the level or the other
    normal floor of ``noise`` as :func:`~sigmaslam.slam.planes.plane_measurements` chooses it
    (:func:`~sigmaslam.slam.planes.normal_floors`)."""
    sn = normal_floors(z, noise)
    diag = np.stack([sn, sn, sn, np.full(len(z), noise.distance_floor)], axis=1) ** 2
    return np.einsum("ki,ij->kij", diag, np.eye(4))


def normalized_residuals(res: PlaneResiduals, inflation: float, floor_factor: float = 1.0) -> Array:
    """``r²_k = e_kᵀ R_k⁻¹ e_k`` with ``R = a² fit + f² floor`` (χ²(3) for a consistent noise model)."""
    R = inflation**2 * res.fit + floor_factor**2 * res.floor
    R = 0.5 * (R + np.swapaxes(R, -1, -2))
    x = np.linalg.solve(R, res.residual[..., None])[..., 0]
    return np.einsum("ki,ki->k", res.residual, x)


@dataclass
class MeasurementFit:
    """The plane measurement noise of :func:`fit_measurement_noise`.

    Attributes:
        inflation: the fitted ``measurement_inflation`` (None: not reachable with the floors kept).
        floor_factor: the factor on the floors (1 when they were kept).
        floors_fitted: whether the floor factor was fitted.
        inflation_se: approximate standard error of the inflation (the median of r² at n planes,
            in the limit where the fit covariance dominates: ``a`` ∝ √median).
        quantiles: r² at :data:`QUANTILES` before (the given noise) and after, and χ²(3)'s.
        inside_before, inside_after: the share of r² within χ²₃'s 95 % quantile.
        floors_only_median: the median r² of the floors alone (a → 0).
        n: labelled planes; measured: planes measured.
        message: why the inflation is None, else empty.
    """

    inflation: float | None
    floor_factor: float
    floors_fitted: bool
    inflation_se: float
    quantiles: dict
    inside_before: float
    inside_after: float
    floors_only_median: float
    n: int
    measured: int
    message: str = ""
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"inflation": self.inflation, "floor_factor": self.floor_factor,
                "floors_fitted": self.floors_fitted, "inflation_se": self.inflation_se,
                "quantiles": self.quantiles, "inside_before": self.inside_before,
                "inside_after": self.inside_after, "floors_only_median": self.floors_only_median,
                "labelled_planes": self.n, "measured_planes": self.measured, "message": self.message,
                **self.details}


def _quantile_misfit(res: PlaneResiduals, log_a: float, log_f: float, quantiles: Sequence[float]) -> float:
    q = np.quantile(normalized_residuals(res, math.exp(log_a), math.exp(log_f)), quantiles)
    target = stats.chi2.ppf(quantiles, PLANE_DOF)
    return float(np.sum((np.log(np.maximum(q, 1e-300)) - np.log(target)) ** 2))


def fit_measurement_noise(res: PlaneResiduals, inflation: float, fit_floors: bool = True,
                          quantiles: Sequence[float] = QUANTILES) -> MeasurementFit:
    """``measurement_inflation`` (and a factor on the floors with ``fit_floors``) so that the normalized
    squared residuals of ``res`` follow χ²(3) (module docstring); ``inflation`` is the current value
    (the 'before' and the fit's start)."""
    n = res.labelled
    if n < MIN_PLANES:
        raise ParameterError(f"only {n} measured planes matched a true plane: the measurement calibration "
                             f"needs at least {MIN_PLANES}")
    chi_q = stats.chi2.ppf(quantiles, PLANE_DOF)
    upper = stats.chi2.ppf(0.95, PLANE_DOF)
    before = normalized_residuals(res, inflation, 1.0)
    floors_only = float(np.median(normalized_residuals(res, FACTOR_BOUNDS[0], 1.0)))
    lo, hi = math.log(FACTOR_BOUNDS[0]), math.log(FACTOR_BOUNDS[1])
    message = ""
    a: float | None
    if fit_floors:
        x0 = np.array([math.log(max(inflation, FACTOR_BOUNDS[0])), 0.0])
        opt = optimize.minimize(lambda x: _quantile_misfit(res, x[0], x[1], quantiles), x0, method="Powell",
                                bounds=[(lo, hi), (lo, hi)], options={"xtol": 1e-3, "ftol": 1e-6})
        a, f = math.exp(float(opt.x[0])), math.exp(float(opt.x[1]))
        details = {"quantile_misfit": float(opt.fun), "optimizer_evaluations": int(opt.nfev)}
    else:
        f = 1.0
        target = stats.chi2.ppf(0.5, PLANE_DOF)

        def g(log_a: float) -> float:
            median = float(np.median(normalized_residuals(res, math.exp(log_a), 1.0)))
            return math.log(median) - math.log(target)

        if g(lo) < 0.0:
            a = None
            message = (f"the floors alone give a median r² of {floors_only:.3g} < χ²₃'s {target:.3g}: "
                       "no inflation can fit; the floors are too large for these residuals")
        elif g(hi) > 0.0:
            a = None
            message = f"an inflation of {FACTOR_BOUNDS[1]:g} leaves the median r² above χ²₃'s"
        else:
            a = math.exp(optimize.brentq(g, lo, hi, xtol=1e-6))
        details = {}
    after = normalized_residuals(res, a, f) if a is not None else before
    m3 = stats.chi2.ppf(0.5, PLANE_DOF)
    se_median = math.sqrt(0.25 / n) / stats.chi2.pdf(m3, PLANE_DOF)
    se = (a if a is not None else float("nan")) * 0.5 * se_median / m3
    table = {"p": list(quantiles), "chi2": [float(v) for v in chi_q],
             "before": [float(v) for v in np.quantile(before, quantiles)],
             "after": [float(v) for v in np.quantile(after, quantiles)]}
    details["level_planes"] = int(np.count_nonzero(res.level))
    return MeasurementFit(a, f, fit_floors, float(se), table, float(np.mean(before <= upper)),
                          float(np.mean(after <= upper)), floors_only, n, res.measured, message, details)
