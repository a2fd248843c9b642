"""Noise calibration of a 2D log against its truth, and robust scales (no I/O, no filter runs).

``sigmaslam calibrate`` (docs/calibration.md) reads the log and writes the config.

**With truth** (:func:`calibrate_with_truth`: ``TRUTH`` poses, ``LANDMARK`` positions, ``OBS`` ids):

* *Held commands* (``ODOM_VW``). The two controls of a unicycle integrate to two scalars that do not
  depend on the path's shape: the path length s = ∫v dt and the heading θ = ∫ω dt. Over windows
  [a, a + T] of a fixed duration the truth's increments Δs (its displacement increments projected on
  the mid heading, summed: exact for a unicycle, no rectification of the Vicon noise) and Δθ are
  compared with the held commands' exact integrals. The mean control error of a window,
  e = (Δ_truth − Δ_commands) / T, of a command error that is white with density q (docs/formats.md)
  has variance q / T, so the density is σ = √T · σ_e, and the centre of e is the bias (truth minus
  command, in m/s and rad/s). Densities at several window lengths are reported as a whiteness check:
  a white error gives the same σ at every T; an error correlated over τ gives a σ that grows with T
  until T ≫ τ. Windows in which every command is zero (a robot standing) are left out.
* *Increments* (``ODOM_DELTA``): each increment against the truth's relative pose over the same
  interval (in the frame of the earlier pose), σ per increment.
* *Observations*: z − h(true pose at t, true landmark), bearing wrapped; σ of range and bearing.
* *Turn-rate bias* (``ODOM_VW``, :func:`turn_rate_bias`): the prior of the filter's bias state
  b_ω (ω_true = ω_cmd − b_ω): its mean is minus the centre of the window turn-rate errors (command
  minus truth), its σ the robust σ of one window's mean error, and the random-walk density σ_b from
  the Allan variance of the integrated turn-rate error, fitted as q/τ + σ_b² τ/3 (white command
  error plus a rate random walk).

Every σ is a robust scale (:func:`robust_scale`) so that outliers (misread barcodes, occlusions,
wheel slip) do not inflate it; the fraction of residuals beyond 5 σ is reported.

The filter-based parts — maximum likelihood of the innovations without truth, and the
before/after evaluation — are in :mod:`sigmaslam.pipeline.calibrate2d`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from ..datasets.log2d import Log2D
from ..errors import ParameterError
from ..geometry import wrap_angle

Array = NDArray[np.float64]

__all__ = [
    "MAD_FACTOR",
    "Calibration",
    "RobustScale",
    "allan_variance",
    "calibrate_with_truth",
    "control_residuals",
    "fit_allan",
    "mad_scale",
    "observation_residuals",
    "robust_scale",
    "trimmed_scale",
    "truth_at",
    "turn_rate_bias",
]

#: 1/Φ⁻¹(3/4): the MAD of N(0, σ²) is σ/1.4826, so 1.4826·MAD is consistent for σ
MAD_FACTOR = 1.0 / stats.norm.ppf(0.75)
#: asymptotic variance of the MAD scale at the normal: the sample median of |x| has variance
#: 1/(4 n f²) with f = 2φ(q)/σ the density of |x| at qσ, q = Φ⁻¹(3/4); σ̂ = median/q, so
#: n·Var(σ̂)/σ² = 1/(16 q² φ(q)²) = 1.3605
MAD_VARIANCE = 1.0 / (16.0 * stats.norm.ppf(0.75) ** 2 * stats.norm.pdf(stats.norm.ppf(0.75)) ** 2)
#: residuals farther than this many robust σ from the centre are counted as outliers
OUTLIER_SIGMAS = 5.0
#: default window lengths (s) of the whiteness check of held-command errors
WHITENESS_WINDOWS = (0.5, 1.0, 2.0, 5.0, 10.0)


# ----------------------------------------------------------------------------- robust scales


@dataclass
class RobustScale:
    """A robust location and scale of residuals.

    Attributes:
        center: the robust centre (the median for ``mad``, the trimmed mean for ``trimmed``).
        sigma: the robust, normal-consistent standard deviation.
        sigma_se: its asymptotic standard error at the normal (``mad``: σ√(1.3605/n); ``trimmed``:
            σ·√Var(z²|in) / (2 κ √n_in) with the truncated-normal moments of the cut-off).
        std: the plain standard deviation (for comparison: inflated by outliers).
        n: residuals used; n_outliers: those beyond 5 σ from the centre.
        method: ``mad`` or ``trimmed``.
    """

    center: float
    sigma: float
    sigma_se: float
    std: float
    n: int
    n_outliers: int
    method: str

    @property
    def outlier_fraction(self) -> float:
        return self.n_outliers / self.n if self.n else float("nan")

    def as_dict(self) -> dict:
        return {"center": self.center, "sigma": self.sigma, "sigma_se": self.sigma_se, "std": self.std,
                "n": self.n, "outlier_fraction": self.outlier_fraction, "method": self.method}


def mad_scale(x: ArrayLike) -> tuple[float, float]:
    """``(median, 1.4826 · median|x − median|)``: the median absolute deviation scaled to be
    consistent for σ at the normal (breakdown point 50 %)."""
    x = np.asarray(x, dtype=float)
    med = float(np.median(x))
    return med, float(MAD_FACTOR * np.median(np.abs(x - med)))


def _truncated_moments(c: float) -> tuple[float, float]:
    """E[z² | |z| ≤ c] and E[z⁴ | |z| ≤ c] of z ~ N(0, 1)."""
    p = 2.0 * stats.norm.cdf(c) - 1.0
    phi = stats.norm.pdf(c)
    m2 = 1.0 - 2.0 * c * phi / p
    m4 = 3.0 - 2.0 * phi * (c**3 + 3.0 * c) / p
    return m2, m4


def trimmed_scale(x: ArrayLike, cutoff: float = 3.0, iterations: int = 50) -> tuple[float, float, int]:
    """Iteratively trimmed scale: start at the MAD, keep the residuals within ``cutoff`` σ of the
    centre, re-estimate the centre (mean) and σ² = mean((x − centre)²) / κ of the kept ones, with
    κ = E[z² | |z| ≤ c] = 1 − 2cφ(c)/(2Φ(c) − 1) the truncated-normal factor that makes it
    consistent; repeat to the fixed point. Normal data have σ as a fixed point; outliers farther
    than the cut-off do not enter. Returns ``(centre, σ, n_kept)``."""
    x = np.asarray(x, dtype=float)
    center, sigma = mad_scale(x)
    if not sigma > 0.0:
        return center, sigma, int(x.size)
    kappa, _ = _truncated_moments(cutoff)
    kept = x.size
    for _ in range(iterations):
        inside = np.abs(x - center) <= cutoff * sigma
        kept = int(np.count_nonzero(inside))
        if kept < 2:
            break
        xi = x[inside]
        new_center = float(np.mean(xi))
        new_sigma = float(np.sqrt(np.sum((xi - new_center) ** 2) / (kept - 1) / kappa))
        done = abs(new_sigma - sigma) <= 1e-12 * sigma and abs(new_center - center) <= 1e-12 * sigma
        center, sigma = new_center, new_sigma
        if done:
            break
    return center, sigma, kept


def robust_scale(x: ArrayLike, method: str = "trimmed", cutoff: float = 3.0) -> RobustScale:
    """Robust centre and σ of the residuals ``x`` (NaN removed), with the outlier count beyond
    :data:`OUTLIER_SIGMAS` σ; ``method`` ``trimmed`` (:func:`trimmed_scale`) or ``mad``."""
    x = np.asarray(x, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if x.size < 3:
        raise ParameterError(f"a robust scale needs at least 3 residuals, got {x.size}")
    if method == "mad":
        center, sigma = mad_scale(x)
        se = sigma * math.sqrt(MAD_VARIANCE / x.size)
    elif method == "trimmed":
        center, sigma, kept = trimmed_scale(x, cutoff)
        m2, m4 = _truncated_moments(cutoff)
        se = sigma * math.sqrt(m4 - m2**2) / (2.0 * m2 * math.sqrt(max(kept, 1)))
    else:
        raise ParameterError(f"unknown robust scale {method!r}: choose trimmed or mad")
    n_out = int(np.count_nonzero(np.abs(x - center) > OUTLIER_SIGMAS * sigma)) if sigma > 0 else 0
    return RobustScale(center, sigma, se, float(np.std(x, ddof=1)), int(x.size), n_out, method)


# ----------------------------------------------------------------------------- truth residuals


def truth_at(log: Log2D, t: ArrayLike) -> tuple[Array, Array]:
    """The truth pose at times ``t`` (linear in x, y and the unwrapped heading) and, per time, the
    length of the truth interval it falls in (0 at a truth stamp; inf outside the truth's span)."""
    t = np.asarray(t, dtype=float)
    tt = log.truth_t
    heading = np.unwrap(log.truth_pose[:, 2])
    pose = np.column_stack([np.interp(t, tt, log.truth_pose[:, 0]), np.interp(t, tt, log.truth_pose[:, 1]),
                            np.interp(t, tt, heading)])
    i = np.clip(np.searchsorted(tt, t, side="right"), 1, max(tt.size - 1, 1))
    span = tt[i] - tt[i - 1] if tt.size > 1 else np.zeros_like(t)
    exact = np.isin(t, tt)
    gap = np.where(exact, 0.0, span)
    gap = np.where((t < tt[0]) | (t > tt[-1]), np.inf, gap)
    return pose, gap


def _held_integrals(log: Log2D, t: Array) -> Array:
    """∫ u dt of the held commands from the first command to each of ``t`` (exact: piecewise
    constant); before the first command the vehicle stands."""
    to, u = log.odometry_t, log.odometry_u
    cum = np.vstack([np.zeros((1, u.shape[1])), np.cumsum(u[:-1] * np.diff(to)[:, None], axis=0)])
    i = np.searchsorted(to, t, side="right") - 1
    ok = i >= 0
    ic = np.clip(i, 0, None)
    out = cum[ic] + u[ic] * (t - to[ic])[:, None]
    return np.where(ok[:, None], out, 0.0)


def _truth_path_length(log: Log2D) -> Array:
    """Cumulative signed path length at the truth stamps: Σ Δp · [cos φ_mid, sin φ_mid] (exact for a
    unicycle integrated at its mid heading; the position noise enters linearly, not rectified)."""
    p = log.truth_pose
    heading = np.unwrap(p[:, 2])
    mid = 0.5 * (heading[1:] + heading[:-1])
    ds = np.diff(p[:, 0]) * np.cos(mid) + np.diff(p[:, 1]) * np.sin(mid)
    return np.concatenate([[0.0], np.cumsum(ds)])


def _bad_truth_windows(log: Log2D, a: Array, b: Array, max_gap: float) -> NDArray[np.bool_]:
    """Windows [a, b] outside the truth's span or overlapping an interval between truth stamps
    longer than ``max_gap`` (a Vicon dropout)."""
    tt = log.truth_t
    bad = (a < tt[0]) | (b > tt[-1])
    gaps = np.flatnonzero(np.diff(tt) > max_gap)
    if gaps.size:
        g0, g1 = tt[gaps], tt[gaps + 1]
        # number of gaps with g0 < b minus those with g1 <= a: the gaps overlapping [a, b]
        overlapping = np.searchsorted(g0, b, side="left") - np.searchsorted(g1, a, side="right")
        bad |= overlapping > 0
    return bad


def control_residuals(log: Log2D, window: float, max_gap: float = 0.25) -> tuple[Array, dict]:
    """Residuals of the odometry against the truth.

    ``ODOM_VW``: per window of ``window`` s the mean control error ``(Δ_truth − Δ_commands)/T`` of
    the path length (m/s) and heading (rad/s), shape ``(W, 2)``. ``ODOM_DELTA``: per increment the
    truth's relative pose minus the increment ``[dx, dy, dθ]``, shape ``(K − 1, 3)``. Returns the
    residuals and counts of what was left out.
    """
    if not log.has_truth or log.truth_t.size < 2:
        raise ParameterError(f"{log.source}: calibration against the truth needs TRUTH records")
    if log.odometry_t.size < 2:
        raise ParameterError(f"{log.source}: calibration of the control noise needs odometry records")
    kind = log.odometry_kind
    if kind == "delta":
        t = log.odometry_t
        poses, gap = truth_at(log, t)
        d = poses[1:, :2] - poses[:-1, :2]
        c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
        rel = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1],
                               wrap_angle(poses[1:, 2] - poses[:-1, 2])])
        res = rel - log.odometry_u[1:]
        res[:, 2] = wrap_angle(res[:, 2])
        bad = _bad_truth_windows(log, t[:-1], t[1:], max_gap)
        return res[~bad], {"increments": int(res.shape[0]), "left_out_truth": int(bad.sum())}
    if kind != "vw":
        raise ParameterError(f"{log.source}: calibration against the truth supports ODOM_VW and ODOM_DELTA "
                             f"logs, not {kind!r} odometry; use --method likelihood")
    if not window > 0:
        raise ParameterError(f"the calibration window must be > 0 s, got {window}")
    start = max(float(log.odometry_t[0]), float(log.truth_t[0]))
    n = math.floor((float(log.truth_t[-1]) - start) / window + 1e-9)
    if n < 1:
        return np.zeros((0, 2)), {"windows": 0, "left_out_truth": 0, "left_out_standing": 0}
    a = start + window * np.arange(n)
    b = a + window
    odo = _held_integrals(log, np.concatenate([a, b]))
    d_odo = odo[n:] - odo[:n]
    s_truth = _truth_path_length(log)
    heading = np.unwrap(log.truth_pose[:, 2])
    ends = np.concatenate([a, b])
    s_at = np.interp(ends, log.truth_t, s_truth)
    h_at = np.interp(ends, log.truth_t, heading)
    d_truth = np.column_stack([s_at[n:] - s_at[:n], h_at[n:] - h_at[:n]])
    res = (d_truth - d_odo) / window
    # standing windows: every command held in [a, b) is zero
    moving = np.any(log.odometry_u != 0.0, axis=1)
    prefix = np.concatenate([[0], np.cumsum(moving)])
    ia = np.clip(np.searchsorted(log.odometry_t, a, side="right") - 1, 0, None)
    ib = np.searchsorted(log.odometry_t, b, side="left")
    standing = (prefix[np.maximum(ib, ia + 1)] - prefix[ia]) == 0
    bad = _bad_truth_windows(log, a, b, max_gap)
    keep = ~bad & ~standing
    return res[keep], {"windows": int(n), "left_out_truth": int(bad.sum()),
                       "left_out_standing": int((standing & ~bad).sum())}


def observation_residuals(log: Log2D, max_gap: float = 0.25) -> tuple[Array, dict]:
    """``z − h(true pose, true landmark)`` per ``OBS`` with a known landmark (bearing wrapped),
    shape ``(N, 2)``, and counts of what was left out (no landmark truth, truth gap)."""
    if not log.has_truth:
        raise ParameterError(f"{log.source}: calibration against the truth needs TRUTH records")
    if not log.landmarks:
        raise ParameterError(f"{log.source}: calibration of the observation noise needs LANDMARK records")
    ids = log.observation_id
    known = np.array([i is not None and i in log.landmarks for i in ids], dtype=bool)
    if not known.any():
        raise ParameterError(f"{log.source}: no OBS record names a LANDMARK id; the observation noise "
                             "cannot be calibrated against the truth")
    t = log.observation_t[known]
    pose, gap = truth_at(log, t)
    lm = np.stack([log.landmarks[i] for i, k in zip(ids, known) if k])
    d = lm - pose[:, :2]
    bearing = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[:, 2])
    pred = np.column_stack([np.hypot(d[:, 0], d[:, 1]), bearing])
    res = log.observation_z[known] - pred
    res[:, 1] = wrap_angle(res[:, 1])
    ok = gap <= max_gap
    return res[ok], {"observations": len(ids), "left_out_no_landmark": int((~known).sum()),
                     "left_out_truth": int((~ok).sum())}


# ----------------------------------------------------------------------------- odometry bias

#: the Allan variance of the turn-rate error is evaluated on this grid (s) of the integrated error
ALLAN_GRID = 0.1
#: the cluster times τ (s) of the Allan fit start at the calibration window (below it the command
#: error is not white: docs/calibration.md) and end where the log holds at least this many
#: non-overlapping τ-long intervals
ALLAN_MIN_INTERVALS = 9


def allan_variance(log: Log2D, taus: ArrayLike, component: int = 1, grid: float = ALLAN_GRID) -> Array:
    """Overlapping Allan variance of the held-command rate error (truth − command), per τ of ``taus``.

    With ``E(t)`` the integrated error (``component`` 1: the truth's unwrapped heading minus ∫ω_cmd;
    0: the truth's path length minus ∫v_cmd) sampled every ``grid`` s over the truth's span,
    ``AVAR(τ) = ⟨(E(t + 2τ) − 2E(t + τ) + E(t))²⟩ / (2τ²)``. A constant bias cancels; white rate noise
    of density q gives q/τ, a rate random walk of density K gives K²τ/3.
    """
    t0 = max(float(log.odometry_t[0]), float(log.truth_t[0]))
    g = np.arange(t0, float(log.truth_t[-1]), grid)
    if component == 1:
        truth = np.interp(g, log.truth_t, np.unwrap(log.truth_pose[:, 2]))
    else:
        truth = np.interp(g, log.truth_t, _truth_path_length(log))
    E = truth - _held_integrals(log, g)[:, component]
    out = []
    for tau in np.asarray(taus, dtype=float):
        m = round(float(tau) / grid)
        if m < 1 or 2 * m >= E.size:
            raise ParameterError(f"{log.source}: the Allan variance at τ = {tau:g} s needs a log longer than "
                                 f"{2 * tau:g} s of truth")
        d = E[2 * m:] - 2.0 * E[m:-m] + E[:-2 * m]
        out.append(float(np.mean(d * d)) / (2.0 * (m * grid) ** 2))
    return np.asarray(out)


def fit_allan(taus: ArrayLike, avar: ArrayLike) -> tuple[float, float]:
    """``(q, K)`` of ``AVAR(τ) = q/τ + K²τ/3`` by non-negative least squares on the relative errors
    (each AVAR(τ) weighted by 1/AVAR(τ)): q the white-noise density², K the random-walk density."""
    from scipy.optimize import nnls

    taus = np.asarray(taus, dtype=float)
    avar = np.asarray(avar, dtype=float)
    A = np.column_stack([1.0 / taus, taus / 3.0]) / avar[:, None]
    (q, k2), _ = nnls(A, np.ones_like(avar))
    return float(q), float(math.sqrt(k2))


def turn_rate_bias(log: Log2D, window: float, method: str = "trimmed", max_gap: float = 0.25) -> dict:
    """The calibrated prior and random walk of the turn-rate bias state b_ω (module docstring).

    Returns ``mean`` (rad/s, command − truth: ω_true = ω_cmd − b_ω), ``mean_se`` (its standard error,
    σ_e/√n of the ``n`` windows), ``sigma`` (the robust σ_e of one ``window``'s mean turn-rate error),
    ``density`` (σ_b, rad/s per √s, from :func:`fit_allan`), ``white_density`` (√q) and the Allan table.
    """
    res, _ = control_residuals(log, window, max_gap)
    if res.shape[0] < 10:
        raise ParameterError(f"{log.source}: only {res.shape[0]} usable windows for the turn-rate bias")
    sc = robust_scale(res[:, 1], method)
    span = float(log.truth_t[-1]) - max(float(log.odometry_t[0]), float(log.truth_t[0]))
    top = span / ALLAN_MIN_INTERVALS
    taus = [t for t in (window, 2 * window, 5 * window, 10 * window, 20 * window, 50 * window) if t <= top]
    if len(taus) < 2:
        need = ALLAN_MIN_INTERVALS * 2 * window
        raise ParameterError(f"{log.source}: the log is too short for the Allan fit of the turn-rate bias "
                             f"(needs {need:g} s of truth at a {window:g} s window)")
    avar = allan_variance(log, taus)
    q, k = fit_allan(taus, avar)
    return {"mean": -sc.center, "mean_se": sc.sigma / math.sqrt(sc.n), "sigma": sc.sigma, "density": k,
            "white_density": math.sqrt(q), "window_s": window,
            "allan": {f"{t:g}": float(math.sqrt(a)) for t, a in zip(taus, avar)}}


# ----------------------------------------------------------------------------- results


@dataclass
class Calibration:
    """A calibration result.

    Attributes:
        method: ``truth`` or ``likelihood``.
        control: control σ (density per √s for held commands, per increment for ODOM_DELTA).
        observation: range, bearing σ.
        control_unit: ``density`` or ``step`` (how ``control`` is meant, for the config).
        explanation: per estimated value, one line saying how it was obtained.
        details: JSON-ready diagnostics (robust scales, biases, whiteness check, optimizer).
        before, after: :func:`evaluate_noise` of the starting and the calibrated σ (or None).
    """

    method: str
    control: tuple[float, ...]
    observation: tuple[float, float]
    control_unit: str = "density"
    explanation: list[str] = field(default_factory=list)
    details: dict = field(default_factory=dict)
    before: dict | None = None
    after: dict | None = None


CONTROL_NAMES = {"vw": ("v", "w"), "steer": ("V", "gamma"), "delta": ("dx", "dy", "dtheta")}
CONTROL_UNITS_TEXT = {"vw": ("m/s·√s", "rad/s·√s"), "steer": ("m/s·√s", "rad·√s"),
                      "delta": ("m", "m", "rad")}


def calibrate_with_truth(log: Log2D, window: float = 1.0, method: str = "trimmed", max_gap: float = 0.25,
                         whiteness_windows: tuple[float, ...] = WHITENESS_WINDOWS) -> Calibration:
    """Control and observation σ from residuals against the log's truth (module docstring)."""
    kind = log.odometry_kind or "vw"
    res_u, counts_u = control_residuals(log, window, max_gap)
    if res_u.shape[0] < 10:
        raise ParameterError(f"{log.source}: only {res_u.shape[0]} usable odometry residuals against the "
                             "truth (at least 10 needed); use a shorter --window or a longer log")
    res_z, counts_z = observation_residuals(log, max_gap)
    if res_z.shape[0] < 10:
        raise ParameterError(f"{log.source}: only {res_z.shape[0]} observations with a true pose and "
                             "landmark (at least 10 needed)")
    names = CONTROL_NAMES[kind]
    units = CONTROL_UNITS_TEXT[kind]
    scales_u = [robust_scale(res_u[:, j], method) for j in range(res_u.shape[1])]
    scales_z = [robust_scale(res_z[:, j], method) for j in range(2)]
    held = kind != "delta"
    factor = math.sqrt(window) if held else 1.0
    control = tuple(float(s.sigma * factor) for s in scales_u)
    observation = (float(scales_z[0].sigma), float(scales_z[1].sigma))
    details: dict = {"window_s": window if held else None, "robust_method": method,
                     "max_truth_gap_s": max_gap, "control_counts": counts_u, "observation_counts": counts_z,
                     "control": {}, "observation": {}}
    lines = []
    for j, (name, s) in enumerate(zip(names, scales_u)):
        d = s.as_dict()
        if held:
            d.update(density=control[j], density_se=s.sigma_se * factor, bias=s.center)
            lines.append(f"control {name} = {control[j]:.4g} {units[j]}: √T·σ of the mean {name} error over "
                         f"{s.n} windows of T = {window:g} s against the truth ({method} σ, "
                         f"{100 * s.outlier_fraction:.1f}% beyond 5σ; bias {s.center:+.3g}, truth − command)")
        else:
            d.update(bias=s.center)
            lines.append(f"control {name} = {control[j]:.4g} {units[j]}: {method} σ of {s.n} increments "
                         f"against the truth's relative poses ({100 * s.outlier_fraction:.1f}% beyond 5σ; "
                         f"bias {s.center:+.3g})")
        details["control"][name] = d
    for name, unit, s in zip(("range", "bearing"), ("m", "rad"), scales_z):
        details["observation"][name] = {**s.as_dict(), "bias": s.center}
        lines.append(f"observation {name} = {s.sigma:.4g} {unit}: {method} σ of {s.n} residuals "
                     f"z − h(true pose, true landmark) ({100 * s.outlier_fraction:.1f}% beyond 5σ, "
                     f"plain std {s.std:.3g}; bias {s.center:+.3g})")
    if held:
        check = {}
        for w in whiteness_windows:
            r, _ = control_residuals(log, w, max_gap)
            if r.shape[0] >= 10:
                check[f"{w:g}"] = [float(robust_scale(r[:, j], method).sigma * math.sqrt(w))
                                   for j in range(r.shape[1])]
        details["whiteness_density_by_window"] = check
    b = None
    if kind == "vw":
        try:
            b = turn_rate_bias(log, window, method, max_gap)
        except ParameterError as exc:  # a short log: no bias prior, the noise still calibrates
            lines.append(f"turn-rate bias: not calibrated ({exc})")
    if b is not None:
        details["turn_rate_bias"] = b
        lines.append(f"turn-rate bias prior b_ω ~ N({b['mean']:+.3g}, {b['sigma']:.3g}²) rad/s "
                     f"(command − truth: minus the centre of the mean w errors, ±{b['mean_se']:.2g}; "
                     f"σ of one {window:g} s window), "
                     f"random walk σ_b = {b['density']:.3g} rad/s·√s⁻¹ (Allan fit q/τ + σ_b²τ/3 over "
                     f"τ = {', '.join(b['allan'])} s; white part {b['white_density']:.3g} rad/s·√s)")
    return Calibration("truth", control, observation, "density", lines, details)
