"""Run planar SLAM over a scan dataset: extract planes per scan, filter, collect the results.

``run_planar_slam(dataset, "rspkf")`` streams the scans (one in memory at a time), extracts the
planes of each, and feeds the odometry between consecutive ``.pose`` estimates and the planes to
:class:`~sigmaslam.pipeline.planar.PlanarSlam`. Several filters on the same data share one
extraction: :func:`extract_sequence` keeps only the small
:class:`~sigmaslam.pipeline.scans.ScanPlanes` records (planes without their point indices), and
:func:`run_planar_slam` accepts such a list in place of a dataset. Extraction in worker processes
is :mod:`sigmaslam.pipeline.stream`; both produce their records with
:func:`~sigmaslam.pipeline.scans.scan_planes`.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from ..datasets.base import ScanDataset
from ..errors import ParameterError, SigmaslamError
from ..eval.consistency import nis_consistency
from ..features.extract import PlaneExtractor
from ..geometry import state_to_pose
from ..slam.plane_map import PlaneMap
from ..slam.planes import odometry_increment
from .controls import ConstantVelocity
from .metrics import planar_metrics
from .planar import PlanarSlam, SlamSettings, StepRecord
from .scans import ScanPlanes, scan_planes
from .stream import default_workers, parallel_planes

__all__ = ["DecisionLog", "Observer", "Progress", "RunResult", "ScanPlanes", "dataset_ground_truth",
           "default_extractor", "extract_all", "extract_sequence", "resolve_workers", "run_filters",
           "run_planar_slam", "scan_planes"]

Array = NDArray[np.float64]
#: ``progress(stage, done, total)`` called after every scan (stage: "extract" or the filter name;
#: total may be None)
Progress = Callable[[str, int, int | None], None]
#: ``observer(item, record, slam)`` called after every scan's step with the scan's planes, its
#: :class:`~sigmaslam.pipeline.planar.StepRecord` and the filter (to read, never to change): a
#: viewer or logger around the run (:mod:`sigmaslam.pipeline.rerun_log`)
Observer = Callable[[ScanPlanes, StepRecord, PlanarSlam], None]


class DecisionLog:
    """An append-only log of JSON rows kept in an anonymous temporary file, not in memory.

    Iterating reads the rows back in order; the file disappears with the object.
    """

    def __init__(self, rows: Iterable[dict] = ()):
        self._file = tempfile.TemporaryFile(mode="w+", encoding="utf-8")
        self._n = 0
        for row in rows:
            self.append(row)

    def append(self, row: dict) -> None:
        self._file.write(json.dumps(row) + "\n")
        self._n += 1

    def extend(self, rows: Iterable[dict]) -> None:
        for row in rows:
            self.append(row)

    def __len__(self) -> int:
        return self._n

    def __iter__(self):
        self._file.flush()
        pos = self._file.tell()
        self._file.seek(0)
        try:
            lines = self._file.read().splitlines()
        finally:
            self._file.seek(pos)
        return (json.loads(line) for line in lines)

    def __getitem__(self, i: int) -> dict:
        return list(self)[i]


@dataclass
class RunResult:
    """Everything one planar SLAM run produced (written to a folder by ``write_run``).

    Attributes:
        filter: rule name; settings: the :class:`SlamSettings` as a dict; dataset: a description.
        scans, timestamps: ``(T,)`` scan indices and times.
        poses: ``(T, 4, 4)`` estimated vehicle poses; x_vehicle ``(T, 6)``, P_vehicle ``(T, 6, 6)``.
        odometry: ``(T, 4, 4)`` the ``.pose`` estimates (odometry only).
        ground_truth: ``(T, 4, 4)`` or None.
        landmarks: id → (plane ``[n_W, d_W]``, 4×4 covariance); plane_map: their extents.
        decisions: the association log, one dict per measured plane (with its scan), spooled to
            a temporary file as the run goes (a :class:`DecisionLog`: iterable, ``len``), so a long
            run's memory does not grow with it.
        timings: per-scan seconds: read, extract, predict, associate, update, augment, filter.
        metrics: filled by :func:`sigmaslam.pipeline.metrics.planar_metrics` when truth exists.
        constraints: per scan, the pose directions its matched planes constrain
            (:class:`~sigmaslam.pipeline.constraints.ScanConstraints`).
        consistency: NIS per scan against its χ² band and the scans flagged as diverging
            (:func:`sigmaslam.eval.consistency.nis_consistency`).
        covariance_health: the covariance repairs the filter needed (checks, repairs, by operation).
        merges: duplicate landmarks merged, one dict per merge with its scan (``landmark`` kept,
            ``merged`` removed, ``mahalanobis2`` of their difference).
        log_likelihood: ``(T,)`` per scan, the Gaussian log-likelihood ``Σ log N(ν; 0, S)`` of its
            filter updates (NaN for a scan without an update): the objective of the likelihood
            calibration (:mod:`sigmaslam.pipeline.calibrate_scans`).
    """

    filter: str
    settings: dict
    dataset: str
    scans: Array
    timestamps: Array
    poses: Array
    x_vehicle: Array
    P_vehicle: Array
    odometry: Array
    ground_truth: Array | None
    landmarks: dict
    plane_map: PlaneMap
    decisions: DecisionLog
    timings: dict[str, Array]
    metrics: dict = field(default_factory=dict)
    wall_seconds: float = 0.0
    constraints: list = field(default_factory=list)
    consistency: dict = field(default_factory=dict)
    covariance_health: dict = field(default_factory=dict)
    merges: list[dict] = field(default_factory=list)
    log_likelihood: Array = field(default_factory=lambda: np.zeros(0))


def default_extractor() -> Callable:
    """The project's plane extractor with its default parameters: ``scan -> list[PlaneFeature]``."""
    return PlaneExtractor().extract


def _indexable(scans) -> bool:
    return hasattr(scans, "__getitem__") and hasattr(scans, "__len__")


def resolve_workers(scans, workers: int | None, max_scans: int | None = None) -> int:
    """The worker processes :func:`extract_sequence` will use for ``scans``: ``workers`` itself
    (0 = in-process), or with ``None`` one per usable CPU for a scan dataset (a
    :class:`~sigmaslam.datasets.base.ScanDataset`) of at least three scans, else 0."""
    if workers is not None:
        if int(workers) < 0:
            raise ParameterError(f"workers must be >= 0 (0 = read and extract in-process), got {workers}")
        return int(workers) if _indexable(scans) else 0
    if not isinstance(scans, ScanDataset):
        return 0
    return default_workers(_length(scans, max_scans))


def extract_sequence(
    scans: Iterable, extractor: Callable | None = None, max_scans: int | None = None,
    workers: int | None = 0,
) -> Iterator[ScanPlanes]:
    """Stream ``ScanPlanes`` from scans: each scan is read, its planes extracted, then dropped.

    With ``workers`` > 0 (and indexable ``scans``) that many processes read and extract the next
    scans while the caller consumes the current one (:mod:`sigmaslam.pipeline.stream`); the
    records are the same, in the same order. ``None`` chooses (:func:`resolve_workers`).
    """
    extractor = extractor or default_extractor()
    n_workers = resolve_workers(scans, workers, max_scans)
    if n_workers > 0:
        n = _length(scans, max_scans)
        yield from parallel_planes(scans, extractor, n, n_workers)
        return
    it = iter(scans)
    k = 0
    while max_scans is None or k < max_scans:
        try:
            item = scan_planes(lambda: next(it), extractor)
        except StopIteration:
            return
        yield item
        k += 1


def dataset_ground_truth(dataset) -> Array | None:
    """The dataset's ground-truth poses ``(N, 4, 4)`` if it has any (else None)."""
    for name in ("ground_truth", "groundtruth", "truth"):
        gt = getattr(dataset, name, None)
        if callable(gt):
            gt = gt()
        if gt is not None:
            return np.asarray(gt, dtype=float)
    return None


def run_planar_slam(
    dataset,
    filter_name: str = "rspkf",
    *,
    settings: SlamSettings | None = None,
    extractor: Callable | None = None,
    max_scans: int | None = None,
    ground_truth: Array | None = None,
    progress: Progress | None = None,
    description: str = "",
    workers: int | None = None,
    align: str | None = None,
    observer: Observer | None = None,
    motion_prior: ConstantVelocity | None = None,
) -> RunResult:
    """Planar SLAM with rule ``filter_name`` over ``dataset`` (scans, or a list of :class:`ScanPlanes`).

    The trajectory starts at the first scan's ``.pose`` and stays in the dataset's world frame.
    ``ground_truth`` defaults to the dataset's own (``dataset.ground_truth``) when it has one; with
    truth the result's ``metrics`` are filled in. ``workers`` processes read and extract the next
    scans while this one filters (0: all in-process; None: one per CPU for a scan dataset, see
    :func:`resolve_workers`); the result is the same either way. ``align``: the APE alignment of the
    metrics (:func:`~sigmaslam.pipeline.metrics.planar_metrics`); ``observer`` sees every step.
    With ``motion_prior`` (a :class:`~sigmaslam.pipeline.controls.ConstantVelocity`) the dataset's
    odometry is not used: each prediction repeats the last estimated motion
    (:mod:`sigmaslam.pipeline.controls`), and the result's ``odometry`` holds those controls chained
    from the first pose.
    """
    settings = replace(settings or SlamSettings(), filter=filter_name)
    if ground_truth is None:
        ground_truth = dataset_ground_truth(dataset)
    if isinstance(dataset, list | tuple) and (not dataset or isinstance(dataset[0], ScanPlanes)):
        sequence: Iterable[ScanPlanes] = dataset[:max_scans] if max_scans else dataset
        total: int | None = len(sequence)
    else:
        sequence = extract_sequence(dataset, extractor, max_scans, workers)
        total = _length(dataset, max_scans)
    stream = iter(sequence)
    try:
        return _run(stream, settings, ground_truth, progress, description, filter_name, total, align,
                    observer, motion_prior)
    finally:  # a generator's close stops its worker processes on every exit (errors, Ctrl-C)
        close = getattr(stream, "close", None)
        if close is not None:
            close()


def _run(sequence: Iterator[ScanPlanes], settings: SlamSettings, ground_truth: Array | None,
         progress: Progress | None, description: str, filter_name: str, total: int | None,
         align: str | None = None, observer: Observer | None = None,
         motion_prior: ConstantVelocity | None = None) -> RunResult:
    wall0 = time.perf_counter()
    slam: PlanarSlam | None = None
    prev_pose = None
    records, rows = [], []
    decisions = DecisionLog()
    for k, item in enumerate(sequence):
        Q = None
        if slam is None:
            slam = PlanarSlam(settings, item.odometry_pose)
            u = None
            odometry_pose = item.odometry_pose
        elif motion_prior is None:
            u = odometry_increment(prev_pose, item.odometry_pose)
            odometry_pose = item.odometry_pose
        else:  # the controls chained: what the filter was told the motion was
            u, Q = motion_prior.control([r.x_vehicle for r in records[-2:]], [r[1] for r in rows[-2:]],
                                        item.timestamp)
            odometry_pose = rows[-1][2] @ state_to_pose(u)
        prev_pose = item.odometry_pose
        rec = slam.step(u, item.planes, item.index, Q=Q)
        rec.timings["extract"] = item.extract_seconds
        rec.timings["read"] = item.read_seconds
        for d in rec.decisions:
            d["scan"] = item.index
        decisions.extend(rec.decisions)
        rec.decisions = []  # spooled to disk: a long run's memory must not grow with its log
        records.append(rec)
        rows.append((item.index, item.timestamp, odometry_pose))
        if observer is not None:
            observer(item, rec, slam)
        if progress is not None:
            progress(filter_name, k + 1, total)
    wall = time.perf_counter() - wall0
    if slam is None:
        raise SigmaslamError(f"{description or 'dataset'}: no scans to process")
    x = np.array([r.x_vehicle for r in records])
    keys = sorted({key for r in records for key in r.timings})
    truth = None
    if ground_truth is not None:
        truth = np.asarray(ground_truth, dtype=float)[: len(records)]
        if len(truth) < len(records):
            truth = None
    result = RunResult(
        filter=filter_name,
        settings=settings.to_dict(),
        dataset=description,
        scans=np.array([r[0] for r in rows]),
        timestamps=np.array([r[1] for r in rows], dtype=float),
        poses=state_to_pose(x),
        x_vehicle=x,
        P_vehicle=np.array([r.P_vehicle for r in records]),
        odometry=np.array([r[2] for r in rows]),
        ground_truth=truth,
        landmarks=slam.landmarks(),
        plane_map=slam.map,
        decisions=decisions,
        timings={key: np.array([r.timings.get(key, np.nan) for r in records]) for key in keys},
        wall_seconds=wall,
        constraints=[r.constraints for r in records if r.constraints is not None],
        consistency=nis_consistency([r.nis for r in records], [r.nis_dof for r in records]).as_dict(
            steps=[r[0] for r in rows]),
        covariance_health=slam.engine.health.as_dict(),
        merges=[{"scan": int(r.scan), **m} for r in records for m in r.merges],
        log_likelihood=np.array([r.log_likelihood for r in records], dtype=float),
    )
    if motion_prior is not None:  # recorded with the run: its odometry.tum are these controls, not data
        result.settings["motion_prior"] = {"model": "constant_velocity", "sigma": list(motion_prior.sigma),
                                           "first_sigma": list(motion_prior.first_sigma)}
    result.timings["n_landmarks"] = np.array([r.n_landmarks for r in records], dtype=float)
    result.timings["n_planes"] = np.array([r.n_planes for r in records], dtype=float)
    result.timings["n_matches"] = np.array([r.n_matches for r in records], dtype=float)
    if truth is not None:
        result.metrics = planar_metrics(result, align)
    return result


def _length(dataset, max_scans: int | None) -> int | None:
    try:
        n = len(dataset)
    except TypeError:
        return max_scans
    return n if max_scans is None else min(n, max_scans)


def extract_all(dataset, extractor: Callable | None = None, max_scans: int | None = None,
                progress: Progress | None = None, workers: int | None = None) -> list[ScanPlanes]:
    """Extract every scan's planes once (a list of small :class:`ScanPlanes`, no points kept),
    with ``workers`` processes as in :func:`extract_sequence` (None: one per CPU)."""
    total = _length(dataset, max_scans)
    out = []
    with contextlib.closing(extract_sequence(dataset, extractor, max_scans, workers)) as stream:
        for k, item in enumerate(stream):
            out.append(item)
            if progress is not None:
                progress("extract", k + 1, total)
    return out


def run_filters(
    dataset,
    filters: Iterable[str],
    *,
    settings: SlamSettings | None = None,
    extractor: Callable | None = None,
    max_scans: int | None = None,
    ground_truth: Array | None = None,
    progress: Progress | None = None,
    description: str = "",
    workers: int | None = None,
    align: str | None = None,
    observer: Observer | None = None,
    motion_prior: ConstantVelocity | None = None,
) -> list[RunResult]:
    """Run several filters on the same planes: extraction once, then one run per filter.

    Each result's ``wall_seconds`` includes the shared extraction time, so ``scans_per_second`` is
    end to end for every filter. ``workers``: processes for the extraction (see
    :func:`extract_sequence`); ``align``, ``observer`` and ``motion_prior`` as in
    :func:`run_planar_slam`.
    """
    if ground_truth is None:
        ground_truth = dataset_ground_truth(dataset)
    t0 = time.perf_counter()
    sequence = extract_all(dataset, extractor, max_scans, progress, workers)
    t_extract = time.perf_counter() - t0
    results = []
    for name in filters:
        r = run_planar_slam(sequence, name, settings=settings, ground_truth=ground_truth,
                            progress=progress, description=description, align=align, observer=observer,
                            motion_prior=motion_prior)
        r.wall_seconds += t_extract
        results.append(r)
    return results
