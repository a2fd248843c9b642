"""Errors of a reference against ground truth, and the ratio filter error / reference error.

Per pose k: the position error norm ``‖p̂_k − p_k‖`` and the rotation error ``∠(R̂_kᵀR_k)`` (3D) or
the heading error ``|wrap(φ̂_k − φ_k)|`` (2D), the same numbers the filter's ``metrics.json`` holds;
their mean, max, RMSE and final value. The ratios are ``filter / reference`` for the mean and max
position error and the mean and max rotation (heading) error: 1 means the filter reaches the batch
optimum, 1.5 that its error is 50 % above it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..eval.metrics import error_statistics, heading_error, position_error_norm, rotation_error_norm

Array = NDArray[np.float64]


def _summary(ep: Array, er: Array, angle: str) -> dict:
    return {"position_error": error_statistics(ep).to_dict(),
            f"{angle}_error": {**error_statistics(er).to_dict(), "mean_deg": float(np.degrees(np.mean(er))),
                               "max_deg": float(np.degrees(np.max(er)))}}


def pose_errors(poses: Array, truth: Array) -> dict:
    """Position and rotation error statistics of poses ``(T, 4, 4)`` against ``truth``."""
    ep = position_error_norm(poses[:, :3, 3], truth[:, :3, 3])
    er = rotation_error_norm(poses[:, :3, :3], truth[:, :3, :3])
    return _summary(ep, er, "rotation")


def pose2_errors(poses: Array, truth: Array) -> dict:
    """Position and heading error statistics of planar poses ``(T, 3)`` against ``truth``."""
    ep = position_error_norm(poses[:, :2], truth[:, :2])
    eh = np.abs(heading_error(poses[:, 2], truth[:, 2]))
    return _summary(ep, eh, "heading")


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or b <= 0:
        return None
    return float(a / b)


def error_ratios(filter_errors: dict, reference_errors: dict, angle: str = "rotation") -> dict:
    """``filter / reference`` of the mean and max position and rotation (heading) errors."""
    fp, rp = filter_errors["position_error"], reference_errors["position_error"]
    fa, ra = filter_errors[f"{angle}_error"], reference_errors[f"{angle}_error"]
    return {"position_mean": _ratio(fp["mean"], rp["mean"]), "position_max": _ratio(fp["max"], rp["max"]),
            f"{angle}_mean": _ratio(fa["mean"], ra["mean"]), f"{angle}_max": _ratio(fa["max"], ra["max"])}
