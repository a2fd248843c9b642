"""The result folder of a 2D log run (written atomically) and its TUM trajectory."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..datasets.log2d import Log2D
from ..datasets.trajectory import write_tum
from ..eval.metrics import planar_pose
from ..outputs import atomic_output_dir, json_safe, software_versions
from .slam2d import Slam2DResult
from .slam2d_figures import write_slam2d_figures

Array = NDArray[np.float64]

__all__ = ["write_slam2d_outputs", "write_tum_planar"]


def write_tum_planar(path: str | os.PathLike[str], times: Array, poses: Array) -> None:
    """TUM trajectory ``t tx ty tz qx qy qz qw`` of planar poses ``[x, y, φ]`` (z = 0, yaw φ)."""
    write_tum(path, planar_pose(poses), times)


def write_slam2d_outputs(out: str | os.PathLike[str], log: Log2D, result: Slam2DResult,
                         metrics: dict | None, figures: bool = True, config_toml: str | None = None,
                         robot: int | None = None) -> Path:
    """Write the result folder atomically and return its path.

    Contents: ``trajectory.tum`` (z = 0), ``groundtruth.tum`` (the log's TRUTH records, z = 0)
    when it has truth, ``map.json``, ``associations.json``, ``settings.json``,
    ``health.json`` (covariance repairs and the NIS divergence check), ``metrics.json`` when the log
    has truth, ``figures/*.png``, and ``config.toml`` (the resolved configuration) when
    ``config_toml`` is given. ``robot``: the robot of an MRCLAM folder (recorded in ``settings.json``
    so the run can be re-joined with its log).
    """
    with atomic_output_dir(out) as tmp:
        write_tum_planar(tmp / "trajectory.tum", result.times, result.poses)
        if log.has_truth:
            write_tum_planar(tmp / "groundtruth.tum", log.truth_t, log.truth_pose)
        landmarks = [{"id": lid, "x": float(p[0]), "y": float(p[1]), "covariance": c.tolist()}
                     for lid, p, c in zip(result.landmark_ids, result.landmarks, result.landmark_covariances)]
        final = {"x": result.poses[-1].tolist(), "covariance": result.covariances[-1].tolist()}
        _dump(tmp / "map.json", {"frame": "log world frame, metres", "landmarks": landmarks,
                                 "final_vehicle": final})
        _dump(tmp / "associations.json", result.associations)
        robot_key = {} if robot is None else {"robot": int(robot)}
        _dump(tmp / "settings.json", {"log": log.source, **robot_key, **result.settings,
                                      "runtime_s": result.runtime, "n_steps": int(result.times.size),
                                      "n_observations": result.n_observations,
                                      "software": software_versions()})
        _dump(tmp / "health.json", {"covariance_health": result.covariance_health,
                                    "consistency": result.consistency})
        if metrics is not None:
            _dump(tmp / "metrics.json", metrics)
        if config_toml is not None:
            (tmp / "config.toml").write_text(config_toml, encoding="utf-8")
        if figures:
            (tmp / "figures").mkdir()
            write_slam2d_figures(tmp / "figures", log, result, metrics)
    return Path(out)


def _dump(path: Path, data) -> None:
    path.write_text(json.dumps(json_safe(data), indent=1) + "\n", encoding="utf-8")
