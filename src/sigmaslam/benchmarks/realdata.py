"""Benchmark ``realdata``: the filters on UTIAS MRCLAM dataset 7 against a robust batch smoother.

The acceptance of the real-data issue, measured in one command:

1. **Calibration on robot 2 only** (:func:`~sigmaslam.eval.calibration.calibrate_with_truth`: the
   held-command error density against the Vicon truth over :data:`CALIBRATION_WINDOW` = 5 s
   windows, the range-bearing residuals against the true landmarks, trimmed robust σ; the
   configuration ``bench/realdata/mrclam7-r2-w5.toml``). Nothing is fitted on robots 1, 3, 4, 5.
2. **Per robot 1, 3, 4, 5**, with that noise and the filter's Huber update
   (``robust_loss = "huber"``): RSPKF and EKF with known ids, RSPKF with JCBB (no ids). Per run:
   ATE (position RMSE at every truth time, no alignment), NEES time average (3 dof), the fraction
   of updated time stamps whose NIS is inside its 95 % χ² bound, and whether the NIS divergence
   check (:func:`~sigmaslam.eval.consistency.nis_consistency`) fired.
3. **The robust batch smoother of the same log**: the problem of
   :func:`~sigmaslam.reference.log2d.log_problem` (the filter's own motion steps and observations,
   the log's ids), range-bearing factors with GTSAM's Huber M-estimator, k = 1.345 σ
   (:class:`~sigmaslam.reference.smoother.RobustKernel`), Levenberg-Marquardt from the RSPKF's
   estimate; its ATE at the same truth times. Twice: with the filter's own (calibrated) noise, and
   with the *a-priori* noise, :data:`A_PRIORI_NOISE`, the hand-set values the logs were run with
   before any calibration (the issue's line reads "noise calibrated on robot 2 … each ATE ≤ a
   robust batch smoother of the same log with the a-priori noise"; the table checks both readings).

With :data:`ODOMETRY_BIAS` the filters also estimate a turn-rate bias b_ω in the vehicle state
(:class:`~sigmaslam.slam.models2d.BiasedUnicycle`; prior and random walk calibrated on robot 2 by
:func:`~sigmaslam.eval.calibration.turn_rate_bias`); the smoother keeps the unbiased motion model
of the a-priori noise. ``bench/realdata/bias_ab.py`` runs one robot with and without it.

Lines checked (the issue's): RSPKF ATE ≤ smoother ATE (each reading); JCBB ATE ≤ 1.15 × known-id
ATE; NIS inside ≥ 90 %; the divergence check silent.

The data folder is ``$SIGMASLAM_SHARED/data/utias-mrclam-ds7`` when that variable is set, else
``../shared/data/utias-mrclam-ds7`` beside the repository; without it the benchmark returns one
line saying it was skipped. ``quick``: the first :data:`QUICK_SECONDS` of every test robot's log
(the calibration always uses all of robot 2's), a smoke run of a few CPU minutes; the full logs
(≈ 115 000 time stamps per robot) take about a quarter of an hour of CPU. The robots run in
parallel processes (at most the machine's cores).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..datasets.log2d import Log2D
from ..datasets.mrclam import is_mrclam_folder, read_mrclam
from ..errors import MissingExtraError
from ..eval.calibration import Calibration, calibrate_with_truth
from ..pipeline.calibrate2d import nis_inside, slice_log
from ..pipeline.slam2d import Slam2DResult, Slam2DSettings, run_slam2d
from ..pipeline.slam2d_metrics import evaluate_slam2d
from ..reference import log_problem, pose2_errors, solve_2d
from ..reference.smoother import RobustKernel, gtsam_module

DATA_ENV = "SIGMASLAM_SHARED"
DATASET = "utias-mrclam-ds7"
CALIBRATION_ROBOT = 2
TEST_ROBOTS = (1, 3, 4, 5)
#: length of the logs in the quick run, seconds from each log's start
QUICK_SECONDS = 120.0
#: the issue's lines
JCBB_FACTOR = 1.15
NIS_INSIDE_GOAL = 0.90
#: the smoother's M-estimator (the standard Huber constant)
SMOOTHER_KERNEL = RobustKernel("huber", 1.345)
#: the a-priori noise of the MRCLAM logs: the hand-set values per integration step they were run
#: with before calibration (control σ 0.1 m/s, 0.5 rad/s; range σ 0.2 m, bearing σ 0.03 rad)
A_PRIORI_NOISE = {"control_noise": [0.1, 0.5], "observation_noise": [0.2, 0.03], "control_unit": "step"}
#: the filter settings besides the noise (known ids / JCBB and the filter are set per run)
BASE = Slam2DSettings(filter="rspkf", robust_loss="huber", control_unit="density", seed=0)


def mrclam_folder() -> Path | None:
    """The MRCLAM dataset 7 folder (``$SIGMASLAM_SHARED/data/…`` or ``../shared/data/…`` beside the
    repository), or ``None`` when it is not there."""
    env = os.environ.get(DATA_ENV)
    root = Path(env) if env else Path(__file__).resolve().parents[4] / "shared"
    folder = root / "data" / DATASET
    return folder if is_mrclam_folder(folder) else None


def _prefix(log: Log2D, seconds: float | None) -> Log2D:
    if seconds is None:
        return log
    t0 = min(float(a[0]) for a in (log.odometry_t, log.observation_t, log.truth_t) if a.size)
    return slice_log(log, t0 + seconds)


#: the window of the held-command calibration (``sigmaslam calibrate --window``), seconds: robot 2's
#: whiteness check shows the error density growing with the window up to about 5 s (it is not
#: white), so the density at 5 s is the one of the drift the filter integrates between sightings;
#: on robot 2 it also brings the NIS inside its band from 88.9 % (1 s) to 91.5 % (docs/benchmarks.md)
CALIBRATION_WINDOW = 5.0


#: estimate the turn-rate bias b_ω online (its prior and random walk calibrated on robot 2,
#: :func:`~sigmaslam.eval.calibration.turn_rate_bias`; docs/benchmarks.md, "Odometry bias states")
ODOMETRY_BIAS = False


def calibrate(folder: Path, window: float = CALIBRATION_WINDOW,
              bias: bool = ODOMETRY_BIAS) -> tuple[Slam2DSettings, Calibration]:
    """The noise of robot 2 against its truth, as the benchmark's settings (:data:`BASE` + noise, and
    with ``bias`` the turn-rate bias state with robot 2's prior and random-walk density)."""
    log = read_mrclam(folder, CALIBRATION_ROBOT)
    cal = calibrate_with_truth(log, window=window)
    b = cal.details["turn_rate_bias"]
    return replace(BASE, control_noise=tuple(cal.control), observation_noise=tuple(cal.observation),
                   control_unit=cal.control_unit, turn_rate_bias=bias, turn_rate_bias_mean=b["mean"],
                   turn_rate_bias_sigma=b["sigma"], turn_rate_bias_density=b["density"]), cal


def _filter_row(log: Log2D, result: Slam2DResult) -> dict:
    m = evaluate_slam2d(log, result)
    return {"ate": float(m["ate_rmse"]), "nees": float(m["nees"]["time_average"]),
            "nis_inside": nis_inside(result.consistency), "diverged": bool(result.consistency["diverged"]),
            "seconds": result.runtime}


def smoother_ate(log: Log2D, result: Slam2DResult, kernel: RobustKernel | None = SMOOTHER_KERNEL,
                 noise: dict | None = None) -> dict:
    """The (robust) batch smoother of ``log`` with ``result``'s noise (``noise``: these settings
    instead, e.g. :data:`A_PRIORI_NOISE`) and known ids, from ``result``'s estimate."""
    landmarks = dict(zip(result.landmark_ids, result.landmarks))
    settings = {**result.settings, **(noise or {})}
    problem = log_problem(log, settings, result.times, result.poses, landmarks, "filter")
    batch = solve_2d(problem, "batch", robust=kernel)
    idx = np.searchsorted(result.times, log.truth_t) + 1  # pose index of each truth time
    err = pose2_errors(batch.poses[idx], log.truth_pose)
    return {"ate": float(err["position_error"]["rmse"]), "seconds": batch.seconds,
            "iterations": batch.iterations}


def run_robot(folder: Path, robot: int, settings: Slam2DSettings, seconds: float | None = None,
              smoother: bool = True, ekf: bool = True) -> dict:
    """All runs of one robot: RSPKF / EKF (unless ``ekf`` is false: ``None``) with known ids, RSPKF
    with JCBB, the robust smoother with the run's and with the a-priori noise; with a turn-rate bias
    state, its final estimate and σ."""
    log = _prefix(read_mrclam(folder, robot), seconds)
    row: dict = {"robot": robot, "n_steps": None}
    rs = run_slam2d(log, replace(settings, filter="rspkf", association="known"))
    row["n_steps"] = int(rs.times.size)
    row["rspkf"] = _filter_row(log, rs)
    row["ekf"] = (_filter_row(log, run_slam2d(log, replace(settings, filter="ekf", association="known")))
                  if ekf else None)
    if rs.bias.size:
        row["bias_final"] = [float(rs.bias[-1, 0]), float(rs.bias_sigma[-1, 0])]
    jcbb = run_slam2d(log, replace(settings, filter="rspkf", association="jcbb"))
    row["rspkf_jcbb"] = _filter_row(log, jcbb)
    row["smoother"] = smoother_ate(log, rs) if smoother else None
    row["smoother_a_priori"] = smoother_ate(log, rs, noise=A_PRIORI_NOISE) if smoother else None
    return row


def _verdict(ok: bool) -> str:
    return "yes" if ok else "**no**"


def markdown(rows: list[dict], settings: Slam2DSettings, title: str) -> str:
    """The table and the check of each line of the acceptance."""
    head = ["robot", "steps", "RSPKF ATE [m]", "smoother ATE [m]", "ratio RSPKF / smoother",
            "smoother ATE, a-priori noise [m]", "ratio", "EKF ATE [m]",
            "RSPKF-JCBB ATE [m]", "JCBB / known", "NIS inside (RSPKF / EKF / JCBB)", "NEES (RSPKF / EKF)",
            "divergence fired (RSPKF / EKF / JCBB)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    checks = []
    for r in rows:
        rs, ek, jc, sm = r["rspkf"], r["ekf"], r["rspkf_jcbb"], r["smoother"]
        sa = r.get("smoother_a_priori")
        ratio = rs["ate"] / sm["ate"] if sm else float("nan")
        ratio_a = rs["ate"] / sa["ate"] if sa else float("nan")
        jk = jc["ate"] / rs["ate"]
        pct = "/".join("–" if x["nis_inside"] is None else f"{100 * x['nis_inside']:.0f}%"
                       for x in (rs, ek, jc))
        fired = "/".join("yes" if x["diverged"] else "no" for x in (rs, ek, jc))
        lines.append("| " + " | ".join([
            str(r["robot"]), str(r["n_steps"]), f"{rs['ate']:.3f}", "–" if not sm else f"{sm['ate']:.3f}",
            f"{ratio:.2f}", "–" if not sa else f"{sa['ate']:.3f}", f"{ratio_a:.2f}", f"{ek['ate']:.3f}",
            f"{jc['ate']:.3f}", f"{jk:.2f}", pct,
            f"{rs['nees']:.1f} / {ek['nees']:.1f}", fired]) + " |")
        checks.append((r["robot"], ratio <= 1.0, ratio_a <= 1.0, jk <= JCBB_FACTOR,
                       rs["nis_inside"] is not None and rs["nis_inside"] >= NIS_INSIDE_GOAL,
                       not (rs["diverged"] or jc["diverged"])))
    noise = (f"noise calibrated on robot {CALIBRATION_ROBOT}: control σ = "
             + ", ".join(f"{v:.4g}" for v in settings.control_noise)
             + f" ({settings.control_unit}), observation σ = "
             + ", ".join(f"{v:.4g}" for v in settings.observation_noise)
             + f"; filter update {settings.robust_loss or 'gaussian'}; smoother {SMOOTHER_KERNEL.kind} "
             f"k = {SMOOTHER_KERNEL.threshold} σ; a-priori noise (per step): control σ = "
             + ", ".join(f"{v:.4g}" for v in A_PRIORI_NOISE["control_noise"]) + ", observation σ = "
             + ", ".join(f"{v:.4g}" for v in A_PRIORI_NOISE["observation_noise"]))
    text = f"{title}\n\n{noise}\n\n" + "\n".join(lines) + "\n\n"
    text += ("| robot | RSPKF ATE ≤ smoother (its noise) | RSPKF ATE ≤ smoother (a-priori noise) "
             "| JCBB ≤ 1.15 × known | NIS inside ≥ 90 % | divergence silent |\n|---|---|---|---|---|---|\n")
    for robot, *ok in checks:
        text += f"| {robot} | " + " | ".join(_verdict(o) for o in ok) + " |\n"
    return text


def run(quick: bool = False) -> str:
    """Run the benchmark (see the module docstring) and return its Markdown."""
    folder = mrclam_folder()
    if folder is None:
        return (f"### realdata: skipped (no {DATASET} folder under ${DATA_ENV}/data or ../shared/data "
                "beside the repository)\n")
    try:
        gtsam_module()
        smoother = True
    except MissingExtraError:
        smoother = False
    seconds = QUICK_SECONDS if quick else None
    started = time.perf_counter()
    settings, _ = calibrate(folder)
    workers = max(1, min(len(TEST_ROBOTS), os.cpu_count() or 1))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_robot, folder, r, settings, seconds, smoother) for r in TEST_ROBOTS]
        rows = [f.result() for f in futures]
    span = f"first {QUICK_SECONDS:.0f} s of each log (quick)" if quick else "full logs"
    title = f"### realdata: UTIAS MRCLAM dataset 7, {span}"
    text = markdown(rows, settings, title)
    if not smoother:
        text += "\n(GTSAM is not installed: no smoother column; pip install 'sigmaslam[gtsam]')\n"
    cpu = sum(r[k]["seconds"] for r in rows for k in ("rspkf", "ekf", "rspkf_jcbb"))
    cpu += sum(r[k]["seconds"] for r in rows for k in ("smoother", "smoother_a_priori") if r.get(k))
    return text + (f"\nWall time {time.perf_counter() - started:.0f} s with {workers} worker processes; "
                   f"filter and smoother time summed over the runs {cpu:.0f} s.\n")
