"""One SLAM step (paper §3): the sequence every command drives, for points in 2D and planes in 3D.

:meth:`SlamStep.__call__` reads as the algorithm::

    predict(state, controls)                                  # eqs 22-23, one call per control
    predicted = predict_observations(state, measurements)     # ẑ_j, C = H P Hᵀ of the candidates
    association = associate(predicted, measurements)          # known ids, gated NN, JCBB, plane gating
    update(state, association, measurements)                  # eqs 24-25 on the matches
    new_ids = augment(state, association, measurements)       # eq 26 for the new landmarks
    manage_map(state, association, new_ids, measurements)     # e.g. the plane extents (eq 33)

The parts are the :class:`~sigmaslam.slam.engine.SlamEngine` (rule, motion, observation and
augmentation models, update policy: sequential or stacked, Joseph form), an associator
(:mod:`sigmaslam.slam.association`), the :class:`~sigmaslam.slam.observations.LandmarkKeys` of the
state, and optionally a map (anything with ``record(state, association, new_ids, measurements)``).

Timing and recovery are wrappers, not lines of the sequence: :func:`time_stages` wraps each stage
with a timer; a recovery policy (e.g. :class:`SlipRecovery`) wraps the localization stages (predict,
predict observations, associate) and may redo them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..filter import UpdateRecord
from .association import Association
from .engine import SlamEngine
from .observations import Control, LandmarkKeys, Measurements, PredictedObservations
from .state import SlamState

Array = NDArray[np.float64]

__all__ = ["STAGES", "SlamStep", "SlipRecovery", "StepOutcome", "time_stages"]

#: the stages of a step, in order
STAGES = ("predict", "predict_observations", "associate", "update", "augment", "manage_map")


@dataclass
class StepOutcome:
    """What one step did.

    Attributes:
        association: the decisions on the step's measurements (empty without measurements).
        records: one :class:`~sigmaslam.filter.UpdateRecord` per filter update performed.
        new_ids: ids of the landmarks the step created, in the order of ``association.new``.
        vehicle_prior: ``P_vv`` after the prediction, before the update (a copy; None when the step
            had no measurement).
        recovered: True when a recovery policy redid the localization stages.
        map_events: what the map stage reported (e.g. landmarks merged), one dict each.
    """

    association: Association
    records: list[UpdateRecord] = field(default_factory=list)
    new_ids: list[int] = field(default_factory=list)
    vehicle_prior: Array | None = None
    recovered: bool = False
    map_events: list[dict] = field(default_factory=list)

    @property
    def nis(self) -> float:
        """The step's NIS summed over its updates (NaN without updates)."""
        return float(sum(float(r.nis) for r in self.records)) if self.records else float("nan")

    @property
    def nis_dof(self) -> int:
        """Degrees of freedom of :attr:`nis` (the innovation components)."""
        return int(sum(int(np.shape(r.innovation)[-1]) for r in self.records))


class SlamStep:
    """Predict → predict observations → associate → update → augment → manage the map.

    Args:
        engine: the filter operations on the SLAM state (rule and models).
        associator: ``candidates(state, measurements) -> ids`` and
            ``__call__(predicted, measurements) -> Association``; ``uses_moments`` tells whether it
            needs ``ẑ`` and ``C``.
        keys: the landmark ids and their keys (shared with a :class:`KnownIds` associator).
        landmark_map: optional map bookkeeping with ``record(state, association, new_ids, measurements)``
            (which may return a list of events, e.g. merged landmarks).
        recovery: optional policy with ``wrap(step, locate) -> locate`` around the localization stages.
        update_policy: optional policy with ``wrap(step, update) -> update`` around the update stage
            (e.g. :class:`~sigmaslam.slam.degenerate.DoNoHarm`, which may turn matches into discards).
    """

    def __init__(self, engine: SlamEngine, associator, keys: LandmarkKeys | None = None,
                 landmark_map=None, recovery=None, update_policy=None):
        self.engine = engine
        self.associator = associator
        self.keys = keys if keys is not None else LandmarkKeys()
        self.landmark_map = landmark_map
        self.locate = recovery.wrap(self, self.locate) if recovery is not None else self.locate
        if update_policy is not None:
            self.update = update_policy.wrap(self, self.update)

    def __call__(self, state: SlamState, controls: Sequence[Control], measurements: Measurements | None
                 ) -> StepOutcome:
        """One step: the controls since the last step, then the step's measurements (may be None)."""
        association, recovered = self.locate(state, controls, measurements)
        if not association.decisions:  # nothing measured: the step was a prediction
            return StepOutcome(association, recovered=recovered)
        prior = np.array(state.vehicle_cov)
        records = self.update(state, association, measurements)                            # eqs 24-25
        new_ids = self.augment(state, association, measurements)                            # eq 26
        events = self.manage_map(state, association, new_ids, measurements)
        return StepOutcome(association, records, new_ids, prior, recovered, events)

    def locate(self, state: SlamState, controls: Sequence[Control], measurements: Measurements | None
               ) -> tuple[Association, bool]:
        """The localization stages: predict, predict the observations, associate."""
        self.predict(state, controls)                                                      # eqs 22-23
        if measurements is None or len(measurements) == 0:
            return Association(), False  # a fresh one: an outcome's association is the caller's
        predicted = self.predict_observations(state, measurements)
        return self.associate(predicted, measurements), False

    # ------------------------------------------------------------------ the stages
    def predict(self, state: SlamState, controls: Sequence[Control]) -> None:
        """Motion update (eqs 22-23) for each control in turn."""
        for c in controls:
            self.engine.predict(state, c.u, c.Q, additive_noise=c.additive_noise, motion=c.motion)

    def predict_observations(self, state: SlamState, measurements: Measurements) -> PredictedObservations:
        """The associator's candidates with, if it needs them, their linearized predicted
        observations ``ẑ`` and joint covariance ``C`` (:meth:`SlamEngine.predict_observations`)."""
        if not self.associator.uses_moments:  # nothing to predict (known ids, not gated)
            return PredictedObservations([])
        ids = self.associator.candidates(state, measurements)
        vehicle = np.array(state.vehicle)
        vehicle_cov = np.array(state.vehicle_cov)
        if not ids:
            k = self.engine.observation.measurement_size
            n_m = self.engine.observation.landmark_size
            return PredictedObservations([], np.zeros((0, k)), np.zeros((0, 0)), np.zeros((0, n_m)), vehicle,
                                         vehicle_cov)
        zhat, C = self.engine.predict_observations(state, ids)
        landmarks = np.array([state.x[state.landmark_slice(lid)] for lid in ids])
        return PredictedObservations(ids, zhat, C, landmarks, vehicle, vehicle_cov)

    def associate(self, predicted: PredictedObservations, measurements: Measurements) -> Association:
        """One decision per measurement (see :mod:`sigmaslam.slam.association`)."""
        return self.associator(predicted, measurements)

    def update(self, state: SlamState, association: Association, measurements: Measurements | None
               ) -> list[UpdateRecord]:
        """Measurement update (eqs 24-25) with the matched measurements."""
        matches = association.matches
        if not matches:
            return []
        z, R = measurements.select([i for i, _ in matches])
        _, records = self.engine.update(state, [lid for _, lid in matches], z, R)
        return records

    def augment(self, state: SlamState, association: Association, measurements: Measurements | None
                ) -> list[int]:
        """State augmentation (eq 26) with the new measurements; returns the new landmark ids."""
        new = association.new
        if not new:
            return []
        keys = [None] * len(new) if measurements.keys is None else [measurements.keys[i] for i in new]
        ids = self.keys.allocate(keys)
        z, R = measurements.select(new)
        self.engine.augment(state, ids, z, R)
        return ids

    def manage_map(self, state: SlamState, association: Association, new_ids: list[int],
                   measurements: Measurements | None) -> list[dict]:
        """The map's bookkeeping of the step (nothing without a map); returns the map's events."""
        if self.landmark_map is None or measurements is None:
            return []
        return list(self.landmark_map.record(state, association, new_ids, measurements) or [])


# ---------------------------------------------------------------------- wrappers


def time_stages(step: SlamStep, seconds: dict[str, float]) -> SlamStep:
    """Wrap every stage of ``step`` so that each call adds its wall time to ``seconds[stage]``.
    Returns the same step."""
    for name in STAGES:
        setattr(step, name, _timed(getattr(step, name), name, seconds))
    return step


def _timed(fn: Callable, name: str, seconds: dict[str, float]) -> Callable:
    def timed(*args):
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            seconds[name] = seconds.get(name, 0.0) + time.perf_counter() - t0

    return timed


class SlipRecovery:
    """Redo the localization of a step whose prediction lost the map (an odometry slip).

    The step is *lost* when at least ``min_failed`` measurements fell outside the gate of every
    candidate although candidates were in view, and no more measurements matched than failed: the
    signature of a heavy-tailed odometry error that the Gaussian ``Q`` does not cover, not of new
    landmarks. The prediction is then undone (the vehicle rows and columns, O(n), in partial mode; the
    whole state in full mode) and redone with every ``Q`` scaled by ``inflation²``, and the
    measurements are associated again.

    With ``partial``, a *partial slip* — at least ``min_failed`` failed measurements but more matched
    ones (a slip that leaves some planes inside their gates, which then pull the pose) — is also
    retried with the wider ``Q``, and the retry is kept only if it matches at least ``min_failed``
    more measurements than the first localization (it found again what the slip lost, not one
    plane that the wider gates happen to admit); otherwise the first prediction and association are
    restored.
    """

    def __init__(self, inflation: float = 10.0, min_failed: int = 2, partial: bool = True):
        self.inflation = inflation
        self.min_failed = min_failed
        self.partial = partial

    @staticmethod
    def failed(association: Association) -> int:
        """Measurements that missed the gate of every candidate although candidates were in view."""
        return sum(1 for d in association.decisions
                   if d.kind in ("new", "discard") and d.reason != "no landmark in view"
                   and d.mahalanobis2 is not None)

    def lost(self, association: Association) -> bool:
        failed = self.failed(association)
        return failed >= self.min_failed and len(association.matches) <= failed

    def wrap(self, step: SlamStep, locate: Callable) -> Callable:
        partial = step.engine.mode == "partial"

        def recovering(state: SlamState, controls: Sequence[Control], measurements: Measurements | None):
            snapshot = _Snapshot(state, partial) if controls else None
            association, _ = locate(state, controls, measurements)
            if snapshot is None or self.failed(association) < self.min_failed:
                return association, False
            lost = self.lost(association)
            if not lost and not self.partial:
                return association, False
            first = None if lost else _Snapshot(state, partial)  # a partial slip: keep the better
            snapshot.restore(state)
            wider = [Control(c.u, np.asarray(c.Q) * self.inflation**2, c.motion, c.additive_noise)
                     for c in controls]
            retried, _ = locate(state, wider, measurements)
            if first is not None and len(retried.matches) < len(association.matches) + self.min_failed:
                first.restore(state)
                return association, False
            return retried, True

        return recovering


class _Snapshot:
    """What a prediction changes, kept to undo it: the vehicle mean and the vehicle rows of ``P``
    (a partial-mode prediction changes nothing else), or the whole state in full mode."""

    def __init__(self, state: SlamState, vehicle_only: bool):
        self.rows = state.vehicle_size if vehicle_only else state.dim  # of x
        self.tangent_rows = state.vehicle_tangent_size if vehicle_only else state.tangent_dim  # of P
        self.x = np.array(state.x[..., : self.rows])
        self.P_rows = np.array(state.P[..., : self.tangent_rows, :])
        self.P_columns = np.array(state.P[..., :, : self.tangent_rows])

    def restore(self, state: SlamState) -> None:
        r = self.tangent_rows
        state.x[..., : self.rows] = self.x
        state.P[..., :r, :] = self.P_rows
        state.P[..., :, :r] = self.P_columns
