"""The SLAM runs of a Monte Carlo chunk: the simulator's controls and measurements through the SLAM step.

Known association: the true path, and so the order in which landmarks appear, is the same in every
run, so all runs of a chunk advance in lock-step as **one batched state** (batch axis ``B`` = runs of
the chunk) through :class:`~sigmaslam.slam.step.SlamStep`. Data-driven association (``nn``,
``jcbb``) runs each run on its own state, with its own random stream.

The stochastic rule of a chunk draws from ``SeedSequence(seed, spawn_key=(1, filter code, first run))``
(data-driven: the run's own index): the same settings give the same numbers however the chunks are
scheduled or resumed. Run ``i`` of every filter sees the identical simulated noise
(:func:`~sigmaslam.sim.simulator.run_noise`).
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import NDArray

from ..errors import ParameterError
from ..eval.metrics import nees
from ..filter import CovarianceHealth
from ..gaussian import RULE_NAMES, make_rule
from ..geometry import wrap_angle
from ..slam.association import ASSOCIATIONS, GatedAssociator, KnownIds
from ..slam.engine import MODES, SlamEngine
from ..slam.models2d import Bicycle, RangeBearing, RangeBearingInverse
from ..slam.observations import Control, LandmarkKeys, Measurements
from ..slam.state import SlamState
from ..slam.step import SlamStep
from .chunks import ChunkResult, ChunkTask
from .simulator import measurements, noisy_controls, run_noise

Array = NDArray[np.float64]

__all__ = ["run_chunk"]

_FILTER_CODE = {name: i for i, name in enumerate(RULE_NAMES)}


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Run one chunk (batched for known association, run by run otherwise)."""
    if task.mode not in MODES:
        raise ParameterError(f"unknown mode {task.mode!r}: choose {' or '.join(MODES)}")
    if task.association not in ASSOCIATIONS:
        choices = ", ".join(ASSOCIATIONS)
        raise ParameterError(f"unknown association {task.association!r}: choose one of {choices}")
    c0 = time.process_time()
    result = _run_known(task) if task.association == "known" else _run_data_driven(task)
    result.cpu_seconds = time.process_time() - c0
    return result


def _rule(task: ChunkTask, first_run: int):
    """The chunk's rule; the stochastic rule draws from its own stream for (seed, filter, first run)."""
    code = _FILTER_CODE.get(task.filter, 99)
    rng = np.random.default_rng(np.random.SeedSequence(task.seed, spawn_key=(1, code, first_run)))
    return make_rule(task.filter, rng=rng)


def _engine(task: ChunkTask, health: CovarianceHealth, first_run: int) -> SlamEngine:
    vehicle = Bicycle(wheelbase=task.config.wheelbase, dt=task.config.dt)
    return SlamEngine(_rule(task, first_run), vehicle, RangeBearing(), RangeBearingInverse(), mode=task.mode,
                      health=health)


def _drive(step: SlamStep, state: SlamState, task: ChunkTask, runs: list[int], on_outcome=None
           ) -> tuple[Array, Array]:
    """Every control step of the true path through ``step``; observations where the path has them
    (with their true landmark as the key when the step associates by known ids).

    Returns the vehicle estimates ``(B, N + 1, 3)`` and their covariances ``(B, N + 1, 3, 3)`` (batched
    state) or ``(N + 1, 3)`` and ``(N + 1, 3, 3)``. ``on_outcome(true_ids, outcome)`` sees every step
    with measurements.
    """
    cfg, path = task.config, task.path
    noise = run_noise(path, task.seed, runs)
    controls = noisy_controls(path, noise, cfg)
    batched = state.batch_size is not None
    if not batched:
        controls = controls[0]
    N = path.n_steps
    Q, R = cfg.Q, cfg.R  # built once: the properties make a new matrix per call
    est = np.empty((*state.x.shape[:-1], N + 1, 3))
    Pvv = np.empty((*state.x.shape[:-1], N + 1, 3, 3))
    est[..., 0, :], Pvv[..., 0, :, :] = state.x[..., :3], state.P[..., :3, :3]
    scans = {int(k): s for s, k in enumerate(path.observation_steps)}
    keyed = isinstance(step.associator, KnownIds)
    for k in range(1, N + 1):
        s = scans.get(k)
        meas = None
        if s is not None:
            true_ids, z = measurements(path, noise, cfg, s)  # range-bearing, eq 28, same ids in every run
            meas = Measurements(z if batched else z[0], R,
                                keys=[int(i) for i in true_ids] if keyed else None)
        outcome = step(state, [Control(controls[..., k - 1, :], Q)], meas)  # eq 27, eqs 24-26
        if meas is not None and on_outcome is not None:
            on_outcome(true_ids, outcome)
        est[..., k, :] = state.x[..., :3]
        Pvv[..., k, :, :] = state.P[..., :3, :3]
    return est, Pvv


def _run_known(task: ChunkTask) -> ChunkResult:
    """All runs of the chunk as one batched state, landmark ids known (the true landmark index)."""
    t0 = time.perf_counter()
    B, cfg = len(task.runs), task.config
    health = CovarianceHealth()
    keys = LandmarkKeys()
    step = SlamStep(_engine(task, health, task.runs[0]), KnownIds(keys), keys)
    state = SlamState.initial(np.tile(task.sim_map.start, (B, 1)),
                              np.tile(np.eye(3) * cfg.initial_sigma**2, (B, 1, 1)))
    est, Pvv = _drive(step, state, task, task.runs)
    pe, he, ne = _errors(est, Pvv, task.path.poses)
    owner = {lid: int(key) for lid, key in enumerate(keys.keys)}
    means, covs = _landmark_estimates(state, owner, len(task.sim_map.landmarks))
    return ChunkResult(task.filter, np.asarray(task.runs, dtype=np.int64), pe, he, ne, est.astype(np.float32),
                       means, covs, _map_error(means, task.sim_map.landmarks), time.perf_counter() - t0,
                       task.path.n_steps, health.repairs)


def _run_single(task: ChunkTask, run: int, health: CovarianceHealth) -> dict:
    """One run with data-driven association (nearest neighbour or JCBB) on its own state."""
    cfg = task.config
    reach = cfg.max_range + 5.0 * cfg.sigma_range
    associator = GatedAssociator(task.association, RangeBearing().residual, reach=reach)
    step = SlamStep(_engine(task, health, run), associator)
    state = SlamState.initial(task.sim_map.start.copy(), np.eye(3) * cfg.initial_sigma**2)
    owner: dict[int, int] = {}  # estimated landmark id -> true landmark that created it
    tally = {"pairings": 0, "wrong": 0}

    def score(true_ids, outcome) -> None:
        a = outcome.association
        tally["pairings"] += len(a.matches)
        tally["wrong"] += sum(owner[lid] != int(true_ids[i]) for i, lid in a.matches)
        owner.update({lid: int(true_ids[i]) for i, lid in zip(a.new, outcome.new_ids)})

    est, Pvv = _drive(step, state, task, [run], on_outcome=score)
    # several estimated landmarks may come from one true landmark: keep the first (oldest) one
    first: dict[int, int] = {}
    for lid in sorted(owner):
        first.setdefault(owner[lid], lid)
    owner_first = {lid: j for j, lid in first.items()}
    means, covs = _landmark_estimates(state, owner_first, len(task.sim_map.landmarks))
    return {"est": est, "Pvv": Pvv, "means": means[0], "covs": covs[0], **tally, "created": len(step.keys)}


def _run_data_driven(task: ChunkTask) -> ChunkResult:
    """The runs of the chunk one after another, each with nearest-neighbour or JCBB association."""
    t0 = time.perf_counter()
    health = CovarianceHealth()
    # each run gets its own engine and random stream: results do not depend on the chunking
    outs = [_run_single(task, run, health) for run in task.runs]
    est = np.stack([o["est"] for o in outs])
    pe, he, ne = _errors(est, np.stack([o["Pvv"] for o in outs]), task.path.poses)
    means = np.stack([o["means"] for o in outs])
    return ChunkResult(
        task.filter, np.asarray(task.runs, dtype=np.int64), pe, he, ne, est.astype(np.float32), means,
        np.stack([o["covs"] for o in outs]), _map_error(means, task.sim_map.landmarks),
        time.perf_counter() - t0, task.path.n_steps, health.repairs,
        np.array([o["pairings"] for o in outs], dtype=np.int64),
        np.array([o["wrong"] for o in outs], dtype=np.int64),
        created=np.array([o["created"] for o in outs], dtype=np.int64),
    )


# --------------------------------------------------------------------------- errors of a run


def _vehicle_nees(est: Array, truth: Array, P: Array) -> Array:
    """Vehicle NEES (heading wrapped) by :func:`sigmaslam.eval.metrics.nees`; NaN where ``P`` is not PD."""
    try:
        return nees(est, truth, P, angle_indices=(2,))
    except ParameterError:  # a rare non-PD step must not end a whole study
        ok = np.linalg.eigvalsh(0.5 * (P + np.swapaxes(P, -1, -2)))[..., 0] > 0
        safe = np.where(ok[..., None, None], P, np.eye(3))
        return np.where(ok, nees(est, truth, safe, angle_indices=(2,)), np.nan)


def _errors(est: Array, Pvv: Array, truth: Array) -> tuple[Array, Array, Array]:
    """Position error norm, absolute heading error and NEES of estimates ``(B, T, 3)``."""
    err = est - truth[None]
    err[..., 2] = wrap_angle(err[..., 2])
    return np.hypot(err[..., 0], err[..., 1]), np.abs(err[..., 2]), _vehicle_nees(est, truth[None], Pvv)


def _landmark_estimates(state: SlamState, owner: dict[int, int], n_true: int) -> tuple[Array, Array]:
    """Means and covariances of the landmarks ``owner`` (state id → true landmark index), by true
    landmark (NaN where unmapped), batched ``(B, …)``."""
    x = np.atleast_2d(state.x)
    P = state.P if state.P.ndim == 3 else state.P[None]
    B = x.shape[0]
    means = np.full((B, n_true, 2), np.nan)
    covs = np.full((B, n_true, 2, 2), np.nan)
    for lid, j in owner.items():
        sl = state.landmark_slice(lid)
        means[:, j] = x[:, sl]
        covs[:, j] = P[:, sl, sl]
    return means, covs


def _map_error(means: Array, true_landmarks: Array) -> Array:
    """Mean ‖x̂_m − x_m‖ over the mapped landmarks of each run (NaN if none was mapped)."""
    d = np.linalg.norm(means - true_landmarks[None], axis=-1)
    mapped = np.isfinite(d)
    count = mapped.sum(axis=1)
    return np.where(count > 0, np.where(mapped, d, 0.0).sum(axis=1) / np.maximum(count, 1), np.nan)
