"""Log a 2D point-landmark run to rerun as it goes: an observer of ``run_slam2d`` (:mod:`.slam2d`).

:class:`Slam2DRerunLogger` is called after every time stamp of the log
(``observer(k, t, state)``) and logs, on the timeline ``time`` (the stamp, s) and ``step`` (k):

    map2d/<filter>/vehicle       the estimated position [x, y] and an arrow along the heading φ
    map2d/<filter>/ellipse       the ``sigma``-σ ellipse of the position covariance P_xy
    map2d/<filter>/path          the estimated positions up to t
    map2d/<filter>/landmarks     every landmark estimate, coloured by id, with its σ-ellipse
                                 (``map2d/<filter>/landmarks/ellipses``)
    map2d/truth/path             the true positions up to t, when the log has truth
    map2d/truth/landmarks        the true map, once (static), when the log has one

It only reads the state: the filter never sees it. The recording's file handling (spawn, save
through a temporary file renamed at the end) is :class:`~.rerun_log.RerunLogger`'s; rerun-sdk is
the optional extra ``rerun``.
"""

from __future__ import annotations

import os

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..datasets.log2d import Log2D
from ..slam.state import SlamState
from .ply import id_colours
from .rerun_log import RerunLogger

Array = NDArray[np.float64]

__all__ = ["Slam2DRerunLogger", "covariance_ellipses"]

#: vertices of a logged ellipse (the first is repeated to close it)
ELLIPSE_VERTICES = 48


def covariance_ellipses(centres: ArrayLike, P: ArrayLike, k: float = 2.0, n: int = ELLIPSE_VERTICES) -> Array:
    """Closed polygons ``(M, n + 1, 2)`` of the ellipses {c + x : xᵀP⁻¹x = k²} of ``M`` 2×2
    covariances ``P`` ``(M, 2, 2)`` around ``centres`` ``(M, 2)``: ``c + k·L·[cos a, sin a]`` with
    ``L = V diag(√λ)`` from P = V diag(λ) Vᵀ (a negative λ from rounding is taken as 0)."""
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    P = np.asarray(P, dtype=float).reshape(-1, 2, 2)
    lam, V = np.linalg.eigh(0.5 * (P + np.swapaxes(P, 1, 2)))
    L = V * np.sqrt(np.clip(lam, 0.0, None))[:, None, :]
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    a[-1] = 0.0  # closed exactly
    circle = np.stack([np.cos(a), np.sin(a)])  # (2, n + 1)
    return c[:, None, :] + k * np.swapaxes(L @ circle, 1, 2)


class Slam2DRerunLogger(RerunLogger):
    """An observer that logs every time stamp of a 2D run to a rerun recording (module docstring).

    Args:
        log: the log being run (for the true path and map).
        filter_name: the name the entities are logged under.
        spawn, save: as :class:`~.rerun_log.RerunLogger` (viewer, ``.rrd`` file, or both).
        sigma: the ellipses are the ``sigma``-σ curves (2: about 86 % of a 2D Gaussian).
    """

    def __init__(self, log: Log2D, filter_name: str = "rspkf", *, spawn: bool = False,
                 save: str | os.PathLike[str] | None = None, sigma: float = 2.0):
        super().__init__(None, spawn=spawn, save=save, sigma=sigma, application_id="sigmaslam-slam2d")
        self.log, self.name = log, str(filter_name)
        self._path: list[Array] = []
        rr = self.rr
        if log.landmarks:
            ids = sorted(log.landmarks)
            xy = np.array([log.landmarks[i] for i in ids], dtype=float).reshape(-1, 2)
            self.rec.log("map2d/truth/landmarks", rr.Points2D(xy, labels=ids, colors=[[255, 140, 0]],
                                                              radii=0.15), static=True)

    def __call__(self, k: int, t: float, state: SlamState) -> None:
        """Log time stamp ``k`` (time ``t``) of the run from the filter's ``state``."""
        rr, rec = self.rr, self.rec
        self._set_time("step", int(k), float(t))
        x = np.asarray(state.x, dtype=float)
        P = np.asarray(state.P, dtype=float)
        pose = x[:3]
        base = f"map2d/{self.name}"
        heading = 0.5 * np.array([np.cos(pose[2]), np.sin(pose[2])])
        rec.log(f"{base}/vehicle", rr.Arrows2D(origins=[pose[:2]], vectors=[heading]))
        rec.log(f"{base}/ellipse", rr.LineStrips2D(covariance_ellipses(pose[:2], P[:2, :2], self.sigma)))
        self._path.append(pose[:2].copy())
        rec.log(f"{base}/path", rr.LineStrips2D([np.array(self._path)]))
        lids = list(state.landmark_ids)
        if lids:
            slices = [state.landmark_slice(lid) for lid in lids]
            idx = np.array([[s.start, s.start + 1] for s in slices])
            xy = x[idx]
            cov = P[idx[:, :, None], idx[:, None, :]]
            colours = id_colours(np.asarray(lids, dtype=np.int64))
            rec.log(f"{base}/landmarks", rr.Points2D(xy, colors=colours, radii=0.1))
            rec.log(f"{base}/landmarks/ellipses",
                    rr.LineStrips2D(covariance_ellipses(xy, cov, self.sigma), colors=colours))
        if self.log.has_truth:
            n = int(np.searchsorted(self.log.truth_t, t, side="right"))
            if n:
                rec.log("map2d/truth/path", rr.LineStrips2D([self.log.truth_pose[:n, :2]],
                                                            colors=[[255, 140, 0]]))
