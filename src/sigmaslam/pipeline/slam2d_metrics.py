"""Metrics of a 2D log run against the log's truth: position and heading errors, APE/RPE, NEES, map error."""

from __future__ import annotations

import numpy as np

from ..datasets.log2d import Log2D
from ..eval import metrics as M
from .metrics import alignment_argument, alignment_record
from .slam2d import Slam2DResult

__all__ = ["evaluate_slam2d"]


def evaluate_slam2d(log: Log2D, result: Slam2DResult, align: str | None = None) -> dict | None:
    """Metrics against the log's TRUTH (and LANDMARK) records; ``None`` without truth.

    Position error e_p(k) = ‖p̂_k − p_k‖ and heading error |wrap(φ̂_k − φ_k)| at every TRUTH time;
    ATE = APE translation RMSE, by default without alignment (the filter starts in the truth's
    frame), or after the ``align`` fit (``se3``, ``sim3``: Umeyama on the positions with z = 0, as
    evo does on the TUM files; recorded under ``alignment``); the
    final position error; the vehicle-pose NEES (3 dof, heading wrapped) with its 95% χ² band; and
    the map error ‖x̂_m − x_m‖ per landmark (matched by id with known association, else each
    estimate to its nearest true landmark).
    """
    if not log.has_truth:
        return None
    idx = np.searchsorted(result.times, log.truth_t)
    est, cov, truth = result.poses[idx], result.covariances[idx], log.truth_pose
    e_pos = M.position_error_norm(est[:, :2], truth[:, :2])
    e_head = M.heading_error(est[:, 2], truth[:, 2])
    how = alignment_argument(align)
    ape = M.absolute_pose_error(M.planar_pose(est), M.planar_pose(truth), align=how)
    nees_values = M.nees(est, truth, cov, angle_indices=(2,), singular="nan")
    nees = M.nees_summary(nees_values, dof=3)
    out: dict = {
        "n_truth": int(truth.shape[0]),
        "ate_rmse": ape.translation_stats.rmse,
        "final_position_error": float(e_pos[-1]),
        "position_error": M.error_statistics(e_pos).to_dict(),
        "heading_error": M.error_statistics(e_head).to_dict(),
        "ape": ape.to_dict(),
        "alignment": alignment_record(how or "none", ape),
        "nees": nees.to_dict(),
        "per_step": {"t": log.truth_t.tolist(), "position_error": e_pos.tolist(),
                     "heading_error": e_head.tolist(), "nees": nees_values.tolist()},
    }
    if truth.shape[0] > 1:
        out["rpe"] = M.relative_pose_error(M.planar_pose(est), M.planar_pose(truth), delta=1).to_dict()
    if log.landmarks and result.landmarks.size:
        true_ids = list(log.landmarks)
        true_xy = np.stack([log.landmarks[i] for i in true_ids])
        if result.settings.get("association") == "known":
            row = {lid: i for i, lid in enumerate(true_ids)}
            pairs = [(j, row[lid]) for j, lid in enumerate(result.landmark_ids) if lid in row]
            d = np.array([np.linalg.norm(result.landmarks[j] - true_xy[i]) for j, i in pairs])
            how = "by id"
        else:
            dist = np.linalg.norm(result.landmarks[:, None, :] - true_xy[None, :, :], axis=-1)
            d = dist.min(axis=1)
            how = "nearest true landmark"
        out["map_error"] = {**M.error_statistics(d).to_dict(), "matched": how,
                            "n_estimated": len(result.landmark_ids), "n_true": len(true_ids)}
    return out
