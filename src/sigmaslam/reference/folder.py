"""The reference for a finished run folder: load it, solve, compare, write ``RUN_DIR/reference/``.

A planar run folder (``sigmaslam run``: ``run.json``, ``states.npz``, ``map.json``,
``associations.jsonl``, ``groundtruth.tum``) is re-joined with its dataset: plane extraction is
deterministic, so the planes of every scan are extracted again with the default extractor (as the
run did) and matched to the association log by scan and measurement index; a mismatch in the
number of planes per scan is an error, not a silent misalignment. A 2D log run folder
(``sigmaslam slam2d``: ``settings.json``, ``trajectory.tum``, ``map.json``) is re-joined with its
log.

Written (atomically): ``RUN_DIR/reference/`` with ``trajectory.tum`` (batch, filter association),
``map.json``, ``trajectory_isam2.tum`` and ``trajectory_isam2_online.tum`` (``incremental``),
``trajectory_true_association.tum`` and ``map_true_association.json`` (``true_association``), and
``reference.json``; the same summary is added to ``RUN_DIR/metrics.json`` under ``"reference"``
(the file is rewritten through a temporary file and a rename) when the run has one. With a robust
kernel (:class:`~sigmaslam.reference.smoother.RobustKernel`) the folder and the key are
``reference_KIND`` (e.g. ``reference_huber``), so the Gaussian and the robust reference of one run
sit side by side.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..datasets import open_dataset
from ..datasets.logs import open_log2d
from ..datasets.trajectory import read_tum, write_tum
from ..errors import InputError, ParameterError
from ..geometry import state_to_pose
from ..outputs import atomic_output_dir, json_safe
from ..pipeline.run import default_extractor, extract_all
from ..pipeline.slam2d_outputs import write_tum_planar
from .evaluate import error_ratios, pose2_errors, pose_errors
from .log2d import log_problem
from .runs import filter_association_problem, follow_merges, logged, true_association_problem
from .smoother import RobustKernel, SmoothingResult, gtsam_module, solve_2d, solve_planar

Array = NDArray[np.float64]
Progress = Callable[[str, int, int | None], None]


def run_kind(run_dir: str | os.PathLike[str]) -> str:
    """``planar`` (a ``sigmaslam run`` folder) or ``slam2d`` (a ``sigmaslam slam2d`` folder)."""
    d = Path(run_dir)
    if (d / "run.json").is_file() and (d / "states.npz").is_file():
        return "planar"
    if (d / "settings.json").is_file() and (d / "trajectory.tum").is_file():
        return "slam2d"
    raise InputError(d, "not a run folder: expected run.json and states.npz (sigmaslam run) "
                        "or settings.json and trajectory.tum (sigmaslam slam2d)")


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc.strerror})") from None
    except ValueError as exc:
        raise InputError(path, f"not valid JSON: {exc}") from None


def _read_jsonl(path: Path) -> list[dict]:
    rows = []
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc.strerror})") from None
    for ln, line in enumerate(text.split("\n"), start=1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except ValueError as exc:
                raise InputError(path, f"not valid JSON: {exc}", line=ln) from None
    return rows


def _resolve(recorded: str, run_dir: Path, override: str | os.PathLike[str] | None, what: str) -> Path:
    """The dataset/log a run used: ``override``, else the recorded path (as is, or beside the run)."""
    if override is not None:
        return Path(override)
    p = Path(recorded)
    for cand in (p, run_dir / p, run_dir.parent / p):
        if cand.exists():
            return cand
    raise InputError(run_dir, f"the run's {what} {recorded!r} is not found: pass it with --dataset")


def gtsam_version() -> str:
    """The installed GTSAM's version (the wheel's metadata)."""
    try:
        return version("gtsam")
    except PackageNotFoundError:  # pragma: no cover - a source build
        return "unknown"


def _solve_block(result: SmoothingResult, n_poses: int) -> dict:
    block = {"seconds": result.seconds, "ms_per_step": 1e3 * result.seconds / max(n_poses, 1),
             "iterations": result.iterations, "initial_error": result.initial_error,
             "final_error": result.final_error, "n_factors": result.n_factors}
    if result.step_seconds is not None:
        s = 1e3 * result.step_seconds
        block.update(ms_per_step=float(np.mean(s)), step_ms={"mean": float(np.mean(s)),
                     "median": float(np.median(s)), "max": float(np.max(s)), "per_step": s.tolist()})
    return block


def reference_name(robust: RobustKernel | None) -> str:
    """The output folder and ``metrics.json`` key: ``reference``, or ``reference_KIND`` when robust."""
    return "reference" if robust is None else f"reference_{robust.kind}"


def _update_metrics(run_dir: Path, block: dict, key: str = "reference") -> bool:
    """Add ``block`` as ``metrics.json[key]`` (rewritten atomically); False if there is none."""
    path = run_dir / "metrics.json"
    if not path.is_file():
        return False
    metrics = _read_json(path)
    metrics[key] = block
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    try:
        tmp.write_text(json.dumps(metrics, indent=1, allow_nan=True) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return True


# ------------------------------------------------------------------------------------ planar
def planar_sequence(dataset_path: Path, n_scans: int, progress: Progress | None = None) -> list:
    """Re-extract the planes of the first ``n_scans`` scans with the default extractor."""
    return extract_all(open_dataset(dataset_path), default_extractor(), n_scans, progress)


def planar_reference(
    run_dir: str | os.PathLike[str],
    *,
    incremental: bool = False,
    true_association: bool = False,
    dataset: str | os.PathLike[str] | None = None,
    sequence: list | None = None,
    progress: Progress | None = None,
    robust: RobustKernel | None = None,
) -> dict:
    """The batch reference of a planar run folder; writes ``RUN_DIR/reference/`` (robust:
    ``RUN_DIR/reference_KIND/``, the plane factors with that M-estimator) and returns the summary.

    The measurements come from the association log. ``sequence`` (the run's
    :class:`~sigmaslam.pipeline.scans.ScanPlanes`) or, for a log that does not record them, a
    re-extraction of ``dataset`` (default: the run's) gives them instead; the true association
    needs the dataset's ``world.json``.
    """
    gtsam_module()
    run_dir = Path(run_dir)
    info = _read_json(run_dir / "run.json")
    settings = info.get("settings", {})
    try:
        states = np.load(run_dir / "states.npz", allow_pickle=False)
        scans, x_vehicle, stamps = states["scans"], states["x_vehicle"], states["timestamps"]
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(run_dir / "states.npz", f"cannot read the run's states ({exc})") from None
    map_rows = _read_json(run_dir / "map.json").get("planes", [])
    landmarks = {int(r["id"]): np.array([*r["normal"], r["d"]], dtype=float) for r in map_rows}
    decisions = follow_merges(_read_jsonl(run_dir / "associations.jsonl"), info.get("landmark_merges", []))
    odometry = read_tum(run_dir / "odometry.tum")[1]
    truth = read_tum(run_dir / "groundtruth.tum")[1] if (run_dir / "groundtruth.tum").is_file() else None
    if len(odometry) != len(scans) or (truth is not None and len(truth) != len(scans)):
        raise InputError(run_dir, "odometry.tum / groundtruth.tum do not have one pose per scan "
                                  "of states.npz")
    dataset_path = None
    if true_association or not logged(decisions):
        dataset_path = _resolve(str(info.get("dataset", "")), run_dir, dataset, "dataset")
    if sequence is None and not logged(decisions):
        sequence = planar_sequence(dataset_path, len(scans), progress)
    if sequence is not None and not logged(decisions):
        sequence = list(sequence)[: len(scans)]
    else:
        sequence = None
    source = str(run_dir / "associations.jsonl")
    problem = filter_association_problem(odometry, scans, x_vehicle, landmarks, decisions, settings,
                                         sequence=sequence, source=source)
    batch = solve_planar(problem, "batch", robust=robust)
    filter_poses = state_to_pose(np.asarray(x_vehicle, dtype=float))
    summary: dict = {"gtsam": gtsam_version(), "filter": info.get("filter"),
                     "n_scans": len(scans),
                     "filter_ms_per_scan": info.get("summary", {}).get("filter_ms_per_scan"),
                     "robust": None if robust is None else robust.to_dict()}
    fa = {"n_landmarks": len(batch.landmarks), "n_plane_factors": problem.n_measurements,
          "dropped": problem.dropped, "batch": _solve_block(batch, problem.n_poses)}
    if truth is not None:
        summary["filter_errors"] = pose_errors(filter_poses, truth)
        fa["batch"].update(pose_errors(batch.poses, truth))
        fa["ratio_filter_to_batch"] = error_ratios(summary["filter_errors"], fa["batch"])
    isam = None
    if incremental:
        isam = solve_planar(problem, "isam2", robust=robust)
        fa["isam2"] = _solve_block(isam, problem.n_poses)
        if truth is not None:
            fa["isam2"].update(pose_errors(isam.poses, truth))
            fa["isam2"]["online"] = pose_errors(isam.online_poses, truth)
    summary["filter_association"] = fa
    true_res = None
    if true_association:
        if truth is None:
            raise ParameterError(f"{run_dir}: --true-association needs ground truth (groundtruth.tum)")
        world_file = dataset_path / "world.json"
        if not world_file.is_file():
            raise ParameterError(f"{dataset_path}: --true-association needs the dataset's world.json "
                                 "(synthetic campus)")
        world = _read_json(world_file)
        tproblem = true_association_problem(odometry, scans, x_vehicle, decisions, truth, world, settings,
                                            sequence=sequence, source=source)
        true_res = solve_planar(tproblem, "batch", robust=robust)
        ta = {"n_landmarks": len(true_res.landmarks), "n_plane_factors": tproblem.n_measurements,
              "dropped": tproblem.dropped, "batch": _solve_block(true_res, tproblem.n_poses)}
        ta["batch"].update(pose_errors(true_res.poses, truth))
        ta["ratio_filter_to_batch"] = error_ratios(summary["filter_errors"], ta["batch"])
        summary["true_association"] = ta
    summary = json_safe(summary)

    def planes_json(res: SmoothingResult, association: str) -> dict:
        return {"frame": "dataset world frame, metres; planes n·x + d = 0", "association": association,
                "planes": [{"id": int(j), "normal": m[:3].tolist(), "d": float(m[3])}
                           for j, m in sorted(res.landmarks.items())]}

    name = reference_name(robust)
    with atomic_output_dir(run_dir / name) as tmp:
        write_tum(tmp / "trajectory.tum", batch.poses, stamps)
        (tmp / "map.json").write_text(json.dumps(planes_json(batch, "filter"), indent=1) + "\n",
                                      encoding="utf-8")
        if isam is not None:
            write_tum(tmp / "trajectory_isam2.tum", isam.poses, stamps)
            write_tum(tmp / "trajectory_isam2_online.tum", isam.online_poses, stamps)
        if true_res is not None:
            write_tum(tmp / "trajectory_true_association.tum", true_res.poses, stamps)
            (tmp / "map_true_association.json").write_text(
                json.dumps(planes_json(true_res, "true"), indent=1) + "\n", encoding="utf-8")
        (tmp / "reference.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    _update_metrics(run_dir, summary, name)
    return summary


# ------------------------------------------------------------------------------------ 2D logs
def log2d_reference(
    run_dir: str | os.PathLike[str],
    *,
    incremental: bool = False,
    true_association: bool = False,
    dataset: str | os.PathLike[str] | None = None,
    robust: RobustKernel | None = None,
    robot: int | None = None,
) -> dict:
    """The batch reference of a ``sigmaslam slam2d`` run folder (see :mod:`sigmaslam.reference.log2d`),
    with the run's own noise (its ``settings.json``); ``robust``: the range-bearing factors with that
    M-estimator, written to ``RUN_DIR/reference_KIND/``. An MRCLAM run's robot is read from
    ``settings.json`` (``robot`` overrides it, for runs that did not record it)."""
    gtsam_module()
    run_dir = Path(run_dir)
    settings = _read_json(run_dir / "settings.json")
    robot = robot if robot is not None else settings.get("robot")
    log = open_log2d(_resolve(str(settings.get("log", "")), run_dir, dataset, "log"),
                     robot=None if robot is None else int(robot))
    times, T = read_tum(run_dir / "trajectory.tum")
    filter_xy = np.stack([T[:, 0, 3], T[:, 1, 3], np.arctan2(T[:, 1, 0], T[:, 0, 0])], axis=1)
    lm_rows = _read_json(run_dir / "map.json").get("landmarks", [])
    landmarks = {str(r["id"]): np.array([r["x"], r["y"]], dtype=float) for r in lm_rows}
    association = "true" if true_association else "filter"
    problem = log_problem(log, settings, times, filter_xy,
                          landmarks if settings.get("association") == "known" else None, association)
    batch = solve_2d(problem, "batch", robust=robust)
    summary: dict = {"gtsam": gtsam_version(), "filter": settings.get("filter"),
                     "n_steps": len(times), "association": association,
                     "robust": None if robust is None else robust.to_dict(),
                     "filter_ms_per_step": 1e3 * float(settings.get("runtime_s", float("nan")))
                     / max(len(times), 1)}
    block = {"n_landmarks": len(batch.landmarks), "n_observation_factors": len(problem.obs_pose),
             "batch": _solve_block(batch, problem.n_poses)}
    isam = solve_2d(problem, "isam2", robust=robust) if incremental else None
    if isam is not None:
        block["isam2"] = _solve_block(isam, problem.n_poses)
    if log.has_truth:
        idx = np.searchsorted(times, log.truth_t) + 1  # pose index of each TRUTH time
        summary["filter_errors"] = pose2_errors(filter_xy[idx - 1], log.truth_pose)
        block["batch"].update(pose2_errors(batch.poses[idx], log.truth_pose))
        block["ratio_filter_to_batch"] = error_ratios(summary["filter_errors"], block["batch"], "heading")
        if isam is not None:
            block["isam2"].update(pose2_errors(isam.poses[idx], log.truth_pose))
            block["isam2"]["online"] = pose2_errors(isam.online_poses[idx], log.truth_pose)
    summary[f"{association}_association"] = block
    summary = json_safe(summary)
    name = reference_name(robust)
    with atomic_output_dir(run_dir / name) as tmp:
        write_tum_planar(tmp / "trajectory.tum", times, batch.poses[1:])
        if isam is not None:
            write_tum_planar(tmp / "trajectory_isam2.tum", times, isam.poses[1:])
            write_tum_planar(tmp / "trajectory_isam2_online.tum", times, isam.online_poses[1:])
        lms = [{"id": n, "x": float(p[0]), "y": float(p[1])} for n, p in sorted(batch.landmarks.items())]
        (tmp / "map.json").write_text(json.dumps({"frame": "log world frame, metres", "landmarks": lms},
                                                 indent=1) + "\n", encoding="utf-8")
        (tmp / "reference.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    _update_metrics(run_dir, summary, name)
    return summary


def reference_run(run_dir: str | os.PathLike[str], **kwargs) -> dict:
    """:func:`planar_reference` or :func:`log2d_reference`, whichever the folder is."""
    if run_kind(run_dir) == "planar":
        kwargs.pop("robot", None)
        return planar_reference(run_dir, **kwargs)
    kwargs.pop("sequence", None)
    kwargs.pop("progress", None)
    return log2d_reference(run_dir, **kwargs)
