"""Log a planar run to rerun as it goes: an observer of :func:`~sigmaslam.pipeline.run.run_planar_slam`.

:class:`RerunLogger` is called after every scan's step (``observer(item, record, slam)``) and logs,
on the timeline ``scan`` (the scan number) and ``time`` (the scan's time stamp, s):

    world/<filter>/vehicle             the estimated pose T̂_k (a transform)
    world/<filter>/vehicle/scan        the scan's points in the sensor frame, voxel-averaged (so
                                       the viewer places them with T̂_k); only with a dataset to read
    world/<filter>/covariance          the k-σ ellipsoid of the position covariance P_pp (world frame)
    world/<filter>/trajectory          the estimated positions up to scan k
    world/<filter>/planes              every landmark's hull polygon, coloured by id (as ``map.ply``)
    world/odometry                     the odometry-only positions up to scan k
    world/truth                        the true path, once (static), when the run has truth

It only reads the step's results: the filter never sees it. rerun-sdk is an optional extra
(``pip install 'sigmaslam[rerun]'``), imported when a logger is made.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import SigmaslamError, require
from ..geometry import matrix_to_quaternion, state_to_pose
from ..outputs import file_mode
from .figures import landmark_polygons
from .ply import id_colours, voxel_downsample
from .scans import ScanPlanes

Array = NDArray[np.float64]

__all__ = ["RerunLogger", "covariance_ellipsoid", "fan_triangles"]


def covariance_ellipsoid(P: ArrayLike, k: float = 3.0) -> tuple[Array, Array]:
    """Half axes ``k·√λᵢ`` ``(3,)`` and the rotation quaternion ``[qx, qy, qz, qw]`` of the ellipsoid
    {x : xᵀP⁻¹x = k²} of a 3×3 covariance P = V diag(λ) Vᵀ (V made a proper rotation)."""
    P = np.asarray(P, dtype=float)
    lam, V = np.linalg.eigh(0.5 * (P + P.T))
    if np.linalg.det(V) < 0.0:
        V[:, -1] = -V[:, -1]
    return k * np.sqrt(np.clip(lam, 0.0, None)), matrix_to_quaternion(V).reshape(4)


def fan_triangles(sizes: ArrayLike) -> NDArray[np.int64]:
    """Triangle indices ``(Σ(mᵢ − 2), 3)`` of convex polygons of ``sizes`` mᵢ stored one after the
    other: polygon i's triangles (s, s + j, s + j + 1), j = 1..mᵢ − 2, with s its first vertex."""
    m = np.asarray(sizes, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(m)[:-1]])
    n_tri = np.maximum(m - 2, 0)
    s = np.repeat(starts, n_tri)
    j = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    return np.stack([s, s + j, s + j + 1], axis=1)


class RerunLogger:
    """An observer that logs every step of a planar run to a rerun recording (module docstring).

    Args:
        dataset: indexable scans of the run (``dataset[k]`` is the run's k-th scan) to log the points
            of; None logs no points. Reading a scan again costs its read time once more.
        spawn: start the rerun viewer and stream to it.
        save: write the recording to this ``.rrd`` file: through a temporary file next to it, renamed
            to ``save`` by :meth:`close` (a failed run leaves an earlier file as it was).
        voxel_size: edge (m) of the voxels the logged points are averaged in.
        ground_truth: ``(T, 4, 4)`` true poses, logged once as ``world/truth``.
        sigma: the ellipsoid is the ``sigma``-σ surface of the position covariance.
    """

    def __init__(self, dataset=None, *, spawn: bool = False, save: str | os.PathLike[str] | None = None,
                 voxel_size: float = 0.1, ground_truth: ArrayLike | None = None, sigma: float = 3.0,
                 application_id: str = "sigmaslam"):
        if not spawn and save is None:
            raise ValueError("give spawn=True, a save path, or both")
        self.rr = require("rerun", "rerun", "rerun logging (--rerun, --rerun-save)")
        self.dataset, self.voxel_size, self.sigma = dataset, float(voxel_size), float(sigma)
        self.save = None if save is None else Path(save)
        self._tmp: Path | None = None
        if self.save is not None:
            parent = self.save.parent if str(self.save.parent) else Path(".")
            if not parent.is_dir():
                raise SigmaslamError(f"{self.save}: the folder {parent} does not exist")
            if self.save.is_dir():
                raise SigmaslamError(f"{self.save}: is a folder; give a file name")
            fd, tmp = tempfile.mkstemp(prefix=f".{self.save.name}.partial-", suffix=".rrd", dir=parent)
            os.close(fd)
            self._tmp = Path(tmp)
            os.chmod(self._tmp, file_mode())
        rr = self.rr
        self.rec = rr.RecordingStream(application_id)
        if spawn and self._tmp is not None:  # both: the viewer and the file (rerun-sdk >= 0.24)
            self.rec.spawn(connect=False)
            self.rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(self._tmp)))
        elif spawn:
            self.rec.spawn()
        else:
            self.rec.save(str(self._tmp))
        self._positions: dict[str, list[Array]] = {}
        self._odometry: list[Array] = []
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        if ground_truth is not None:
            gt = np.asarray(ground_truth, dtype=float)
            self.rec.log("world/truth", rr.LineStrips3D([gt[:, :3, 3]], colors=[[255, 140, 0]]), static=True)

    def _set_time(self, sequence: str, k: int, t: float) -> None:
        """Put the recording at step ``k`` of the timeline ``sequence`` and at ``t`` seconds of ``time``."""
        if hasattr(self.rec, "set_time"):
            self.rec.set_time(sequence, sequence=k)
            self.rec.set_time("time", duration=t)
        else:  # rerun-sdk < 0.23
            self.rec.set_time_sequence(sequence, k)
            self.rec.set_time_seconds("time", t)

    def __call__(self, item: ScanPlanes, record, slam) -> None:
        """Log one step: ``item`` the scan's planes, ``record`` its StepRecord, ``slam`` the filter."""
        rr, rec = self.rr, self.rec
        name = slam.settings.filter
        self._set_time("scan", int(item.index), float(item.timestamp))
        pose = state_to_pose(np.asarray(record.x_vehicle, dtype=float))
        base = f"world/{name}"
        rec.log(f"{base}/vehicle", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]))
        half, quat = covariance_ellipsoid(np.asarray(record.P_vehicle)[:3, :3], self.sigma)
        rec.log(f"{base}/covariance", rr.Ellipsoids3D(centers=[pose[:3, 3]], half_sizes=[half],
                                                       quaternions=[quat]))
        path = self._positions.setdefault(name, [])
        path.append(pose[:3, 3])
        k = len(path) - 1  # the run's k-th scan (each filter of a comparison counts its own)
        rec.log(f"{base}/trajectory", rr.LineStrips3D([np.array(path)]))
        if name == next(iter(self._positions)):  # the odometry of the first filter's run
            self._odometry.append(np.asarray(item.odometry_pose, dtype=float)[:3, 3])
            rec.log("world/odometry", rr.LineStrips3D([np.array(self._odometry)], colors=[[128, 128, 128]]))
        self._log_planes(f"{base}/planes", slam)
        if self.dataset is not None:
            scan = self.dataset[k]
            if int(scan.index) != int(item.index):
                raise SigmaslamError(f"rerun logging: dataset scan {k} is number {scan.index}, "
                                     f"the run's is {item.index}")
            pts, _ = voxel_downsample(scan.points, self.voxel_size)
            rec.log(f"{base}/vehicle/scan", rr.Points3D(pts))

    def _log_planes(self, entity: str, slam) -> None:
        landmarks = slam.landmarks()
        polys = {lid: p for lid, p in sorted(landmark_polygons(slam.map, landmarks).items()) if len(p) >= 3}
        if not polys:
            return
        ids = np.array(list(polys))
        sizes = np.array([len(p) for p in polys.values()])
        xyz = np.concatenate(list(polys.values()))
        colours = np.repeat(id_colours(ids), sizes, axis=0)
        self.rec.log(entity, self.rr.Mesh3D(vertex_positions=xyz, triangle_indices=fan_triangles(sizes),
                                            vertex_colors=colours))

    def close(self, keep: bool = True) -> Path | None:
        """Flush and end the recording; with a save path, rename the file into place (``keep``) or
        delete it (a failed run). Returns the saved path, if any."""
        with contextlib.suppress(Exception):
            self.rec.flush()
        self.rec.disconnect()
        if self._tmp is None:
            return None
        tmp, self._tmp = self._tmp, None
        if keep:
            os.replace(tmp, self.save)
            return self.save
        with contextlib.suppress(OSError):
            tmp.unlink()
        return None

    def __enter__(self) -> RerunLogger:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)
