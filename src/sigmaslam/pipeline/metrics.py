"""The numbers of a planar SLAM run against ground truth (what ``metrics.json`` holds).

Per scan k: position error norm ``‖p̂_k − p_k‖`` and rotation error norm ``∠(R̂_kᵀR_k)`` (paper
Figs 6-7), for the filter and for the odometry-only baseline (the ``.pose`` estimates); their mean,
max and RMSE; APE, by default without alignment (the estimate is in the dataset's frame), or after
an SE(3) / Sim(3) Umeyama fit (``align``, recorded under ``alignment``), and RPE over one scan;
the NEES of the 6-DoF vehicle pose against χ²(6) — on the tangent space, ``e = [p − p̂, Log(R̂ᵀR)]``,
for the manifold formulation (the default), on ``[p, α, β, γ]`` with the angles wrapped for the
vector ones (``se3``, ``euler``); the per-scan
odometry error ``u_odometry − u_true`` (Fig. 3); per-scan timings.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..choices import ALIGNMENTS, TANGENT_MOTIONS
from ..errors import ParameterError
from ..eval.metrics import (
    PoseError,
    absolute_pose_error,
    error_statistics,
    nees_summary,
    pose_nees,
    position_error_norm,
    relative_pose_error,
    rotation_error_norm,
)
from ..geometry import pose_to_state, wrap_angle
from ..slam.planes import odometry_increment

Array = NDArray[np.float64]


def error_norms(poses: Array, truth: Array) -> tuple[Array, Array]:
    """Position (m) and rotation (rad) error norms per scan of poses ``(T, 4, 4)``."""
    return (position_error_norm(poses[:, :3, 3], truth[:, :3, 3]),
            rotation_error_norm(poses[:, :3, :3], truth[:, :3, :3]))


def odometry_errors(odometry: Array, truth: Array) -> Array:
    """Per-step odometry error ``u_odometry − u_true`` ``(T−1, 6)`` (angles wrapped), paper Fig. 3."""
    e = odometry_increment(odometry[:-1], odometry[1:]) - odometry_increment(truth[:-1], truth[1:])
    e[:, 3:] = wrap_angle(e[:, 3:])
    return e


def _stats(e: Array) -> dict:
    return error_statistics(e).to_dict()


def alignment_record(method: str, ape: PoseError, odometry_ape: PoseError | None = None) -> dict:
    """The ``alignment`` entry of ``metrics.json``: the method (``none``, ``se3``, ``sim3``) and the
    fitted transform p ↦ s R p + t applied to the estimate (and to the odometry) before the APE."""
    def fit(e: PoseError) -> dict:
        return {"rotation": e.alignment[:3, :3].tolist(), "translation": e.alignment[:3, 3].tolist(),
                "scale": float(e.scale)}

    out = {"method": method, "applies_to": "ape", "estimate": fit(ape)}
    if odometry_ape is not None:
        out["odometry"] = fit(odometry_ape)
    return out


def alignment_argument(align: str | None) -> str | None:
    """``align`` as :func:`~sigmaslam.eval.metrics.absolute_pose_error` takes it (``"none"`` → None)."""
    if align is None or align == "none":
        return None
    if align not in ALIGNMENTS:
        raise ParameterError(f"unknown alignment {align!r}: choose from {', '.join(ALIGNMENTS)}")
    return align


def planar_metrics(result, align: str | None = None) -> dict:
    """``metrics.json`` of a :class:`~sigmaslam.pipeline.run.RunResult` that has ground truth.

    ``align`` (``none``, ``se3``, ``sim3``) is the alignment of the APE (estimate and odometry each
    fitted to the truth); the per-scan error norms (the paper's Figs 6-7) stay in the dataset frame.
    """
    how = alignment_argument(align)
    truth = result.ground_truth
    ep, er = error_norms(result.poses, truth)
    op, orot = error_norms(result.odometry, truth)
    x_true = pose_to_state(truth)
    try:
        eps = pose_nees(result.x_vehicle, x_true, result.P_vehicle,
                        tangent=result.settings.get("motion") in TANGENT_MOTIONS)
    except Exception:  # a covariance that is not PD: report NaN rather than fail the run
        eps = np.full(len(ep), np.nan)
    out = {
        "n_scans": len(ep),
        "position_error": {**_stats(ep), "per_scan": ep.tolist()},
        "rotation_error": {**_stats(er), "per_scan": er.tolist(),
                           "mean_deg": float(np.degrees(np.mean(er))),
                           "max_deg": float(np.degrees(np.max(er)))},
        "odometry_position_error": {**_stats(op), "per_scan": op.tolist()},
        "odometry_rotation_error": {**_stats(orot), "per_scan": orot.tolist()},
        "ape": (ape := absolute_pose_error(result.poses, truth, align=how)).to_dict(),
        "odometry_ape": (odo_ape := absolute_pose_error(result.odometry, truth, align=how)).to_dict(),
        "alignment": alignment_record(how or "none", ape, odo_ape),
        "nees": {**nees_summary(eps, dof=6).to_dict(), "per_scan": eps.tolist()},
        "timings_ms": {k: {"mean": float(np.nanmean(v) * 1e3), "max": float(np.nanmax(v) * 1e3),
                           "per_scan": (v * 1e3).tolist()}
                       for k, v in result.timings.items() if not k.startswith("n_")},
    }
    if len(ep) > 1:
        out["rpe"] = relative_pose_error(result.poses, truth, 1).to_dict()
        out["odometry_rpe"] = relative_pose_error(result.odometry, truth, 1).to_dict()
        oe = odometry_errors(result.odometry, truth)
        out["odometry_error"] = {"mean": oe.mean(0).tolist(), "std": oe.std(0).tolist(),
                                 "rms": np.sqrt((oe**2).mean(0)).tolist(),
                                 "components": ["dx", "dy", "dz", "dalpha", "dbeta", "dgamma"]}
    return out
