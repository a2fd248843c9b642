"""2D point-landmark SLAM on a recorded log: :func:`run_slam2d` replays it through the SLAM step.

The log (``sigmaslam.datasets.log2d``) is replayed in time order. At every time stamp t of the
log (an odometry, observation or truth record)::

    controls = the increments at t, or the held command since the last stamp
    outcome = slam_step(state, controls, Measurements(OBS at t))
        # predict (eqs 22-23) → known ids, NN or JCBB → update (eqs 24-25) → augment (eq 26, eq 29)
    record (t, x̂_v, P_vv) and the stamp's association decisions

Held commands (``ODOM_VW``, ``ODOM_STEER``) are integrated in equal steps of at most ``max_dt``
seconds. Their control noise is a **density** (σ from ``NOISE control`` in control units per √s,
e.g. m/s·√s for a speed): the command's error is white in time, so a step of length Δt gets
Q = diag(σ²)/Δt and the displacement variance of an interval, σ² · T, does not depend on how the
interval is cut (derivation: :func:`sigmaslam.slam.models2d.held_command_covariance`); the filter
is the same for any ``max_dt`` up to the discretization of the motion model. ``control_unit =
"step"`` restores the older reading, Q = diag(σ²) per integration step whatever its length. An
``ODOM_DELTA`` increment is one prediction with Q = diag(σ²_dx, σ²_dy, σ²_dθ).

The filter starts at the first ``TRUTH`` pose (or the origin without truth), with covariance
diag(σ²) from ``NOISE initial`` (default σ = 0.01 m, 0.01 m, 0.005 rad).

**Odometry bias states** (``turn_rate_bias``, ``ODOM_VW`` logs only; off by default): the vehicle is
``[x, y, φ, b_ω]`` (with ``speed_scale`` also ``s_v``) and the held command moves it by
:class:`~sigmaslam.slam.models2d.BiasedUnicycle` (ω_true = ω_cmd − b_ω, v_true = (1 + s_v) v_cmd),
each bias a random walk of density σ_b (per √s), prior N(mean, σ²) from the settings
(docs/calibration.md, "Odometry bias"). The result's ``poses`` and ``covariances`` stay the pose
``[x, y, φ]``; the bias estimates are in ``bias`` and ``bias_sigma``.

:func:`run_slam2d` does no I/O; :mod:`.slam2d_metrics` evaluates a result against the log's truth,
:mod:`.slam2d_outputs` writes a result folder and :mod:`.slam2d_figures` draws its figures.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..datasets.log2d import Log2D
from ..errors import ParameterError
from ..eval.consistency import nis_consistency
from ..filter import CovarianceHealth, RobustLoss
from ..gaussian import make_rule
from ..slam import models2d
from ..slam.association import ASSOCIATIONS, make_associator
from ..slam.engine import MODES, SlamEngine
from ..slam.observations import Control, LandmarkKeys, Measurements
from ..slam.state import SlamState
from ..slam.step import SlamStep

Array = NDArray[np.float64]

__all__ = [
    "ASSOCIATIONS",
    "Slam2DResult",
    "Slam2DSettings",
    "resolve_settings",
    "run_slam2d",
]

DEFAULT_INITIAL_SIGMA = (0.01, 0.01, 0.005)
#: prior σ of the turn-rate bias b_ω (rad/s) when nothing is calibrated: 0.01 rad/s ≈ 0.57 °/s, a
#: loose bound for wheel-odometry turn-rate errors (a calibrated value: ``sigmaslam calibrate``)
DEFAULT_TURN_RATE_BIAS_SIGMA = 0.01
#: random-walk density σ_b of b_ω (rad/s per √s) when nothing is calibrated
DEFAULT_TURN_RATE_BIAS_DENSITY = 1e-4
#: prior σ of the speed scale error s_v (relative) and its random-walk density (per √s)
DEFAULT_SPEED_SCALE_SIGMA = 0.05
DEFAULT_SPEED_SCALE_DENSITY = 1e-4


@dataclass
class Slam2DSettings:
    """Settings of a log run; ``None`` noise values are taken from the log's NOISE records.

    Attributes:
        filter: ``ekf``, ``ukf``, ``ckf`` or ``rspkf``.
        association: ``known`` (the OBS ids), ``nn`` or ``jcbb``; ``None`` = known when every OBS has
            an id, else nn.
        mode: the engine's ``partial`` or ``full`` mode.
        control_noise, observation_noise, initial_noise: standard deviations (SI units, radians);
            for held commands the control σ is a density (per √s) unless ``control_unit = "step"``.
        control_unit: ``density`` (Q = diag(σ²)/Δt per integration step of Δt) or ``step``
            (Q = diag(σ²) per integration step); no effect on ``ODOM_DELTA`` increments.
        wheelbase: L of the bicycle model (``ODOM_STEER`` logs), metres.
        max_dt: longest integration step for held commands, seconds.
        p_match, p_new: association gate probabilities (nn / jcbb).
        seed: seed of the random generator of the stochastic rule.
        n_max: maximum iterations of the stochastic rule (rspkf only; ``None`` = the rule's default).
        known_gate: with known association, the χ² gate probability a keyed match must pass to be
            fused (an outlier is discarded and logged); ``None`` trusts the ids.
        joint_check: probability of the per-time-stamp joint NIS check that removes the match(es)
            whose removal restores consistency (leave-one-out); ``None`` = off.
        robust_loss: ``huber`` or ``student_t``: an M-estimation update (each observation one
            block, :class:`~sigmaslam.filter.RobustLoss` with its defaults); ``None``: Gaussian.
        turn_rate_bias: estimate a turn-rate bias b_ω in the vehicle state (``ODOM_VW`` only;
            ω_true = ω_cmd − b_ω, rad/s); its prior mean and σ and its random-walk density σ_b
            (rad/s per √s) are ``turn_rate_bias_mean``, ``turn_rate_bias_sigma``,
            ``turn_rate_bias_density``.
        speed_scale: also estimate a speed scale error s_v (v_true = (1 + s_v) v_cmd; needs
            ``turn_rate_bias``), prior ``speed_scale_mean``, ``speed_scale_sigma``, density
            ``speed_scale_density`` (per √s).
    """

    filter: str = "rspkf"
    association: str | None = None
    mode: str = "partial"
    control_noise: tuple[float, ...] | None = None
    observation_noise: tuple[float, float] | None = None
    initial_noise: tuple[float, float, float] | None = None
    wheelbase: float = 4.0
    max_dt: float = 0.1
    p_match: float = 0.99
    p_new: float = 0.99999
    seed: int = 0
    n_max: int | None = None
    known_gate: float | None = None
    joint_check: float | None = None
    robust_loss: str | None = None
    control_unit: str = "density"
    turn_rate_bias: bool = False
    turn_rate_bias_mean: float = 0.0
    turn_rate_bias_sigma: float = DEFAULT_TURN_RATE_BIAS_SIGMA
    turn_rate_bias_density: float = DEFAULT_TURN_RATE_BIAS_DENSITY
    speed_scale: bool = False
    speed_scale_mean: float = 0.0
    speed_scale_sigma: float = DEFAULT_SPEED_SCALE_SIGMA
    speed_scale_density: float = DEFAULT_SPEED_SCALE_DENSITY

    @property
    def bias_size(self) -> int:
        """Bias states in the vehicle: 0, 1 (b_ω) or 2 (b_ω, s_v)."""
        return (1 + int(self.speed_scale)) if self.turn_rate_bias else 0

    def bias_prior(self) -> tuple[Array, Array, Array]:
        """Mean, σ and random-walk density of the bias states (empty without them)."""
        names = ("turn_rate_bias", "speed_scale")[: self.bias_size]
        return tuple(np.array([float(getattr(self, f"{n}_{k}")) for n in names])
                     for k in ("mean", "sigma", "density"))  # type: ignore[return-value]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Slam2DResult:
    """The estimate along a log.

    Attributes:
        times: ``(K,)`` the log's distinct time stamps.
        poses: ``(K, 3)`` vehicle estimates ``[x, y, φ]`` after processing each time stamp.
        covariances: ``(K, 3, 3)`` their covariances P_vv.
        landmark_ids: ids of the map's landmarks (the log's ids with known association, else
            ``"L0"``, ``"L1"``, ... in order of creation).
        landmarks: ``(L, 2)`` landmark estimates; ``landmark_covariances`` ``(L, 2, 2)``.
        associations: one entry per time stamp with observations (matched, new, discarded).
        settings: the settings used, with noise values resolved.
        runtime: filter time in seconds (excluding reading and writing), and ``n_observations``.
        consistency: the NIS divergence check per time stamp with updates
            (:func:`sigmaslam.eval.consistency.nis_consistency`; NIS and dof summed over the
            stamp's updates).
        covariance_health: the covariance repairs the filter needed (checks, repairs, by operation).
        log_likelihood: ``(K,)`` the Gaussian log-likelihood of each time stamp's innovations
            (summed over its updates, :class:`~sigmaslam.filter.UpdateRecord`; NaN without update).
        bias, bias_sigma: ``(K, n_b)`` the odometry bias estimates ``[b_ω(, s_v)]`` and their σ
            after each time stamp (``n_b = 0`` without bias states).
    """

    times: Array
    poses: Array
    covariances: Array
    landmark_ids: list[str]
    landmarks: Array
    landmark_covariances: Array
    associations: list[dict] = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    runtime: float = 0.0
    n_observations: int = 0
    consistency: dict = field(default_factory=dict)
    covariance_health: dict = field(default_factory=dict)
    log_likelihood: Array = field(default_factory=lambda: np.zeros(0))
    bias: Array = field(default_factory=lambda: np.zeros((0, 0)))
    bias_sigma: Array = field(default_factory=lambda: np.zeros((0, 0)))


def _motion_factory(kind: str, wheelbase: float, bias_size: int = 0) -> Callable[[float], object]:
    """The vehicle model of the log's odometry for an integration step of ``dt`` seconds."""
    if kind == "vw" and bias_size:
        scale = bias_size == 2
        return lambda dt, moving=True: models2d.BiasedUnicycle(dt=dt, speed_scale=scale, moving=moving)
    if kind == "vw":
        return lambda dt: models2d.Unicycle(dt=dt)
    if kind == "steer":
        return lambda dt: models2d.Bicycle(wheelbase=wheelbase, dt=dt)
    return lambda dt: models2d.RelativeOdometry()


def resolve_settings(log: Log2D, settings: Slam2DSettings) -> Slam2DSettings:
    """Settings with the association and noise values filled in from the log (CLI values win)."""
    nu = 3 if log.odometry_kind == "delta" else 2
    s = Slam2DSettings(**settings.to_dict())
    if s.association is None:
        s.association = "known" if log.all_ids_known else "nn"
    if s.association not in ASSOCIATIONS:
        raise ParameterError(f"unknown association {s.association!r}: choose {', '.join(ASSOCIATIONS)}")
    if s.association == "known" and not log.all_ids_known and log.observation_id:
        raise ParameterError(f"{log.source}: known association needs an id on every OBS record; "
                             "use --association nn or jcbb")
    if s.control_unit not in models2d.CONTROL_UNITS:
        raise ParameterError(f"control unit must be one of {', '.join(models2d.CONTROL_UNITS)}, "
                             f"got {s.control_unit!r}")
    if s.mode not in MODES:
        raise ParameterError(f"mode must be partial or full, got {s.mode!r}")
    if s.control_noise is None:
        s.control_noise = log.noise.get("control")
    if s.control_noise is None:
        raise ParameterError(f"{log.source}: no control noise: add 'NOISE control ...' to the log "
                             "or pass --control-noise")
    if s.observation_noise is None:
        s.observation_noise = log.noise.get("observation")
    if s.observation_noise is None:
        raise ParameterError(f"{log.source}: no observation noise: add 'NOISE observation ...' to the "
                             "log or pass --observation-noise")
    if s.initial_noise is None:
        s.initial_noise = log.noise.get("initial", DEFAULT_INITIAL_SIGMA)
    s.control_noise = tuple(float(v) for v in s.control_noise)
    s.observation_noise = tuple(float(v) for v in s.observation_noise)
    s.initial_noise = tuple(float(v) for v in s.initial_noise)
    if len(s.control_noise) != nu:
        raise ParameterError(f"control noise needs {nu} values for {log.odometry_kind} odometry, "
                             f"got {len(s.control_noise)}")
    if len(s.observation_noise) != 2 or len(s.initial_noise) != 3:
        raise ParameterError("observation noise needs 2 values (range, bearing), initial noise 3 (x, y, θ)")
    checks = (("control", s.control_noise, False), ("observation", s.observation_noise, True),
              ("initial", s.initial_noise, False))
    for name, vals, positive in checks:
        if not all(math.isfinite(v) and (v > 0.0 if positive else v >= 0.0) for v in vals):
            bound = "> 0" if positive else ">= 0"
            raise ParameterError(f"{name} noise standard deviations must be finite and {bound}, got {vals}")
    if not s.max_dt > 0.0 or not s.wheelbase > 0.0:
        raise ParameterError("max_dt and wheelbase must be > 0")
    if s.speed_scale and not s.turn_rate_bias:
        raise ParameterError("speed_scale needs turn_rate_bias (the bias states are [b_ω, s_v])")
    if s.turn_rate_bias and (log.odometry_kind or "vw") != "vw":
        raise ParameterError(f"{log.source}: odometry bias states need held ODOM_VW commands, not "
                             f"{log.odometry_kind} odometry")
    for n in ("turn_rate_bias", "speed_scale"):
        mean, sigma, density = (getattr(s, f"{n}_{k}") for k in ("mean", "sigma", "density"))
        if not (math.isfinite(mean) and math.isfinite(sigma) and sigma >= 0 and math.isfinite(density)
                and density >= 0):
            raise ParameterError(f"{n}: the prior mean must be finite and the prior σ and the density "
                                 f"finite and >= 0, got {mean}, {sigma}, {density}")
    return s


def controls_per_stamp(log: Log2D, times: Array, max_dt: float, delta_control: Callable[[Array], Control],
                       held_control: Callable[[Array, float], Control]) -> Iterator[list[Control]]:
    """Per time stamp ``t`` of ``times``, the controls that bring the vehicle to ``t``: the log's
    ``ODOM_DELTA`` increments at ``t`` (``delta_control(u)``), or the command held since the previous
    stamp cut into equal integration steps of at most ``max_dt`` (``held_control(u, Δt)`` each)."""
    kind = log.odometry_kind or "vw"
    odo_start = np.searchsorted(log.odometry_t, times, side="left")
    odo_stop = np.searchsorted(log.odometry_t, times, side="right")
    command: Array | None = None
    t_prev = float(times[0])
    for k, t in enumerate(times):
        t = float(t)
        controls: list[Control] = []
        if kind == "delta":
            controls = [delta_control(log.odometry_u[i]) for i in range(odo_start[k], odo_stop[k])]
        elif command is not None and t > t_prev:
            n_sub = models2d.held_command_steps(t - t_prev, max_dt)
            controls = [held_control(command, (t - t_prev) / n_sub)] * n_sub
        if kind != "delta" and odo_stop[k] > odo_start[k]:
            command = log.odometry_u[odo_stop[k] - 1]  # the command held from t on
        t_prev = t
        yield controls


def _initial_pose(log: Log2D) -> Array:
    return log.truth_pose[0].copy() if log.has_truth else np.zeros(3)


def run_slam2d(log: Log2D, settings: Slam2DSettings | None = None,
               progress: Callable[[int, int], None] | None = None,
               observer: Callable[[int, float, SlamState], None] | None = None) -> Slam2DResult:
    """Replay ``log`` through the SLAM step (see the module docstring); no file I/O.

    ``progress(done, total)`` is called after each time stamp when given, and
    ``observer(k, t, state)`` (e.g. the rerun logger, :mod:`.rerun_slam2d`) after the k-th time
    stamp ``t`` with the filter's state; it must only read the state.
    """
    s = resolve_settings(log, settings or Slam2DSettings())
    rng = np.random.default_rng(s.seed)
    rule_params = {"n_max": s.n_max} if (s.n_max is not None and s.filter.lower() in ("rspkf", "sif")) else {}
    rule = make_rule(s.filter, rng=rng, **rule_params)
    observation = models2d.RangeBearing()
    kind = log.odometry_kind or "vw"
    nb = s.bias_size
    b_mean, b_sigma, b_density = s.bias_prior()
    make_motion = _motion_factory(kind, s.wheelbase, nb)
    motions: dict[tuple[float, bool], object] = {}
    held_Q: dict[float, Array] = {}

    def motion_for(dt: float, moving: bool = True):
        key = round(dt, 9)
        if (key, moving) not in motions:
            motions[key, moving] = make_motion(key, moving) if nb else make_motion(key)
        return motions[key, moving]

    def held_control(u: Array, dt: float) -> Control:
        """One integration step of ``dt`` s of the held command ``u`` (Q of the step's length)."""
        key = round(dt, 9)
        if key not in held_Q:
            if nb:
                held_Q[key] = motion_for(key).control_covariance(s.control_noise, b_density, s.control_unit)
            else:
                held_Q[key] = models2d.held_command_covariance(s.control_noise, key, s.control_unit)
        if nb:  # the bias acts while the robot moves (a zero command stands, whatever the bias)
            moving = bool(np.any(u != 0.0))
            return Control(np.concatenate([u, np.zeros(nb)]), held_Q[key], motion_for(key, moving))
        return Control(u, held_Q[key], motion_for(key))

    health = CovarianceHealth()
    robust = None if s.robust_loss is None else RobustLoss(s.robust_loss)
    engine = SlamEngine(rule, motion_for(s.max_dt), observation, models2d.RangeBearingInverse(), mode=s.mode,
                        health=health, robust=robust)
    keys = LandmarkKeys()
    associator = make_associator(s.association, keys, observation.residual, s.p_match, s.p_new,
                                 known_gate=s.known_gate, joint_check=s.joint_check)
    step = SlamStep(engine, associator, keys)
    known_ids = s.association == "known"
    Q = np.diag(np.square(s.control_noise))
    R = np.diag(np.square(s.observation_noise))
    times = np.unique(np.concatenate([log.odometry_t, log.observation_t, log.truth_t]))
    if times.size == 0:
        raise ParameterError(f"{log.source}: the log has no time-stamped records")
    if times.size > 1 and log.odometry_kind != "delta":
        models2d.held_command_steps(float(np.max(np.diff(times))), s.max_dt)  # refuse a tiny max_dt up front
    state = SlamState.initial(np.concatenate([_initial_pose(log), b_mean]),
                              np.diag(np.square(np.concatenate([s.initial_noise, b_sigma]))))
    obs_start = np.searchsorted(log.observation_t, times, side="left")
    obs_stop = np.searchsorted(log.observation_t, times, side="right")
    poses = np.empty((times.size, 3))
    covs = np.empty((times.size, 3, 3))
    bias = np.empty((times.size, nb))
    bias_var = np.empty((times.size, nb))
    decisions: list[dict] = []
    nis = np.full(times.size, np.nan)
    nis_dof = np.zeros(times.size, dtype=int)
    loglik = np.full(times.size, np.nan)
    motion = controls_per_stamp(log, times, s.max_dt, lambda u: Control(u, Q, motion_for(0.0)), held_control)
    started = time.perf_counter()
    for k, (t, controls) in enumerate(zip(times, motion)):  # controls: the motion up to t (eqs 22-23)
        t = float(t)
        # -- the observations at t: association, update (eqs 24-25), augmentation (eq 26)
        i0, i1 = obs_start[k], obs_stop[k]
        meas = None
        if i1 > i0:
            meas = Measurements(log.observation_z[i0:i1], R,
                                keys=list(log.observation_id[i0:i1]) if known_ids else None, stamp=t)
        outcome = step(state, controls, meas)
        if meas is not None:
            nis[k], nis_dof[k] = outcome.nis, outcome.nis_dof
            if outcome.records:
                loglik[k] = float(sum(float(r.log_likelihood) for r in outcome.records))
            a = outcome.association
            decisions.append({"t": t, "observations": int(i1 - i0), "matched": len(a.matches),
                              "new": len(a.new), "discarded": len(a.discarded),
                              "decisions": [d.to_dict() for d in a.decisions]})
        poses[k] = state.x[:3]
        covs[k] = state.P[:3, :3]
        if nb:
            bias[k] = state.x[3 : 3 + nb]
            bias_var[k] = np.diagonal(state.P)[3 : 3 + nb]
        if observer is not None:
            observer(k, t, state)
        if progress is not None:
            progress(k + 1, times.size)
    runtime = time.perf_counter() - started
    lids = list(state.landmark_ids)
    x = np.asarray(state.x, dtype=float)
    P = np.asarray(state.P, dtype=float)
    lm = np.empty((len(lids), 2))
    lm_cov = np.empty((len(lids), 2, 2))
    for j, lid in enumerate(lids):
        sl = state.landmark_slice(lid)
        lm[j] = x[sl]
        lm_cov[j] = P[sl, sl]
    names = [str(keys.key_of(lid)) if known_ids else f"L{lid}" for lid in lids]
    return Slam2DResult(
        times=times, poses=poses, covariances=covs, landmark_ids=names, landmarks=lm,
        landmark_covariances=lm_cov, associations=decisions, settings=s.to_dict(), runtime=runtime,
        n_observations=int(log.observation_t.size),
        consistency=nis_consistency(nis, nis_dof).as_dict(steps=times), covariance_health=health.as_dict(),
        log_likelihood=loglik, bias=bias, bias_sigma=np.sqrt(np.maximum(bias_var, 0.0)),
    )
