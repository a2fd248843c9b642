"""Benchmark of 2D SLAM: time per measurement update and per prediction at 50, 200 and 1000
landmarks, partial-state (O(n²) update, O(n) prediction) against full-state (the paper's literal
form), for the EKF and the sigma-point rules, and the Monte Carlo study's batching.

The state is a realistic SLAM state (vehicle + landmarks in a ring around it, covariance with full
vehicle-landmark and landmark-landmark correlation, as SLAM produces); each timed update observes
one landmark with the range-bearing model (eq 28), each prediction uses the bicycle (eq 27).
Every number is the best of a few repeats; ratios are of timings taken in the same process.
"""

from __future__ import annotations

import itertools

import numpy as np

from ..gaussian import make_rule
from ..slam.engine import SlamEngine
from ..slam.models2d import Bicycle, RangeBearing, RangeBearingInverse
from ..slam.state import SlamState
from .timing import best_of

R = np.diag([1.0, np.radians(1.0) ** 2])
Q = np.diag([1.0, np.radians(1.0) ** 2])


def slam_state(n_landmarks: int, seed: int = 0) -> SlamState:
    """Vehicle at the origin and ``n_landmarks`` on a ring, with a correlated SLAM-like covariance.

    ``P = J D Jᵀ`` with every landmark tied to the vehicle (as range-bearing initialization does)
    plus independent landmark noise: positive definite and dense.
    """
    rng = np.random.default_rng(seed)
    ang = np.linspace(0.0, 2 * np.pi, n_landmarks, endpoint=False)
    rad = 10.0 + 20.0 * rng.random(n_landmarks)
    lms = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    n = 3 + 2 * n_landmarks
    x = np.concatenate([[0.0, 0.0, 0.1], lms.ravel()])
    J = np.zeros((n, 3))
    J[:3] = np.eye(3)
    J[3::2, 0] = 1.0
    J[4::2, 1] = 1.0
    J[3::2, 2] = -lms[:, 1]
    J[4::2, 2] = lms[:, 0]
    Pv = np.diag([0.5, 0.5, np.radians(2.0) ** 2])
    P = J @ Pv @ J.T
    P[3:, 3:] += np.eye(n - 3) * 0.3
    state = SlamState(x, P, vehicle_size=3)
    for j in range(n_landmarks):
        state._slices[j] = slice(3 + 2 * j, 5 + 2 * j)
    return state


def _engine(rule_name: str, mode: str) -> SlamEngine:
    return SlamEngine(make_rule(rule_name, rng=np.random.default_rng(1)), Bicycle(), RangeBearing(),
                      RangeBearingInverse(), mode=mode)


def time_update(rule_name: str, mode: str, n_landmarks: int, repeat: int, number: int) -> float:
    """Seconds per single-landmark update."""
    state = slam_state(n_landmarks)
    engine = _engine(rule_name, mode)
    h = RangeBearing()
    lid = n_landmarks // 3
    z = h(state.x[:3], state.landmark(lid)) + np.array([0.3, 0.01])

    def step() -> None:
        engine.update(state, [lid], z, R)

    return best_of(step, repeat, number)


def time_predict(rule_name: str, mode: str, n_landmarks: int, repeat: int, number: int) -> float:
    """Seconds per prediction."""
    state = slam_state(n_landmarks)
    engine = _engine(rule_name, mode)
    u = np.array([2.0, 0.05])

    def step() -> None:
        engine.predict(state, u, Q)

    return best_of(step, repeat, number)


def _fmt(sec: float) -> str:
    return f"{sec * 1e3:.3f}" if sec < 1.0 else f"{sec * 1e3:.0f}"


def run(quick: bool = False) -> str:
    """Markdown tables: per-update and per-prediction time, partial vs full and vs EKF."""
    sizes = [20, 50] if quick else [50, 200, 1000]
    rules = ["ekf", "ukf", "rspkf"]
    lines = ["## slam2d: update and prediction cost, partial vs full state", "",
             "One range-bearing update of one landmark (eq 28) / one bicycle prediction (eq 27) on a "
             "dense SLAM covariance; times in ms (best of repeats). The full-state RSPKF is skipped at "
             "1000 landmarks: its N_max·2n = 40,000 points of dimension n = 2003 need 640 MB per call.", "",
             "| landmarks | n | rule | update partial | update full | full / partial | "
             "predict partial | predict full | full / partial | step (predict + update) full / partial | "
             "update vs EKF (partial) |",
             "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    partial_times: dict[str, dict[int, float]] = {r: {} for r in rules}
    for n_lm in sizes:
        n = 3 + 2 * n_lm
        big = n_lm >= 1000
        ekf_partial = np.nan
        for rule_name in rules:
            reps = 3 if quick else 7
            up = time_update(rule_name, "partial", n_lm, reps, 5)
            pp = time_predict(rule_name, "partial", n_lm, reps, 20)
            if big and rule_name == "rspkf":
                uf = pf = np.nan
            else:
                uf = time_update(rule_name, "full", n_lm, 1 if big else 3, 1 if big else 2)
                pf = time_predict(rule_name, "full", n_lm, 1 if big else 3, 1 if big else 2)
            partial_times[rule_name][n_lm] = up
            if rule_name == "ekf":
                ekf_partial = up

            def cell(t: float) -> str:
                return "skipped" if not np.isfinite(t) else _fmt(t)

            def ratio(a: float, b: float) -> str:
                if not np.isfinite(a):
                    return "–"
                return f"{a / b:.1f}×" if a / b < 10 else f"{a / b:.0f}×"

            lines.append(f"| {n_lm} | {n} | {rule_name} | {_fmt(up)} | {cell(uf)} | {ratio(uf, up)} | "
                         f"{_fmt(pp)} | {cell(pf)} | {ratio(pf, pp)} | {ratio(pf + uf, pp + up)} | "
                         f"{up / ekf_partial:.1f}× |")
    lines += ["", "Growth of the partial-state update with the state size (O(n²) predicts the n² ratio):",
              "",
              "| rule | " + " | ".join(f"{a} → {b} landmarks" for a, b in itertools.pairwise(sizes)) + " |",
              "|---|" + "---:|" * (len(sizes) - 1)]
    for rule_name in rules:
        t = partial_times[rule_name]
        cells = []
        for a, b in itertools.pairwise(sizes):
            na, nb = 3 + 2 * a, 3 + 2 * b
            cells.append(f"{t[b] / t[a]:.1f}× (n² ratio {(nb / na) ** 2:.1f}×)")
        lines.append(f"| {rule_name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
