"""The configuration tree of each command (``run``, ``slam2d``, ``sim2d``) and its CLI options.

Each command has one root dataclass (:class:`RunConfig`, :class:`Slam2DConfig`,
:class:`Sim2DConfig`) whose fields are its sections; a section with the same meaning has the same
name in every command (``filter``, ``model``, ``noise``, ``association``, ``execution``,
``outputs``); docs/configuration.md lists every key. Naming: ``*Config`` is a command's whole tree
(one file), ``*Settings`` one section of it. Sections that already are a library settings class are
used as they are (``noise`` of ``run`` is :class:`~sigmaslam.pipeline.planar.NoiseSettings`,
``odometry`` :class:`~sigmaslam.pipeline.controls.OdometrySettings`,
``extraction`` :class:`~sigmaslam.features.extract.ExtractionSettings`, ``sim``
:class:`~sigmaslam.sim.config.SimSettings`), so their own checks run when a file sets them.

The command-line side (``--config``, ``--param``, ``--dump-config`` and the precedence) is in
:mod:`sigmaslam.cli.config_options`, which imports this module only when a command runs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..choices import ALIGNMENTS, ASSOCIATIONS, MODES, MOTIONS, ROBUST_KINDS, RULE_NAMES
from ..datasets.range_image import SpinningLidar
from ..datasets.sensor import SensorSettings
from ..errors import ConfigError, ParameterError
from ..features.extract import ExtractionSettings
from ..pipeline.controls import OdometrySettings
from ..pipeline.planar import NoiseSettings, SlamSettings
from ..pipeline.slam2d import Slam2DSettings
from ..sim.config import SimSettings, sim_layout
from ..slam.plane_association import AssociationSettings

__all__ = ["RunConfig", "Sim2DConfig", "Slam2DConfig", "sim_layout", "slam2d_layout"]

Rule = Literal[RULE_NAMES]  # the same names as the library's (a tuple subscript is its members)
Mode = Literal[MODES]
ALL_RULES: tuple[Rule, ...] = RULE_NAMES

_SLAM = SlamSettings()
_S2D = Slam2DSettings()


def _distinct(names: tuple[str, ...], what: str) -> None:
    if len(set(names)) != len(names):
        raise ParameterError(f"{what}: each filter at most once, got {', '.join(names)}")


def _at_least(value: int | float | None, low: float, name: str) -> None:
    if value is not None and not value >= low:
        raise ParameterError(f"{name} must be >= {low:g}, got {value}")


# --------------------------------------------------------------------------- shared sections


@dataclass
class OutputSettings:
    """``[outputs]``: what goes into the result folder besides the results themselves."""

    figures: bool = True
    """Write the PNG figures (``--no-figures`` turns them off)."""


@dataclass
class EvaluationSettings:
    """``[evaluation]``: how the estimate is compared with the truth in ``metrics.json``."""

    align: Literal[ALIGNMENTS] = "none"  # type: ignore[valid-type]
    """Alignment of the estimate to the truth before the APE: ``none`` (the estimate is in the
    truth's frame), ``se3`` (rigid Umeyama fit of the positions), ``sim3`` (with scale)."""


# --------------------------------------------------------------------------- run


@dataclass
class RunOutputSettings(OutputSettings):
    """``[outputs]`` of ``run``."""

    registered_scans: bool = False
    """Also write ``registered_scans.ply``: the scans moved by the estimated poses, voxel-averaged
    (the scans are read a second time)."""
    voxel_size: float = 0.1
    """Edge of the voxels of ``registered_scans.ply`` (m)."""

    def __post_init__(self) -> None:
        if not self.voxel_size > 0:
            raise ParameterError(f"voxel_size must be > 0, got {self.voxel_size}")


@dataclass
class RunFilterSettings:
    """``[filter]`` of ``run``: the Gaussian filter and how it is applied."""

    name: Rule = _SLAM.filter  # type: ignore[assignment]
    """Moment-matching rule of a single run (``--filter``)."""
    names: tuple[Rule, ...] = ()
    """Several filters on the same planes (``--filters``); not empty: a comparison folder."""
    mode: Mode = _SLAM.mode  # type: ignore[assignment]
    """``partial`` (rule on vehicle + observed landmarks, O(n²)) or ``full`` (whole state)."""
    seed: int = _SLAM.seed
    """Seed of the stochastic rule's generator."""
    n_max: int = _SLAM.n_max
    """RSPKF iterations N_max."""
    n_min: int | None = _SLAM.n_min
    """RSPKF adaptive stopping: fewest iterations (with ``eps``); none: always ``n_max``."""
    eps: float | None = _SLAM.eps
    """RSPKF adaptive stopping tolerance (with ``n_min``)."""
    sequential: bool = _SLAM.sequential
    """Update one landmark at a time instead of one stacked update per scan."""

    def __post_init__(self) -> None:
        _distinct(self.names, "filter.names")
        _at_least(self.seed, 0, "seed")
        _at_least(self.n_max, 1, "n_max")
        _at_least(self.n_min, 1, "n_min")
        if self.eps is not None and not self.eps > 0:
            raise ParameterError(f"eps must be > 0, got {self.eps}")


@dataclass
class RunModelSettings:
    """``[model]`` of ``run``: the motion model."""

    motion: Literal[MOTIONS] = _SLAM.motion  # type: ignore[assignment]
    """``se3`` (exact composition) or ``euler`` (the paper's additive eq 30)."""


@dataclass
class PlanarAssociationSettings(AssociationSettings):
    """``[association]`` of ``run``: the plane association gates (:class:`AssociationSettings`)
    and which planes and landmarks take part."""

    sensor_range: float | None = _SLAM.sensor_range
    """Landmarks whose extent is farther than this (m) are not candidates; none: the scan's reach
    (its farthest plane point plus extent_margin)."""
    min_points: int = _SLAM.min_points
    """Measured planes with fewer points are ignored."""

    def gates(self) -> AssociationSettings:
        """The :class:`AssociationSettings` part."""
        return AssociationSettings(**{f.name: getattr(self, f.name)
                                      for f in dataclasses.fields(AssociationSettings)})


@dataclass
class RunMapSettings:
    """``[map]`` of ``run``: map management."""

    merge_probability: float | None = _SLAM.merge_probability
    """Merge two plane landmarks whose difference passes the χ²₃ test at this probability (the same
    plane mapped twice); none: never merge."""
    merge_extents: bool = _SLAM.merge_extents
    """With ``merge_coplanar = false``: merge only landmarks whose extents touch within
    ``association.extent_margin`` (as a match needs); false: the χ² test alone."""
    merge_coplanar: bool = _SLAM.merge_coplanar
    """Instead of touching extents, merge only landmarks one plane explains over the union of their
    extents, however far apart (every hull vertex within 2.58 σ of the two planes' difference)."""
    merge_min_observations: int = _SLAM.merge_min_observations
    """Merge only landmarks each observed in at least this many scans (a landmark seen once may be
    a curved surface fitted once)."""

    def __post_init__(self) -> None:
        v = self.merge_probability
        if v is not None and not 0.0 < v < 1.0:
            raise ParameterError(f"merge_probability must be in (0, 1), got {v}")
        m = self.merge_min_observations
        if m < 1:
            raise ParameterError(f"merge_min_observations must be at least 1, got {m}")


@dataclass
class RunDataSettings:
    """``[data]`` of ``run``: how the dataset is read and which part of it is processed."""

    format: str | None = None
    """The dataset's loader (``points``, ``uos``, ``depth``, ``kitti`` or one registered with
    ``register_loader``; ``--format``); none: detected from the folder's content."""
    max_scans: int | None = None
    """Process only the first N scans (none: all)."""
    perturb_odometry_seed: int | None = None
    """Evaluate on the dataset's reference poses: take them as the truth and make the odometry by
    corrupting their increments with the campus odometry error model, with this seed (none: the
    dataset's own odometry)."""

    points_topic: str | None = None
    """ROS bags: the ``sensor_msgs/PointCloud2`` topic, needed when there are several
    (``--points-topic``)."""
    odom_topic: str | None = None
    """ROS bags: the ``nav_msgs/Odometry`` topic or ``/tf``, needed when there are several
    (``--odom-topic``)."""

    organize: Literal["auto", "spinning", "none"] = "auto"
    """Put unorganized clouds on their spinning-lidar range image (rows = azimuth bins, columns =
    rings) so that planes are extracted on grid windows: ``auto``: KITTI scans always, ``points``
    and ``rosbag`` clouds when a ``lidar_*`` key is set; ``spinning``: every unorganized cloud of
    those three formats; ``none``: never (kd-tree neighbourhoods)."""
    lidar_rings: int | None = None
    """The lidar's number of rings (beams); none: as many as the scan's elevations form clusters
    (with ``lidar_fov``: evenly spaced rings)."""
    lidar_fov: tuple[float, float] | None = None
    """``[lowest, highest]`` ring elevation in degrees, with ``lidar_rings`` evenly spaced rings
    (a VLP-16: 16 and ``[-15, 15]``); none: estimated from each scan."""
    lidar_elevations: tuple[float, ...] | None = None
    """Every ring's elevation in degrees (uneven lidars such as the HDL-64E); overrides
    ``lidar_rings`` and ``lidar_fov``; none: estimated from each scan."""
    lidar_columns: int | None = None
    """Azimuth bins per turn (e.g. 1800 for 0.2° steps); none: 2π over the median azimuth step
    between neighbouring points of a ring."""

    def __post_init__(self) -> None:
        if self.max_scans is not None and self.max_scans < 1:
            raise ParameterError("--max-scans must be at least 1")
        _at_least(self.perturb_odometry_seed, 0, "perturb_odometry_seed")
        self.lidar()  # checks the lidar_* keys
        if self.organize == "none" and self.lidar() is not None:
            raise ParameterError("data.organize = 'none' leaves the clouds unorganized: the "
                                 "data.lidar_* keys would have no effect")

    def lidar(self) -> SpinningLidar | None:
        """The :class:`~sigmaslam.datasets.range_image.SpinningLidar` of the ``lidar_*`` keys
        (``None`` when none is set)."""
        if (self.lidar_rings, self.lidar_fov, self.lidar_elevations, self.lidar_columns) == (None,) * 4:
            return None
        try:
            return SpinningLidar(rings=self.lidar_rings, fov_deg=self.lidar_fov,
                                 elevations_deg=self.lidar_elevations, columns=self.lidar_columns)
        except ParameterError as exc:
            raise ParameterError(f"data.lidar_*: {exc}") from None


@dataclass
class RunExecutionSettings:
    """``[execution]`` of ``run``: how the work is spread (results are the same either way)."""

    workers: int | None = None
    """Processes reading and extracting scans (0: in-process; none: one per CPU)."""

    def __post_init__(self) -> None:
        _at_least(self.workers, 0, "workers")


@dataclass
class RunConfig:
    """The configuration of ``sigmaslam run`` (docs/configuration.md)."""

    filter: RunFilterSettings = field(default_factory=RunFilterSettings)
    model: RunModelSettings = field(default_factory=RunModelSettings)
    noise: NoiseSettings = field(default_factory=NoiseSettings)
    association: PlanarAssociationSettings = field(default_factory=PlanarAssociationSettings)
    map: RunMapSettings = field(default_factory=RunMapSettings)
    extraction: ExtractionSettings = field(default_factory=ExtractionSettings)
    sensor: SensorSettings = field(default_factory=SensorSettings)
    data: RunDataSettings = field(default_factory=RunDataSettings)
    odometry: OdometrySettings = field(default_factory=OdometrySettings)
    execution: RunExecutionSettings = field(default_factory=RunExecutionSettings)
    evaluation: EvaluationSettings = field(default_factory=EvaluationSettings)
    outputs: RunOutputSettings = field(default_factory=RunOutputSettings)

    def slam_settings(self) -> SlamSettings:
        """The :class:`~sigmaslam.pipeline.planar.SlamSettings` of the run (its ``filter`` is
        ``filter.name``; a comparison sets each filter in turn)."""
        f = self.filter
        return SlamSettings(filter=f.name, mode=f.mode, motion=self.model.motion, seed=f.seed, n_max=f.n_max,
                            n_min=f.n_min, eps=f.eps, sequential=f.sequential,
                            sensor_range=self.association.sensor_range,
                            min_points=self.association.min_points,
                            merge_probability=self.map.merge_probability,
                            merge_extents=self.map.merge_extents,
                            merge_coplanar=self.map.merge_coplanar,
                            merge_min_observations=self.map.merge_min_observations,
                            noise=dataclasses.replace(self.noise), association=self.association.gates())

    def extractor(self) -> Callable:
        """The plane extractor with the ``[extraction]`` settings and the ``[sensor]`` noise model:
        ``scan -> list[PlaneFeature]``."""
        from ..features.extract import PlaneExtractor

        s = self.sensor
        return PlaneExtractor(self.extraction, s.resolve, s.flatness_probability, s.weighted_fit,
                              s.adjusted_fit).extract


# --------------------------------------------------------------------------- slam2d


@dataclass
class Slam2DFilterSettings:
    """``[filter]`` of ``slam2d``."""

    name: Literal[(*RULE_NAMES, "sif")] = _S2D.filter  # type: ignore[assignment]
    """Moment-matching rule (``sif`` is another name of ``rspkf``)."""
    mode: Mode = _S2D.mode  # type: ignore[assignment]
    """``partial`` or ``full`` state transforms."""
    seed: int = _S2D.seed
    """Seed of the stochastic rule's generator."""
    n_max: int | None = _S2D.n_max
    """RSPKF iterations N_max (none: the rule's default, 10)."""

    def __post_init__(self) -> None:
        _at_least(self.seed, 0, "seed")
        _at_least(self.n_max, 1, "n_max")


@dataclass
class Slam2DModelSettings:
    """``[model]`` of ``slam2d``: the motion model's parameters."""

    wheelbase: float = _S2D.wheelbase
    """L of the bicycle model for ``ODOM_STEER`` logs (m)."""
    max_dt: float = _S2D.max_dt
    """Longest integration step of a held command (s)."""
    turn_rate_bias: bool = _S2D.turn_rate_bias
    """Estimate a turn-rate bias b_ω in the vehicle state (ODOM_VW; ω_true = ω_cmd − b_ω)."""
    turn_rate_bias_mean: float = _S2D.turn_rate_bias_mean
    """Prior mean of b_ω (rad/s)."""
    turn_rate_bias_sigma: float = _S2D.turn_rate_bias_sigma
    """Prior σ of b_ω (rad/s)."""
    turn_rate_bias_density: float = _S2D.turn_rate_bias_density
    """Random-walk density σ_b of b_ω (rad/s per √s)."""
    speed_scale: bool = _S2D.speed_scale
    """Also estimate a speed scale error s_v (v_true = (1 + s_v) v_cmd; needs turn_rate_bias)."""
    speed_scale_mean: float = _S2D.speed_scale_mean
    """Prior mean of s_v."""
    speed_scale_sigma: float = _S2D.speed_scale_sigma
    """Prior σ of s_v."""
    speed_scale_density: float = _S2D.speed_scale_density
    """Random-walk density of s_v (per √s)."""


@dataclass
class Slam2DNoiseSettings:
    """``[noise]`` of ``slam2d``: standard deviations; none: the log's ``NOISE`` record."""

    control: tuple[float, ...] | None = _S2D.control_noise
    """Per control component (SI units, rad): 2 for ODOM_VW/ODOM_STEER (a density, per √s, see
    ``control_unit``), 3 for ODOM_DELTA (per increment)."""
    control_unit: Literal["density", "step"] = _S2D.control_unit  # type: ignore[assignment]
    """How the σ of a held command is read: ``density`` (per √s: Q = diag(σ²)/Δt for a step of Δt)
    or ``step`` (Q = diag(σ²) per integration step, the reading before the density model)."""
    observation: tuple[float, float] | None = _S2D.observation_noise
    """Range (m), bearing (rad)."""
    initial: tuple[float, float, float] | None = _S2D.initial_noise
    """Initial pose x, y (m), θ (rad); none: the log's, else 0.01 m, 0.01 m, 0.005 rad."""


@dataclass
class Slam2DAssociationSettings:
    """``[association]`` of ``slam2d``."""

    kind: Literal[("auto", *ASSOCIATIONS)] = "auto"
    """``known`` (the OBS ids), ``nn``, ``jcbb``; ``auto``: known when every OBS has an id, else nn."""
    gate_probability: float = _S2D.p_match
    """Probability mass inside the χ² match gate."""
    new_landmark_probability: float = _S2D.p_new
    """The wider gate: an unmatched observation inside it is discarded, not mapped."""
    known_gate_probability: float | None = _S2D.known_gate
    """With known ids: the χ² gate a keyed match must pass to be fused (an outlier is discarded and
    logged); none: the ids are trusted."""
    joint_check_probability: float | None = _S2D.joint_check
    """The per-time-stamp joint NIS check (leave-one-out until it passes); none: off."""
    robust_loss: Literal[ROBUST_KINDS] | None = _S2D.robust_loss  # type: ignore[valid-type]
    """``huber`` or ``student_t``: an M-estimation update, each observation one block (the loss's
    default threshold / dof); none: the Gaussian update."""

    def __post_init__(self) -> None:
        for name in ("gate_probability", "new_landmark_probability", "known_gate_probability",
                     "joint_check_probability"):
            v = getattr(self, name)
            if v is not None and not 0.0 < v < 1.0:
                raise ParameterError(f"{name} must be in (0, 1), got {v}")


@dataclass
class Slam2DConfig:
    """The configuration of ``sigmaslam slam2d`` (docs/configuration.md)."""

    filter: Slam2DFilterSettings = field(default_factory=Slam2DFilterSettings)
    model: Slam2DModelSettings = field(default_factory=Slam2DModelSettings)
    noise: Slam2DNoiseSettings = field(default_factory=Slam2DNoiseSettings)
    association: Slam2DAssociationSettings = field(default_factory=Slam2DAssociationSettings)
    evaluation: EvaluationSettings = field(default_factory=EvaluationSettings)
    outputs: OutputSettings = field(default_factory=OutputSettings)

    def settings(self) -> Slam2DSettings:
        """The :class:`~sigmaslam.pipeline.slam2d.Slam2DSettings` of the run."""
        a = self.association
        return Slam2DSettings(
            filter=self.filter.name, association=None if a.kind == "auto" else a.kind, mode=self.filter.mode,
            control_noise=self.noise.control, observation_noise=self.noise.observation,
            initial_noise=self.noise.initial, wheelbase=self.model.wheelbase, max_dt=self.model.max_dt,
            p_match=a.gate_probability, p_new=a.new_landmark_probability, seed=self.filter.seed,
            n_max=self.filter.n_max, known_gate=a.known_gate_probability,
            joint_check=a.joint_check_probability, control_unit=self.noise.control_unit,
            robust_loss=a.robust_loss, **{k: getattr(self.model, k) for k in BIAS_KEYS})


#: the ``[model]`` keys of the odometry bias states (the same names in :class:`Slam2DSettings`)
BIAS_KEYS = tuple(f"{n}{k}" for n in ("turn_rate_bias", "speed_scale")
                  for k in ("", "_mean", "_sigma", "_density"))


#: the older slam2d file layout (every setting at the top level) -> section.key
SLAM2D_FLAT_KEYS = {
    "filter": "filter.name", "mode": "filter.mode", "seed": "filter.seed", "n_max": "filter.n_max",
    "association": "association.kind", "p_match": "association.gate_probability",
    "p_new": "association.new_landmark_probability", "control_noise": "noise.control",
    "observation_noise": "noise.observation", "initial_noise": "noise.initial",
    "wheelbase": "model.wheelbase", "max_dt": "model.max_dt",
}


def slam2d_layout(data: dict[str, Any], source: str) -> dict[str, Any]:
    """A parsed slam2d file in the section layout: the older flat keys (``filter = "ekf"``,
    ``observation_noise = [...]``, ``p_match``, ...) move to their sections."""
    out = {k: v for k, v in data.items() if not (k in SLAM2D_FLAT_KEYS and not isinstance(v, dict))}
    for old, new in SLAM2D_FLAT_KEYS.items():
        if old in data and not isinstance(data[old], dict):
            section, key = new.split(".")
            table = out.setdefault(section, {})
            if not isinstance(table, dict):
                raise ConfigError(source, section, "expected a table of settings")
            if key in table:
                raise ConfigError(source, new, f"given twice (as {old} and as {new})")
            value = data[old]
            table[key] = value.lower() if old == "filter" and isinstance(value, str) else value
    return out


# --------------------------------------------------------------------------- sim2d


@dataclass
class StudyFilterSettings:
    """``[filter]`` of ``sim2d``."""

    names: tuple[Rule, ...] = ALL_RULES
    """The filters compared (each sees the same simulated noise in run i)."""
    mode: Mode = "partial"
    """``partial`` (O(n²)) or ``full`` (the paper's literal form) transforms."""

    def __post_init__(self) -> None:
        if not self.names:
            raise ParameterError("give one or more filters")
        _distinct(self.names, "filter.names")


@dataclass
class StudyAssociationSettings:
    """``[association]`` of ``sim2d``."""

    kind: Literal[ASSOCIATIONS] = "known"
    """Given ids, nearest neighbour, or JCBB."""


@dataclass
class MonteCarloSettings:
    """``[study]`` of ``sim2d``: what is simulated how often."""

    runs: int = 50
    """Monte Carlo runs."""
    seed: int = 0
    """Seed of all simulated noise."""
    chunk_size: int = 50
    """Runs per batched chunk with known association (rspkf results depend on it)."""
    map: str | None = None
    """Map file (LANDMARK/WAYPOINT/START lines), relative to the working folder; none: built-in."""

    def __post_init__(self) -> None:
        _at_least(self.runs, 1, "runs")
        _at_least(self.seed, 0, "seed")
        _at_least(self.chunk_size, 1, "chunk_size")


@dataclass
class StudyExecutionSettings:
    """``[execution]`` of ``sim2d`` (results are the same either way)."""

    workers: int | None = None
    """Worker processes (none: the number of cores)."""
    dask: str | None = None
    """Address of a dask.distributed scheduler, or ``local``; not set: local processes."""

    def __post_init__(self) -> None:
        _at_least(self.workers, 1, "workers")


@dataclass
class StudyOutputSettings(OutputSettings):
    """``[outputs]`` of ``sim2d``."""

    crlb: bool = False
    """Also compute the posterior Cramér-Rao bound (docs/crlb.md)."""


@dataclass
class Sim2DConfig:
    """The configuration of ``sigmaslam sim2d`` (docs/configuration.md)."""

    filter: StudyFilterSettings = field(default_factory=StudyFilterSettings)
    association: StudyAssociationSettings = field(default_factory=StudyAssociationSettings)
    study: MonteCarloSettings = field(default_factory=MonteCarloSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    execution: StudyExecutionSettings = field(default_factory=StudyExecutionSettings)
    outputs: StudyOutputSettings = field(default_factory=StudyOutputSettings)

    def study_settings(self):
        """The :class:`~sigmaslam.sim.study.StudySettings` (reads ``study.map`` when set)."""
        from ..sim.maps import default_map, read_map
        from ..sim.study import StudySettings

        sim_map = read_map(Path(self.study.map)) if self.study.map is not None else default_map()
        s = self.study
        return StudySettings(list(self.filter.names), s.runs, s.seed, self.sim, sim_map, self.filter.mode,
                             self.association.kind, s.chunk_size)
