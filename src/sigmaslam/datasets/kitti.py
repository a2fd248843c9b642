"""The KITTI odometry layout: Velodyne scans as ``.bin`` files, ``calib.txt``, ``times.txt``, poses.

A sequence folder (``dataset/sequences/NN``) holds

* ``velodyne/NNNNNN.bin``: one scan each, float32 little-endian ``x y z reflectance`` per point, in
  metres in the Velodyne frame (x forward, y left, z up: sigmaslam's sensor frame, no conversion);
* ``calib.txt``: lines ``NAME: 12 numbers`` (row-major 3×4); ``Tr`` maps Velodyne coordinates to
  the left grey camera's (camera 0): ``p_cam = Tr · p_velo``;
* ``times.txt``: one time (s) per scan, line k for scan k;
* the ground truth, in KITTI's ``dataset/poses/NN.txt`` (or ``poses.txt`` in the sequence folder):
  12 numbers per line, the pose of camera 0 at scan k in the frame of camera 0 at scan 0.

Those camera poses become the Velodyne's: ``T_velo,k = Tr⁻¹ · T_cam,k · Tr`` (the Velodyne at
scan k seen from the Velodyne at scan 0). The layout has no odometry: initial poses come from an
``odometry`` file (TUM or KITTI, already in the Velodyne frame) when given, else they are the
identity (``data.perturb_odometry_seed`` of ``sigmaslam run`` makes odometry from the truth).
A folder of ``.bin`` files given directly is read the same way, with ``calib.txt``,
``times.txt`` and ``poses.txt`` looked for beside the files and in the folder above.

A ``.bin`` scan is an unorganized cloud; every scan is put on its spinning-lidar range image
(:mod:`.range_image`: rows = azimuth bins, columns = rings) so that the plane extractor works on
grid windows, with the ring elevations and the azimuth step estimated from the scan unless a
:class:`~.range_image.SpinningLidar` gives them (``organize=False``: the cloud as it is).
"""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from .base import ScanDataset, check_range_limits, range_mask
from .range_image import SpinningLidar, organize_scan
from .scan import Scan
from .stamps import order_by_name_time
from .text import read_numeric_table, read_text
from .trajectory import read_kitti, scan_ground_truth

Array = NDArray[np.float64]

SCAN_FOLDER = "velodyne"
SCAN_SUFFIX = ".bin"


def scan_folder(path: str | os.PathLike[str]) -> Path | None:
    """The folder of ``.bin`` scans of a KITTI sequence at ``path`` (its ``velodyne/`` or itself)."""
    p = Path(path)
    for folder in (p / SCAN_FOLDER, p):
        if folder.is_dir() and any(e.is_file() and e.name.lower().endswith(SCAN_SUFFIX)
                                   for e in os.scandir(folder)):
            return folder
    return None


def read_velodyne_bin(path: str | os.PathLike[str]) -> tuple[Array, Array]:
    """Points ``(N, 3)`` and reflectance ``(N,)`` of a KITTI ``.bin`` scan (float32 x y z r)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(p, f"cannot read file ({exc.strerror})") from exc
    if len(raw) % 16:
        raise InputError(p, f"{len(raw)} bytes is not a whole number of points (16 bytes each: "
                            "float32 x y z reflectance)")
    data = np.frombuffer(raw, dtype="<f4").reshape(-1, 4).astype(float)
    return data[:, :3], data[:, 3]


#: names of the Velodyne → camera-0 matrix in KITTI calibration files (odometry; object detection)
TR_NAMES = ("Tr", "Tr_velo_to_cam")


def read_calib(path: str | os.PathLike[str]) -> dict[str, Array]:
    """The 3×4 matrices of a KITTI ``calib.txt``: ``{name: (3, 4)}`` (``P0`` … ``P3``, ``Tr``).

    Lines ``NAME: 12 numbers``; other lines (``calib_time: ...``, the 3×3 ``R0_rect``) are left
    out, except that a malformed ``Tr`` line is an error.
    """
    p = Path(path)
    out: dict[str, Array] = {}
    for k, line in enumerate(read_text(p).splitlines(), start=1):
        if not line.strip():
            continue
        name, sep, values = line.partition(":")
        try:
            numbers = np.array(values.split(), dtype=float)
        except ValueError:
            numbers = np.empty(0)
        if sep and numbers.size == 12 and np.isfinite(numbers).all():
            out[name.strip()] = numbers.reshape(3, 4)
        elif name.strip() in TR_NAMES:
            raise InputError(p, f"expected '{name.strip()}: 12 numbers' (a row-major 3×4 matrix)", line=k)
    return out


def velodyne_poses(camera_poses: Array, Tr: Array) -> Array:
    """Camera-0 poses ``(N, 4, 4)`` as Velodyne poses: ``Tr⁻¹ · T_cam · Tr`` with ``Tr`` 3×4 or 4×4."""
    T = np.eye(4)
    T[:3, :] = np.asarray(Tr, dtype=float)[:3, :]
    return np.linalg.inv(T) @ np.asarray(camera_poses, dtype=float) @ T


class KittiDataset(ScanDataset):
    """A KITTI odometry sequence, streamed one :class:`Scan` at a time.

    Args:
        folder: the sequence folder (with ``velodyne/``), or the folder of ``.bin`` files.
        min_range, max_range: range limits in metres.
        calib: the calibration file (default ``calib.txt`` of the sequence).
        poses: the camera-0 ground truth (default ``poses.txt`` of the sequence, else KITTI's
            ``../../poses/NN.txt``).
        odometry: initial poses in the Velodyne frame (TUM or KITTI); default: identities.
        organize: put each scan on its range image (:func:`~.range_image.organize_scan`).
        lidar: what is known of the lidar (rings, elevations, azimuth bins); default: all
            estimated from each scan.

    Attributes:
        timestamps: ``(N,)`` scan times from ``times.txt`` (the scan numbers without it).
        calibration: the ``Tr`` matrix (4×4, Velodyne → camera 0), or ``None`` without calib.txt.
    """

    def __init__(self, folder: str | os.PathLike[str], min_range: float = 0.0, max_range: float = np.inf,
                 calib: str | os.PathLike[str] | None = None, poses: str | os.PathLike[str] | None = None,
                 odometry: str | os.PathLike[str] | None = None, organize: bool = True,
                 lidar: SpinningLidar | None = None):
        root = Path(folder)
        scans = scan_folder(root)
        if scans is None:
            raise InputError(root, f"no KITTI scans: expected {SCAN_FOLDER}/*{SCAN_SUFFIX} "
                                   f"or *{SCAN_SUFFIX} files")
        if scans != root:  # the sequence folder, with velodyne/
            sequence, search = root, [root]
        else:  # the folder of .bin files: velodyne/ itself, or files with their calib.txt beside them
            sequence = root.parent if root.name.lower() == SCAN_FOLDER else root
            search = [root] if sequence == root else [root, sequence]
        _, files = order_by_name_time([e.path for e in os.scandir(scans)
                                       if e.is_file() and e.name.lower().endswith(SCAN_SUFFIX)])
        name = sequence.resolve().name
        super().__init__(root, name, [f.number for f in files])
        check_range_limits(min_range, max_range)
        self.min_range, self.max_range = float(min_range), float(max_range)
        self._paths = [f.path for f in files]
        self._calib_path = Path(calib) if calib is not None else _first(search, "calib.txt")
        official = sequence.resolve().parent.parent / "poses"  # dataset/poses/NN.txt
        self._poses_path = Path(poses) if poses is not None else (
            _first(search, "poses.txt") or _first([official], f"{name}.txt"))
        self._odometry_path = Path(odometry) if odometry is not None else None
        self.organize, self.lidar = bool(organize), lidar
        for given, path in ((calib, self._calib_path), (poses, self._poses_path),
                            (odometry, self._odometry_path)):
            if given is not None and not path.is_file():
                raise InputError(path, "no such file")
        times_path = _first(search, "times.txt")
        self.calibration = self._read_tr()
        if self._poses_path is not None and self.calibration is None:
            raise InputError(self._poses_path, "the camera-0 poses need calib.txt's Tr (Velodyne → "
                                               "camera) to become Velodyne poses; no calib.txt with a "
                                               "Tr line found")
        self.timestamps = (self._read_times(times_path) if times_path is not None
                           else np.array(self.numbers, dtype=float))

    def _read_tr(self) -> Array | None:
        if self._calib_path is None:
            return None
        matrices = read_calib(self._calib_path)
        name = next((n for n in TR_NAMES if n in matrices), None)
        if name is None:
            return None
        T = np.eye(4)
        T[:3, :] = matrices[name]
        if abs(np.linalg.det(T[:3, :3]) - 1.0) > 1e-3:
            det = np.linalg.det(T[:3, :3])
            raise InputError(self._calib_path, f"Tr's rotation has determinant {det:.6g}, not 1: "
                                               "not a rigid transform")
        return T

    def _read_times(self, path: Path) -> Array:
        times = read_numeric_table(path, {1}, header=False)[:, 0]
        numbers = np.asarray(self.numbers)
        if times.size == numbers.size:
            return times.copy()
        if numbers.size and times.size > numbers.max():
            return times[numbers]
        raise InputError(path, f"{times.size} times for {numbers.size} scans (numbers "
                               f"{numbers.min()}..{numbers.max()}): one line per scan expected")

    def load(self, i: int) -> Scan:
        xyz, reflectance = read_velodyne_bin(self._paths[i])
        keep = range_mask(xyz, self.min_range, self.max_range)
        scan = Scan(index=self.numbers[i], points=xyz[keep], odometry_pose=self.odometry_poses[i],
                    timestamp=float(self.timestamps[i]), source=str(self._paths[i]),
                    extra={"intensity": reflectance[keep]})
        return organize_scan(scan, self.lidar) if self.organize else scan

    @cached_property
    def odometry_poses(self) -> Array:
        """``(N, 4, 4)`` initial poses from the ``odometry`` file, or identities."""
        if self._odometry_path is not None:
            return scan_ground_truth(self._odometry_path, self.numbers)
        return np.broadcast_to(np.eye(4), (len(self.numbers), 4, 4)).copy()

    @cached_property
    def ground_truth(self) -> Array | None:
        """``(N, 4, 4)`` true Velodyne poses (``Tr⁻¹ · T_cam · Tr``), or ``None`` without poses."""
        if self._poses_path is None:
            return None
        camera = read_kitti(self._poses_path)
        numbers = np.asarray(self.numbers)
        if camera.shape[0] != numbers.size and numbers.size and camera.shape[0] > numbers.max():
            camera = camera[numbers]  # a part of the sequence: row k is scan k
        elif camera.shape[0] != numbers.size:
            raise InputError(self._poses_path, f"{camera.shape[0]} poses for {numbers.size} scans "
                                               f"(numbers {numbers.min()}..{numbers.max()})")
        return velodyne_poses(camera, self.calibration)


def _first(folders: list[Path], name: str) -> Path | None:
    return next((f / name for f in folders if (f / name).is_file()), None)


def is_kitti(path: Path) -> bool:
    """A folder with ``velodyne/*.bin`` scans, or a folder of ``.bin`` files."""
    return path.is_dir() and scan_folder(path) is not None
