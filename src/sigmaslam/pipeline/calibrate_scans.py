"""Noise calibration of a scan dataset for planar SLAM: with truth, without (likelihood), evaluation.

``sigmaslam calibrate DATASET`` (docs/calibration.md, "Scan datasets") extracts the planes once
(:func:`~sigmaslam.pipeline.run.extract_all`) and calls these on the extracted sequence; nothing
here reads a file or prints.

**With truth** (:func:`calibrate_scans_with_truth`): the odometry noise from the per-step
odometry errors against the truth increments and the plane measurement noise from the measured
planes against the true planes (when the dataset has them; the residuals are made by
:func:`sigmaslam.reference.truth.plane_residuals`, a layer above, and passed in), the estimators of
:mod:`sigmaslam.eval.scan_calibration`. No filter run.

**Without truth** (:func:`calibrate_scans_likelihood`): maximum likelihood of the filter's own
innovations over three log-scale factors θ = (θ_t, θ_r, θ_m): ``e^θ_t`` on the translation σ's
(``odometry_sigma[:3]`` and ``odometry_scale[:3]``), ``e^θ_r`` on the rotation σ's (``[3:]``) and
``e^θ_m`` on ``measurement_inflation``. The objective is −Σ_k log N(ν_k; 0, S_k) over the scans of
the first ``fit_fraction`` of the sequence (:attr:`~sigmaslam.pipeline.run.RunResult.log_likelihood`,
per scan the sum over its updates), minimized derivative-free (bounded Nelder-Mead, θ within
±log :data:`MAX_SCALE`, a starting simplex of factors e^0.5, at most ``max_evaluations`` filter runs,
the structure of :func:`~sigmaslam.pipeline.calibrate2d.calibrate_likelihood`); the rest of the
sequence is held out. The set of matched planes changes with the noise (the χ² gates), so the
objective is piecewise smooth.

:func:`evaluate_scan_noise` runs the filter with a noise and reports the log-likelihood, the share of
scans with updates whose NIS is inside its 95 % χ² bound and, with truth, the vehicle NEES: its
time average and the share of scans inside its two-sided 95 % χ²(6) band (from scan 1 on: scan 0 is
the anchor).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from ..errors import ParameterError
from ..eval.metrics import chi2_band, nees_in_band
from ..eval.scan_calibration import (
    MIN_STEPS,
    ODOMETRY_NAMES,
    ODOMETRY_UNITS,
    MeasurementFit,
    OdometryFit,
    PlaneResiduals,
    fit_measurement_noise,
    odometry_noise,
)
from .calibrate2d import MAX_SCALE, check_fit_options, likelihood_objective, nis_inside
from .metrics import odometry_errors
from .planar import NoiseSettings, SlamSettings
from .run import run_planar_slam
from .scans import ScanPlanes

Array = NDArray[np.float64]

__all__ = ["ESTIMATES", "NEES_DOF", "ScanCalibration", "calibrate_scans_likelihood",
           "calibrate_scans_with_truth", "evaluate_scan_noise", "scaled_noise"]

#: what the truth method estimates (``--estimate``)
ESTIMATES = ("both", "odometry", "measurement")
#: the vehicle pose's degrees of freedom (the NEES) and the first scan counted (0 is the anchor)
NEES_DOF = 6
FIRST_SCAN = 1


@dataclass
class ScanCalibration:
    """A scan-dataset calibration result.

    Attributes:
        method: ``truth`` or ``likelihood``.
        noise: the calibrated :class:`~sigmaslam.pipeline.planar.NoiseSettings` (the keys not
            estimated are the starting noise's).
        estimated: the ``noise.*`` keys estimated.
        explanation: one line per estimated value saying how it was obtained.
        details: JSON-ready diagnostics.
        before, after: :func:`evaluate_scan_noise` of the starting and the calibrated noise (or None).
    """

    method: str
    noise: NoiseSettings
    estimated: list[str] = field(default_factory=list)
    explanation: list[str] = field(default_factory=list)
    details: dict = field(default_factory=dict)
    before: dict | None = None
    after: dict | None = None


def _odometry(sequence: Sequence[ScanPlanes]) -> Array:
    return np.array([item.odometry_pose for item in sequence], dtype=float)


def _truth_of(sequence: Sequence[ScanPlanes], truth: Array) -> Array:
    """The true poses of the scans of ``sequence`` (by their index in the dataset)."""
    idx = np.array([item.index for item in sequence], dtype=int)
    if idx.size and (idx.min() < 0 or idx.max() >= len(truth)):
        raise ParameterError(f"the dataset's truth has {len(truth)} poses, fewer than its scans "
                             f"(scan {int(idx.max())})")
    return np.asarray(truth, dtype=float)[idx]


def _odometry_lines(fit: OdometryFit, method: str) -> list[str]:
    lines = []
    for j, (name, unit) in enumerate(zip(ODOMETRY_NAMES, ODOMETRY_UNITS)):
        sc = fit.spread[j]
        how = (f"{method} σ {sc.sigma:.3g} ±{sc.sigma_se:.2g}" if not fit.scale_used[j] else
               f"Theil-Sen σ line {fit.intercept[j]:.3g} + {fit.slope[j]:.3g}·‖δp‖ (slope interval "
               f"{fit.slope_interval[j][0]:.3g}…{fit.slope_interval[j][1]:.3g})")
        fold = f", bias {sc.center:+.3g} ±{fit.bias_se[j]:.2g} folded in as √(σ² + bias²)" if fit.fold_bias \
            else f", bias {sc.center:+.3g} ±{fit.bias_se[j]:.2g} (not in σ)"
        scale = f"; odometry_scale {fit.scale[j]:.3g} {unit}/m" if fit.scale_used[j] else ""
        lines.append(f"odometry_sigma {name} = {fit.sigma[j]:.4g} {unit}: {how} of {fit.steps} steps "
                     f"u_odo − u_true ({100 * sc.outlier_fraction:.1f}% beyond 5σ, plain std {sc.std:.3g}"
                     f"{fold}){scale}")
    verdict = "a scale-like bias" if fit.scale_like_bias else "no significant scale-like bias"
    lines.append(f"longitudinal relative odometry error (e_p·δp/‖δp‖²): {100 * fit.relative_bias:+.2f}% "
                 f"±{100 * fit.relative_bias_se:.2f}%: {verdict} (median step {fit.step_length:.3g} m)")
    return lines


def _measurement_lines(fit: MeasurementFit, noise: NoiseSettings, before: NoiseSettings) -> list[str]:
    q = fit.quantiles
    quart = "/".join(f"{v:.3g}" for v in q["after"])
    lines = [f"measurement_inflation = {noise.measurement_inflation:.4g} (±{fit.inflation_se:.2g}; was "
             f"{before.measurement_inflation:.4g}): quartiles of r² = eᵀR⁻¹e of {fit.n} labelled planes "
             f"(of {fit.measured}) against their true planes, e = z ⊟ z_true on S²×R at the true pose, "
             f"now {quart} (χ²₃: {'/'.join(f'{v:.3g}' for v in q['chi2'])}; before "
             f"{'/'.join(f'{v:.3g}' for v in q['before'])}); inside χ²₃ 95%: "
             f"{100 * fit.inside_before:.1f}% → {100 * fit.inside_after:.1f}%"]
    if fit.floors_fitted:
        lines.append(f"normal_floor = {noise.normal_floor:.4g} rad, level_normal_floor = "
                     f"{noise.level_normal_floor:.4g} rad, distance_floor = {noise.distance_floor:.4g} m: "
                     f"the floors ×{fit.floor_factor:.3g}, fitted with the inflation to the same quartiles "
                     f"(the floors alone gave a median r² of {fit.floors_only_median:.3g})")
    return lines


def calibrate_scans_with_truth(sequence: Sequence[ScanPlanes], truth: Array, noise: NoiseSettings,
                               planes: PlaneResiduals | None = None, method: str = "trimmed",
                               fold_bias: bool = True, fit_floors: bool = True,
                               estimate: str = "both") -> ScanCalibration:
    """The odometry noise of the extracted ``sequence`` against the true poses ``truth`` (by scan
    index) and, given the residuals of its planes against the true planes (``planes``:
    :func:`sigmaslam.reference.truth.plane_residuals`, made with ``noise``), the plane measurement
    noise; ``noise`` is the starting noise (its other keys are kept). ``estimate``
    (:data:`ESTIMATES`) limits the calibration to the odometry or to the measurement part. Module
    docstring; the estimators are :func:`~sigmaslam.eval.scan_calibration.odometry_noise` and
    :func:`~sigmaslam.eval.scan_calibration.fit_measurement_noise`."""
    if estimate not in ESTIMATES:
        raise ParameterError(f"unknown estimate {estimate!r}: choose one of {', '.join(ESTIMATES)}")
    if len(sequence) < MIN_STEPS + 1:
        raise ParameterError(f"only {len(sequence)} scans: the calibration needs at least {MIN_STEPS + 1}")
    odo = _odometry(sequence)
    gt = _truth_of(sequence, truth)
    ofit = odometry_noise(odometry_errors(odo, gt), odo, gt, method, fold_bias)
    details: dict = {"odometry": ofit.to_dict(), "robust_method": method, "estimate": estimate}
    lines = _odometry_lines(ofit, method)
    if estimate == "measurement":
        new, estimated = noise, []
        lines = [f"(not written: --estimate measurement) {line}" for line in lines]
    else:
        new = replace(noise, odometry_sigma=ofit.sigma, odometry_scale=ofit.scale)
        estimated = ["odometry_sigma", "odometry_scale"]
    if estimate == "odometry":
        details["measurement"] = {"skipped": "--estimate odometry"}
    elif planes is None:
        details["measurement"] = {"skipped": "no true planes (world.json)"}
        lines.append("measurement noise: not calibrated (the dataset has no true planes, world.json); "
                     "the base configuration's measurement_inflation and floors are kept")
    else:
        mfit = fit_measurement_noise(planes, noise.measurement_inflation, fit_floors)
        details["measurement"] = mfit.to_dict()
        if mfit.inflation is None:
            lines.append(f"measurement noise: not calibrated ({mfit.message}); pass --fit-floors")
            if not estimated:
                raise ParameterError(f"nothing calibrated: {mfit.message}")
        else:
            f = mfit.floor_factor
            new = replace(new, measurement_inflation=mfit.inflation,
                          **({"normal_floor": noise.normal_floor * f,
                              "level_normal_floor": noise.level_normal_floor * f,
                              "distance_floor": noise.distance_floor * f} if mfit.floors_fitted else {}))
            estimated.append("measurement_inflation")
            if mfit.floors_fitted:
                estimated += ["normal_floor", "level_normal_floor", "distance_floor"]
            lines += _measurement_lines(mfit, new, noise)
    return ScanCalibration("truth", new, estimated, lines, details)


def evaluate_scan_noise(sequence: Sequence[ScanPlanes], settings: SlamSettings, truth: Array | None = None,
                        split: int | None = None) -> dict:
    """Run the planar filter of ``settings`` on ``sequence`` and summarize (module docstring); with
    ``split`` also the log-likelihood and NIS share of the scans before it (``fit``) and from it on
    (``held_out``)."""
    result = run_planar_slam(list(sequence), settings.filter, settings=settings, ground_truth=truth,
                             workers=0)
    ll = result.log_likelihood
    out = {"filter": settings.filter, "log_likelihood": float(np.nansum(ll)),
           "updated_scans": int(np.isfinite(ll).sum()), "nis_inside": nis_inside(result.consistency),
           "diverged": bool(result.consistency.get("diverged")), "runtime_s": result.wall_seconds}
    if result.metrics:
        m = result.metrics
        band = chi2_band(NEES_DOF, 1, 0.95)
        out["nees"] = {**nees_in_band(m["nees"]["per_scan"], band, FIRST_SCAN), "band": list(band)}
        out["position_error"] = {"mean": m["position_error"]["mean"], "max": m["position_error"]["max"]}
    if split is not None:
        late = np.arange(len(ll)) >= split
        out["fit"] = {"log_likelihood": float(np.nansum(ll[~late])),
                      "nis_inside": nis_inside(result.consistency, ~late)}
        out["held_out"] = {"log_likelihood": float(np.nansum(ll[late])),
                           "nis_inside": nis_inside(result.consistency, late)}
    return out


def scaled_noise(noise: NoiseSettings, theta: Array) -> NoiseSettings:
    """``noise`` with the translation σ's × e^θ₀, the rotation σ's × e^θ₁ and the inflation × e^θ₂."""
    f = np.exp(np.repeat(np.asarray(theta[:2], dtype=float), 3))
    return replace(noise, odometry_sigma=tuple(float(v) for v in np.asarray(noise.odometry_sigma) * f),
                   odometry_scale=tuple(float(v) for v in np.asarray(noise.odometry_scale) * f),
                   measurement_inflation=float(noise.measurement_inflation * math.exp(theta[2])))


def calibrate_scans_likelihood(sequence: Sequence[ScanPlanes], settings: SlamSettings,
                               fit_fraction: float = 0.7, max_evaluations: int = 30,
                               progress: Callable[[int, float], None] | None = None) -> ScanCalibration:
    """Maximum likelihood of the innovations over the three log-scale factors (module docstring), on
    the first ``fit_fraction`` of the scans of ``sequence``; ``settings`` holds the filter and the
    starting noise. ``progress(evaluations, objective)`` after each filter run."""
    check_fit_options(fit_fraction, max_evaluations)
    split = round(fit_fraction * len(sequence))
    if split < MIN_STEPS + 1 or len(sequence) - split < 1:
        raise ParameterError(f"{len(sequence)} scans: the likelihood fit needs at least {MIN_STEPS + 1} "
                             f"fitted scans and one held out (fitted share {fit_fraction:g})")
    fit_part = list(sequence[:split])
    base = settings.noise
    bound = math.log(MAX_SCALE)
    objective = likelihood_objective(
        lambda theta: run_planar_slam(fit_part, settings.filter, workers=0,
                                      settings=replace(settings, noise=scaled_noise(base, theta))),
        bound, progress)

    x0 = np.zeros(3)
    simplex = np.vstack([x0, x0 + 0.5 * np.eye(3)])
    opt = optimize.minimize(objective, x0, method="Nelder-Mead", bounds=[(-bound, bound)] * 3,
                            options={"maxfev": max_evaluations, "initial_simplex": simplex,
                                     "xatol": 0.02, "fatol": 0.5})
    theta = np.asarray(opt.x, dtype=float)
    new = scaled_noise(base, theta)
    what = f"maximum likelihood of the {settings.filter} innovations over the first {split} scans"
    lines = [f"odometry_sigma, odometry_scale dx dy dz ×{math.exp(theta[0]):.3g}: {what}",
             f"odometry_sigma, odometry_scale dalpha dbeta dgamma ×{math.exp(theta[1]):.3g}: the same fit",
             f"measurement_inflation = {new.measurement_inflation:.4g} (×{math.exp(theta[2]):.3g}): "
             "the same fit"]
    details = {"filter": settings.filter, "fit_fraction": fit_fraction, "split_scan": split,
               "evaluations": int(opt.nfev), "max_evaluations": max_evaluations,
               "converged": bool(opt.success), "optimizer_message": str(opt.message),
               "fit_negative_log_likelihood": float(opt.fun), "log_scales": [float(v) for v in theta]}
    return ScanCalibration("likelihood", new, ["odometry_sigma", "odometry_scale", "measurement_inflation"],
                           lines, details)
