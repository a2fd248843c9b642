"""Planar SLAM per scan (paper §4.2): the plane front end of the SLAM step.

:meth:`PlanarSlam.step` turns one scan into the inputs of :class:`~sigmaslam.slam.step.SlamStep`
and its outcome into a :class:`StepRecord`::

    z, R = plane_measurements(planes, noise)                  # eq 31 measurement and its noise
    outcome = slam_step(state, [Control(u, Q)], Measurements(z, R, planes, scan))
        # predict (SE(3) or eq 30) → candidates in range → χ² gate + extent test + Hungarian
        # → update (eqs 24-25, ‖n‖ = 1 restored) → augment (eq 26 with eq 32) → extents (eq 33);
        # an odometry slip redoes the localization with a wider Q (SlipRecovery)
    constraints(outcome)                                      # pose directions the matches constrain

The noise model is explicit in :class:`NoiseSettings`. The odometry error of real data is biased and
not Gaussian (paper Fig. 3): the defaults of ``odometry_sigma`` are the root-mean-square per-step
errors of the synthetic campus's odometry measured on a calibration sequence (seed 1000, not used
for evaluation), which covers bias and spread alike; nothing is tuned on the truth of the run
being evaluated.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from .. import compiled
from ..errors import ParameterError
from ..gaussian import RULE_NAMES, make_rule
from ..slam.degenerate import DoNoHarm
from ..slam.engine import MODES, SlamEngine
from ..slam.observations import Control, Measurements
from ..slam.plane_association import AssociationSettings, PlaneGating
from ..slam.plane_map import PlaneMap
from ..slam.plane_merging import COPLANAR_PROBABILITY, PlaneLandmarkMap, PlaneMerging
from ..slam.planes import initial_vehicle_mean, make_plane_models, plane_measurements, vehicle_rpy_state
from ..slam.state import SlamState
from ..slam.step import SlamStep, SlipRecovery, StepOutcome, time_stages
from .constraints import ScanConstraints, plane_constraints
from .metrics import odometry_errors

Array = NDArray[np.float64]

#: the filters of a planar run: the moment-matching rules (one name each)
FILTERS = RULE_NAMES


@dataclass
class NoiseSettings:
    """Noise of the planar SLAM models.

    Attributes:
        odometry_sigma: per-step standard deviations of ``[δx δy δz]`` (m) and ``[δα δβ δγ]``
            (rad) of the odometry ``u``: ``Q = diag(σ²)`` (eq 22).
        odometry_scale: additional standard deviation per metre travelled in the step, on
            ``δx δy δz`` and on the angles (``σ_i += scale_i · ‖δp‖``), for the scale-like part
            of the odometry error.
        measurement_inflation: factor on the standard deviations of the extractor's (n, d) fit
            covariance (model error the least-squares fit does not see).
        normal_floor: floor on the standard deviation of each normal component (rad).
        level_normal_floor: the same for planes within 30° of level in the sensor frame (ground,
            ceilings): real ground bends gently, so one infinite plane fits it only locally.
        distance_floor: floor on the standard deviation of d (m).
        initial_sigma: standard deviation of the first pose (position m, angles rad); the map is
            anchored at the first ``.pose``.
        odometry_scale_sigma: ``motion = "manifold-scale"``: prior standard deviation of the
            odometer's scale error ``s`` (it reports ``(1 + s) δp``), mean 0.
        odometry_scale_walk: ... and its random walk, standard deviation per √m driven.
        slip_inflation, slip_min_planes: slip recovery. When at least ``slip_min_planes`` planes
            miss every gate and no more planes match than miss
            (:class:`~sigmaslam.slam.step.SlipRecovery`), the prediction is redone with ``Q``
            scaled by ``slip_inflation²`` and the planes are associated again (logged as
            ``slip_recovery`` in the association log).
        slip_partial: also retry a partial slip (``slip_min_planes`` planes miss every gate while
            more match) with the wider ``Q``, keeping the retry only if it matches at least
            ``slip_min_planes`` more planes.
    """

    odometry_sigma: tuple[float, float, float, float, float, float] = (
        0.025, 0.0067, 0.0067, 0.0021, 0.0026, 0.0046)
    odometry_scale: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    measurement_inflation: float = 3.0
    normal_floor: float = float(np.deg2rad(0.5))
    level_normal_floor: float = float(np.deg2rad(3.0))
    distance_floor: float = 0.04
    initial_sigma: tuple[float, float] = (1e-3, 1e-4)
    odometry_scale_sigma: float = 0.05
    odometry_scale_walk: float = 1e-3
    slip_inflation: float = 10.0
    slip_min_planes: int = 2
    slip_partial: bool = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.odometry_scale_sigma) and self.odometry_scale_sigma > 0.0):
            raise ParameterError(f"noise.odometry_scale_sigma must be a positive number, got "
                                 f"{self.odometry_scale_sigma}")
        if not (np.isfinite(self.odometry_scale_walk) and self.odometry_scale_walk >= 0.0):
            raise ParameterError(f"noise.odometry_scale_walk must be a number ≥ 0, got "
                                 f"{self.odometry_scale_walk}")

    @classmethod
    def calibrated(cls, odometry: Array, truth: Array, **overrides) -> NoiseSettings:
        """Settings whose ``odometry_sigma`` is the root-mean-square per-step odometry error
        ``√mean((u_odometry − u_true)²)`` of a calibration sequence (bias and spread together), with
        ``odometry_scale`` zero. Use a sequence other than the one evaluated."""
        e = odometry_errors(np.asarray(odometry, float), np.asarray(truth, float))
        rms = np.sqrt(np.mean(e**2, axis=0))
        return cls(odometry_sigma=tuple(float(v) for v in rms), odometry_scale=(0.0,) * 6, **overrides)

    def odometry_covariance(self, u: Array) -> Array:
        """``Q`` of one odometry step ``u`` (6×6 diagonal)."""
        step = float(np.linalg.norm(np.asarray(u)[:3]))
        sigma = np.asarray(self.odometry_sigma, float) + np.asarray(self.odometry_scale, float) * step
        return np.diag(sigma**2)


@dataclass
class SlamSettings:
    """Everything a planar SLAM run depends on (stored in the run folder).

    Attributes:
        filter: the moment-matching rule: ``ekf``, ``ukf``, ``ckf`` or ``rspkf``.
        mode: ``partial`` (rule on the vehicle + observed landmarks, O(n²)) or ``full``.
        motion: the formulation: ``manifold`` (default: the pose on SO(3) × R³ and the planes on
            S² × R, covariances on their tangent spaces), ``se3`` (exact composition on the
            roll/pitch/yaw vector, 4-D planes) or ``euler`` (the paper's eq 30, 4-D planes).
        seed: seed of the stochastic rule's generator.
        n_max, n_min, eps: the stochastic rule's iterations: exactly ``n_max`` (10, as in the paper)
            unless ``n_min`` and ``eps`` (the authors' adaptive stopping, 5 and 5e-3) are given.
        sequential: update one landmark at a time (re-linearizing in between) instead of one
            stacked update per scan (the default: as accurate on the campus, and faster).
        sensor_range: landmarks whose extent is farther than this (m) are not association
            candidates; None: the scan's reach (its farthest plane point, ``scan_reach``).
        merge_probability: merge two landmarks that are the same plane at this χ²₃ probability
            (:class:`~sigmaslam.slam.plane_merging.PlaneMerging`); None: never merge.
        merge_extents: with ``merge_coplanar`` false, merge only landmarks whose extents touch
            within the association's ``extent_margin`` (as a match needs); False: the χ² test alone.
        merge_coplanar: instead of touching extents, merge only landmarks one plane explains over
            the union of their extents (:meth:`~sigmaslam.slam.plane_merging.PlaneMerging.coplanar`,
            at :data:`~sigmaslam.slam.plane_merging.COPLANAR_PROBABILITY` per hull vertex), however
            far apart: two pieces of one wall, not two facets of a bent ground.
        merge_min_observations: merge only landmarks each observed in at least this many scans.
        min_points: measured planes with fewer points are ignored.
    """

    filter: str = "rspkf"
    mode: str = "partial"
    motion: str = "manifold"
    seed: int = 0
    n_max: int = 10
    n_min: int | None = None
    eps: float | None = None
    sequential: bool = False
    sensor_range: float | None = None
    min_points: int = 0
    merge_probability: float | None = 0.999
    merge_extents: bool = True
    merge_coplanar: bool = True
    merge_min_observations: int = 2
    noise: NoiseSettings = field(default_factory=NoiseSettings)
    association: AssociationSettings = field(default_factory=AssociationSettings)

    def __post_init__(self) -> None:
        if self.filter not in FILTERS:
            raise ParameterError(f"unknown filter {self.filter!r}: choose one of {', '.join(FILTERS)}")
        if self.mode not in MODES:
            raise ParameterError(f"unknown mode {self.mode!r}: choose partial or full")
        if self.merge_probability is not None and not 0.0 < self.merge_probability < 1.0:
            raise ParameterError(f"merge_probability must be in (0, 1), got {self.merge_probability}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class StepRecord:
    """What one scan did: the vehicle estimate, the decisions, the time each part took and the pose
    directions its matched planes constrained (:class:`~sigmaslam.pipeline.constraints.ScanConstraints`);
    ``nis``, ``nis_dof`` and ``log_likelihood`` are summed over the scan's filter updates
    (:class:`~sigmaslam.filter.UpdateRecord`: ``log N(ν; 0, S)``; NaN and 0 without an update)."""

    scan: int
    x_vehicle: Array
    P_vehicle: Array
    n_planes: int
    n_matches: int
    n_new: int
    n_landmarks: int
    decisions: list[dict]
    timings: dict[str, float]
    constraints: ScanConstraints | None = None
    nis: float = float("nan")
    nis_dof: int = 0
    merges: list[dict] = field(default_factory=list)
    log_likelihood: float = float("nan")


def _log_likelihood(outcome: StepOutcome) -> float:
    """The Gaussian log-likelihood of a step's innovations, summed over its updates (NaN: none)."""
    if not outcome.records:
        return float("nan")
    return float(sum(float(np.sum(r.log_likelihood)) for r in outcome.records))


def make_rule_for(settings: SlamSettings):
    """The moment-matching rule of ``settings.filter`` with the run's seeded generator."""
    params = {}
    if settings.filter == "rspkf":
        params = {"n_max": settings.n_max, "n_min": settings.n_min, "eps": settings.eps}
    return make_rule(settings.filter, rng=np.random.default_rng(settings.seed), **params)


class PlanarSlam:
    """Planar-landmark SLAM over scans: the :class:`~sigmaslam.slam.step.SlamStep` with the plane models,
    the plane gating and the extents map, the filter state, and one record per scan.

    The filter runs on numpy, not on the compiled kernels (:attr:`use_kernels`): a scan makes
    about ten filter operations, whose kernels save ~0.1 ms per scan in all (or lose, for the
    large point sets of the stochastic rule), while loading them costs ~0.75 s of CPU once per
    process — the whole fixed cost a short run is allowed (``docs/filters.md``, "When the kernels
    pay"). A process that only runs planar SLAM therefore never imports numba.
    """

    #: whether :meth:`step` may use the compiled kernels (``sigmaslam.compiled``); off, see above
    use_kernels: bool = False

    def __init__(self, settings: SlamSettings, initial_pose: Array):
        self.settings = settings
        self.map = PlaneMap()
        noise = settings.noise
        motion, observation, augmentation = make_plane_models(settings.motion, noise.odometry_scale_walk)
        engine = SlamEngine(make_rule_for(settings), motion, observation, augmentation, mode=settings.mode,
                            sequential=settings.sequential)
        self.stage_seconds: dict[str, float] = {}
        associator = PlaneGating(observation, self.map, settings.association, settings.sensor_range)
        recovery = SlipRecovery(noise.slip_inflation, noise.slip_min_planes, noise.slip_partial)
        merging = None if settings.merge_probability is None else PlaneMerging(
            settings.merge_probability,
            extent_margin=settings.association.extent_margin if settings.merge_extents else None,
            coplanar_probability=COPLANAR_PROBABILITY if settings.merge_coplanar else None,
            min_observations=settings.merge_min_observations)
        landmark_map = PlaneLandmarkMap(self.map, engine, merging)
        gates = settings.association
        guard = None if gates.weak_information is None else DoNoHarm(observation, gates.weak_information,
                                                                         gates.gate_probability)
        step = SlamStep(engine, associator, landmark_map=landmark_map, recovery=recovery, update_policy=guard)
        self.slam_step = time_stages(step, self.stage_seconds)
        sp, sa = noise.initial_sigma
        extra = getattr(motion, "manifold", None)  # odometry-error states after the pose
        extra = 0 if extra is None else extra.tangent_size - 6
        P0 = np.diag([sp**2] * 3 + [sa**2] * 3 + [noise.odometry_scale_sigma**2] * extra)
        self.state = SlamState.initial(initial_vehicle_mean(motion, initial_pose), P0)

    @property
    def engine(self) -> SlamEngine:
        return self.slam_step.engine

    def step(self, odometry: Array | None, planes: list, scan_index: int,
             Q: Array | None = None) -> StepRecord:
        """Process one scan's odometry ``u`` (None for the first scan) and measured planes; ``Q`` is
        the control's noise (default: the odometry noise of ``u``, ``NoiseSettings.odometry_covariance``)."""
        self.stage_seconds.clear()
        t0 = time.perf_counter()
        planes = [p for p in planes if p.n_points >= self.settings.min_points]
        z, R = plane_measurements(planes, self.settings.noise)                                # eq 31
        noise = self.settings.noise
        if Q is None and odometry is not None:
            Q = noise.odometry_covariance(odometry)
        controls = [] if odometry is None else [Control(odometry, Q)]
        with contextlib.nullcontext() if self.use_kernels else compiled.disabled():
            measurements = Measurements(z, R, features=planes, stamp=scan_index)
            outcome = self.slam_step(self.state, controls, measurements)
        total = time.perf_counter() - t0
        st = self.stage_seconds
        timings = {"predict": st.get("predict", 0.0),
                   "associate": st.get("predict_observations", 0.0) + st.get("associate", 0.0),
                   "update": st.get("update", 0.0),
                   "augment": st.get("augment", 0.0) + st.get("manage_map", 0.0), "filter": total}
        constraints = self.constraints(outcome, scan_index, anchor=odometry is None)
        xv = vehicle_rpy_state(self.state.vehicle).copy()
        return StepRecord(scan_index, xv, self.state.vehicle_cov[:6, :6].copy(),
                          len(planes), len(outcome.association.matches), len(outcome.new_ids),
                          len(self.state.landmark_ids), self.decisions(outcome, z, R, planes), timings,
                          constraints, outcome.nis, outcome.nis_dof, outcome.map_events,
                          _log_likelihood(outcome))

    def decisions(self, outcome: StepOutcome, z: Array, R: Array, planes: list) -> list[dict]:
        """The association log rows of one scan, with the measurement as the filter used it (so a batch
        reference can rebuild its factor) and whether the slip recovery redid the localization."""
        rows = []
        new_iter = iter(outcome.new_ids)
        for d in outcome.association.decisions:
            row = d.to_dict()
            if d.kind == "new":
                row["landmark"] = next(new_iter)
            row.update(z=z[d.measurement].tolist(), R=R[d.measurement].tolist(),
                       centroid=np.asarray(planes[d.measurement].centroid, float).tolist(),
                       slip_recovery=bool(outcome.recovered))
            rows.append(row)
        return rows

    def constraints(self, outcome: StepOutcome, scan: int, anchor: bool = False) -> ScanConstraints:
        """Which pose directions the matched planes constrained (from their updated world normals)
        and how much each vehicle variance dropped from the prior in the update."""
        merged = {e["merged"]: e["landmark"] for e in outcome.map_events if e.get("kind") == "merge"}
        ids = [merged.get(lid, lid) for _, lid in outcome.association.matches]  # a match merged away
        normals = np.array([self.state.x[self.state.landmark_slice(lid)][:3] for lid in ids]).reshape(-1, 3)
        posterior = self.state.vehicle_cov[:6, :6]  # the pose (not any odometry-error state)
        prior = posterior if outcome.vehicle_prior is None else outcome.vehicle_prior[:6, :6]  # None: none
        return plane_constraints(scan, normals, prior, posterior, anchor=anchor)

    def landmarks(self) -> dict[int, tuple[Array, Array]]:
        """Every landmark's plane ``[n_W, d_W]`` and its 4×4 covariance (on S² × R the tangent
        covariance ``P_t`` in the ambient coordinates, ``T P_t Tᵀ`` with ``T = ∂(m ⊞ δ)/∂δ``: rank 3)."""
        manifold = self.engine.landmark_manifold if self.engine.on_manifold else None
        out = {}
        for lid in self.state.landmark_ids:
            m, C = self.state.landmark(lid).copy(), self.state.landmark_cov(lid).copy()
            if manifold is not None:
                T = manifold.embedding(m)
                C = T @ C @ T.T
            out[lid] = (m, C)
        return out
