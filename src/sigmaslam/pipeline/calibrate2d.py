"""Noise calibration of a 2D log with the filter: likelihood of the innovations, and evaluation.

**Without truth** (:func:`calibrate_likelihood`): maximum likelihood of the filter's own innovation
sequence. The parameters are log-scales of the starting σ, one per control and per measurement
component (θ; σ = σ₀·e^θ); the objective is −Σ_k log N(ν_k; 0, S_k) over the time stamps of the first
part of the log (the Gaussian log-likelihood of :class:`~sigmaslam.filter.UpdateRecord`, summed per
stamp in :attr:`~sigmaslam.pipeline.slam2d.Slam2DResult.log_likelihood`), minimized
derivative-free (Nelder-Mead, a starting simplex of factors e^0.5 on each σ, at most
``max_evaluations`` filter runs on the fitted part); the last part is held out and its
log-likelihood is reported before and after (:func:`evaluate_noise` with ``split_time``). Under nn or
jcbb association the set of fused measurements changes with the noise, so the objective is
piecewise constant in places; with known ids it is smooth.

**With truth**: :func:`sigmaslam.eval.calibration.calibrate_with_truth` (no filter runs).

:func:`evaluate_noise` runs the filter with a set of σ and reports the total log-likelihood and the
fraction of updated time stamps whose NIS is inside its 95 % χ² bound (the bound of
:func:`sigmaslam.eval.consistency.nis_consistency`). No I/O here; ``sigmaslam calibrate`` reads the
log and writes the config.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from scipy import optimize, stats

from ..datasets.log2d import Log2D
from ..errors import ParameterError, SigmaslamError
from ..eval.calibration import CONTROL_NAMES, Calibration
from .slam2d import Slam2DSettings, resolve_settings, run_slam2d

Array = NDArray[np.float64]

__all__ = ["MAX_SCALE", "calibrate_likelihood", "check_fit_options", "evaluate_noise", "likelihood_objective",
           "nis_inside", "slice_log"]


def slice_log(log: Log2D, t_end: float) -> Log2D:
    """The records of ``log`` with times before ``t_end`` (landmarks and noise kept)."""
    o = log.odometry_t < t_end
    z = log.observation_t < t_end
    g = log.truth_t < t_end
    return replace(log, odometry_t=log.odometry_t[o], odometry_u=log.odometry_u[o],
                   observation_t=log.observation_t[z], observation_z=log.observation_z[z],
                   observation_id=[i for i, k in zip(log.observation_id, z) if k],
                   truth_t=log.truth_t[g], truth_pose=log.truth_pose[g])


def nis_inside(consistency: dict, mask: NDArray[np.bool_] | None = None) -> float | None:
    """The fraction of updated time stamps whose NIS is at most its 95 % χ² quantile."""
    nis = np.array([np.nan if v is None else v for v in consistency["nis"]], dtype=float)
    dof = np.asarray(consistency["dof"], dtype=int)
    valid = dof > 0
    if mask is not None:
        valid &= mask
    if not valid.any():
        return None
    upper = stats.chi2.ppf(consistency.get("confidence", 0.95), dof[valid])
    return float(np.mean(nis[valid] <= upper))


def evaluate_noise(log: Log2D, settings: Slam2DSettings, split_time: float | None = None) -> dict:
    """Run ``slam2d`` on ``log`` with ``settings`` (:class:`~sigmaslam.pipeline.slam2d.Slam2DSettings`)
    and summarize: total log-likelihood, NIS inside fraction, and with ``split_time`` the same for
    the time stamps before it (``fit``) and from it on (``held_out``)."""
    result = run_slam2d(log, settings)
    ll = result.log_likelihood
    out = {"control": list(result.settings["control_noise"]),
           "observation": list(result.settings["observation_noise"]),
           "log_likelihood": float(np.nansum(ll)), "updated_stamps": int(np.isfinite(ll).sum()),
           "nis_inside": nis_inside(result.consistency),
           "diverged": bool(result.consistency.get("diverged")), "runtime_s": result.runtime}
    if split_time is not None:
        late = result.times >= split_time
        out["fit"] = {"log_likelihood": float(np.nansum(ll[~late])),
                      "nis_inside": nis_inside(result.consistency, ~late)}
        out["held_out"] = {"log_likelihood": float(np.nansum(ll[late])),
                           "nis_inside": nis_inside(result.consistency, late)}
    return out


#: log-scales are kept within ±log(this): a factor 1000 either way of the starting σ
MAX_SCALE = 1000.0


def check_fit_options(fit_fraction: float, max_evaluations: int) -> None:
    """Raise unless the fitted share is in (0, 1) and at least one evaluation is allowed."""
    if not 0.0 < fit_fraction < 1.0:
        raise ParameterError(f"the fitted fraction must be in (0, 1), got {fit_fraction}")
    if max_evaluations < 1:
        raise ParameterError(f"--max-evaluations must be at least 1, got {max_evaluations}")


def likelihood_objective(run: Callable[[NDArray[np.float64]], object], bound: float,
                         progress: Callable[[int, float], None] | None = None) -> Callable[[NDArray], float]:
    """The objective of a likelihood calibration: ``θ ↦ −Σ_k log N(ν_k; 0, S_k)``, the summed
    innovation log-likelihoods (``log_likelihood``) of the filter run ``run(θ)`` over log-scale
    factors θ; infinite outside ``|θ_i| ≤ bound`` or when the run fails. ``progress(evaluations,
    value)`` after each run."""
    evaluations = [0]

    def objective(theta: NDArray[np.float64]) -> float:
        if np.any(np.abs(theta) > bound):
            return float("inf")
        try:
            value = -float(np.nansum(run(theta).log_likelihood))
        except SigmaslamError:
            value = float("inf")
        evaluations[0] += 1
        if progress is not None:
            progress(evaluations[0], value)
        return value if math.isfinite(value) else float("inf")

    return objective


def calibrate_likelihood(log: Log2D, settings: Slam2DSettings, fit_fraction: float = 0.7,
                         max_evaluations: int = 60,
                         progress: Callable[[int, float], None] | None = None) -> Calibration:
    """Maximum likelihood of the innovation sequence over log-scales of the starting σ (module
    docstring). ``settings`` (:class:`~sigmaslam.pipeline.slam2d.Slam2DSettings`) holds the filter
    and the starting σ (else the log's NOISE records); the first ``fit_fraction`` of the log's time
    span is fitted, the rest held out. ``progress(evaluations, objective)`` after each evaluation."""
    check_fit_options(fit_fraction, max_evaluations)
    base = resolve_settings(log, settings)
    times = np.unique(np.concatenate([log.odometry_t, log.observation_t, log.truth_t]))
    split = float(times[0] + fit_fraction * (times[-1] - times[0]))
    fit_log = slice_log(log, split)
    if fit_log.observation_t.size == 0:
        raise ParameterError(f"{log.source}: no observation in the fitted part of the log")
    u0 = np.asarray(base.control_noise, dtype=float)
    z0 = np.asarray(base.observation_noise, dtype=float)
    if np.any(u0 <= 0.0):
        raise ParameterError("the likelihood calibration scales the starting control σ: give values > 0 "
                             "(--control-noise)")
    nu = u0.size

    def noise(theta: Array) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return tuple(map(float, u0 * np.exp(theta[:nu]))), tuple(map(float, z0 * np.exp(theta[nu:])))

    def run(theta: Array):
        cu, cz = noise(theta)
        return run_slam2d(fit_log, replace(base, control_noise=cu, observation_noise=cz))

    objective = likelihood_objective(run, math.log(MAX_SCALE), progress)

    x0 = np.zeros(nu + 2)
    simplex = np.vstack([x0, x0 + 0.5 * np.eye(nu + 2)])  # a factor e^0.5 ≈ 1.65 on each σ
    opt = optimize.minimize(objective, x0, method="Nelder-Mead",
                            options={"maxfev": max_evaluations, "initial_simplex": simplex,
                                     "xatol": 0.01, "fatol": 0.05})
    cu, cz = noise(np.asarray(opt.x))
    kind = log.odometry_kind or "vw"
    names = CONTROL_NAMES[kind]
    unit = base.control_unit if kind != "delta" else "increment"
    lines = [f"control {n} = {v:.4g} (starting {s:.4g}, ×{v / s:.3g}): maximum likelihood of the "
             f"{base.filter} innovations over the first {100 * fit_fraction:.0f}% of the log"
             for n, v, s in zip(names, cu, u0)]
    lines += [f"observation {n} = {v:.4g} (starting {s:.4g}, ×{v / s:.3g}): the same fit"
              for n, v, s in zip(("range", "bearing"), cz, z0)]
    details = {"filter": base.filter, "fit_fraction": fit_fraction, "split_time": split,
               "evaluations": int(opt.nfev), "max_evaluations": max_evaluations,
               "converged": bool(opt.success), "optimizer_message": str(opt.message),
               "fit_negative_log_likelihood": float(opt.fun), "log_scales": [float(v) for v in opt.x],
               "control_unit": unit}
    return Calibration("likelihood", cu, (cz[0], cz[1]), base.control_unit, lines, details)
