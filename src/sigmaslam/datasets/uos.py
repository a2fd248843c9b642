"""3DTK's "uos" scan format (the Hannover set's format): readers, writers and a streaming dataset.

A uos folder holds ``scanNNN.3d`` (one ``x y z`` per line, centimetres, left-handed frame with x
right, y up, z forward), ``scanNNN.pose`` (line 1: position ``x y z`` in cm; line 2: Euler angles
``θx θy θz`` in degrees with ``R = Rx(θx) Ry(θy) Rz(θz)``, ``p_world = R p_local + t``) and
optionally ``scanNNN.frames`` (lines of a column-major 4×4 matrix and an integer; the last line is
the final pose). Everything is converted once, at load time, to sigmaslam's right-handed metre
frame (x forward, y left, z up) with ``C`` = :data:`~sigmaslam.geometry.UOS_TO_RH`
(``docs/architecture.md``, "3DTK uos files"):

    p_rh = 0.01 · C · p_lh,        R_rh = C · R_lh · Cᵀ,        t_rh = 0.01 · C · t_lh.

Range limits drop the scanner's "no return" value (3276.7 cm) and points on the robot itself. An
optional ``metadata.json`` beside the scans may declare ``grid_shape`` ([rows, cols]),
``min_range``/``max_range`` (metres) and ``name``.
"""

from __future__ import annotations

import json
import os
import re
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..geometry import UOS_TO_RH, make_pose, matrix_to_xyz_euler, xyz_euler_to_matrix
from .base import ScanDataset, ScanPoints, check_range_limits, range_mask
from .grid import detect_grid
from .scan import Scan
from .sensor import SensorNoise, sensor_from_world_json
from .text import format_exact, format_fixed, read_numeric_table
from .trajectory import scan_ground_truth

Array = NDArray[np.float64]

#: the scanner's "no return" range in the 3DTK files, centimetres
NO_RETURN_CM = 3276.7
#: default range limits in metres: below MIN_RANGE is the robot itself (48 cm in the 3DTK scans),
#: above MAX_RANGE only the "no return" value (32.767 m) remains
MIN_RANGE = 0.5
MAX_RANGE = 32.7
#: file names beside the scans
METADATA_FILE = "metadata.json"
#: a synthetic world's description (true planes, the sensor model) beside its scans
WORLD_FILE = "world.json"
GROUND_TRUTH_FILE = "groundtruth.txt"

_SCAN_NAME = re.compile(r"^scan(\d+)\.3d$")
_AUTO = "auto"


# C is a signed permutation: (C p)_i = sign_i · p[axis_i], applied by indexing (exact, and far
# faster than a matrix product on an (N, 3) array); Cᵀ undoes it
_AXIS = np.argmax(np.abs(UOS_TO_RH), axis=1)
_SIGN = UOS_TO_RH[np.arange(3), _AXIS]
_AXIS_T = np.argmax(np.abs(UOS_TO_RH.T), axis=1)
_SIGN_T = UOS_TO_RH.T[np.arange(3), _AXIS_T]


def points_from_uos(p_cm: ArrayLike) -> Array:
    """3DTK points ``(N, 3)`` (cm, left-handed) → sigmaslam points (m, right-handed): ``0.01·C·p``."""
    return np.asarray(p_cm, dtype=float)[..., _AXIS] * _SIGN / 100.0


def points_to_uos(p: ArrayLike) -> Array:
    """sigmaslam points ``(N, 3)`` (m, right-handed) → 3DTK points (cm, left-handed): ``100·Cᵀ·p``."""
    return np.asarray(p, dtype=float)[..., _AXIS_T] * _SIGN_T * 100.0


def matrix_from_uos(T_lh: ArrayLike) -> Array:
    """3DTK pose matrix(es) (cm, left-handed) → sigmaslam pose(s): ``R = C R Cᵀ``, ``t = 0.01·C·t``."""
    T_lh = np.asarray(T_lh, dtype=float)
    R = UOS_TO_RH @ T_lh[..., :3, :3] @ UOS_TO_RH.T
    return make_pose(R, points_from_uos(T_lh[..., :3, 3]))


def matrix_to_uos(T: ArrayLike) -> Array:
    """sigmaslam pose matrix(es) → 3DTK pose matrix(es) (inverse of :func:`matrix_from_uos`)."""
    T = np.asarray(T, dtype=float)
    R = UOS_TO_RH.T @ T[..., :3, :3] @ UOS_TO_RH
    return make_pose(R, points_to_uos(T[..., :3, 3]))


def pose_from_uos(t_cm: ArrayLike, theta_deg: ArrayLike) -> Array:
    """A ``.pose`` file's position (cm) and angles ``θx θy θz`` (degrees) → 4×4 sigmaslam pose."""
    R_lh = xyz_euler_to_matrix(np.deg2rad(np.asarray(theta_deg, dtype=float)))
    return matrix_from_uos(make_pose(R_lh, t_cm))


def pose_to_uos(T: ArrayLike) -> tuple[Array, Array]:
    """4×4 sigmaslam pose → ``(position_cm, angles_deg)`` as a ``.pose`` file holds them."""
    T_lh = matrix_to_uos(T)
    return T_lh[..., :3, 3], np.rad2deg(matrix_to_xyz_euler(T_lh[..., :3, :3]))


def read_points(path: str | os.PathLike[str], min_range: float = MIN_RANGE, max_range: float = MAX_RANGE,
                grid_shape: tuple[int, int] | str | None = _AUTO) -> ScanPoints:
    """Read a ``scanNNN.3d`` file: points in metres, right-handed, range-filtered.

    Args:
        path: the ``.3d`` file (``x y z`` or ``x y z reflectance`` per line, cm, left-handed).
        min_range: drop points closer than this to the scanner (metres).
        max_range: drop points farther than this (metres); the default drops "no return".
        grid_shape: ``"auto"`` detects the sweep grid from the scanner order, a ``(rows, cols)``
            tuple declares it (it must match the number of lines), ``None`` skips it.

    Raises:
        InputError: for a malformed line (``path:line: message``) or a grid that does not fit.
    """
    check_range_limits(min_range, max_range)  # before reading, not after
    table = read_numeric_table(path, {3, 4})
    raw = points_from_uos(table[:, :3])
    if grid_shape == _AUTO:
        grid = detect_grid(raw)
    elif grid_shape is None:
        grid = None
    else:
        grid = (int(grid_shape[0]), int(grid_shape[1]))
        if grid[0] * grid[1] != raw.shape[0]:
            raise InputError(path, f"{raw.shape[0]} points do not form the declared "
                                   f"{grid[0]}×{grid[1]} grid")
    keep = range_mask(raw, min_range, max_range)
    refl = table[keep, 3].copy() if table.shape[1] == 4 else None
    return ScanPoints(raw[keep], grid, keep if grid is not None else None, refl)


def read_pose(path: str | os.PathLike[str]) -> Array:
    """Read a ``scanNNN.pose`` file as a 4×4 pose in sigmaslam's right-handed metre frame."""
    rows = read_numeric_table(path, {3}, header=False)
    if rows.shape[0] != 2:
        raise InputError(path, f"a pose file holds 2 lines (position in cm, angles in degrees), "
                               f"found {rows.shape[0]}")
    return pose_from_uos(rows[0], rows[1])


def read_frames(path: str | os.PathLike[str]) -> tuple[Array, NDArray[np.int64]]:
    """Read a ``scanNNN.frames`` file: poses ``(M, 4, 4)`` (sigmaslam frame) and their integer tags.

    Each line holds a column-major 4×4 matrix (3DTK frame, cm) and an integer; the last line is
    the final pose of the scan.
    """
    rows = read_numeric_table(path, {17}, header=False)
    if rows.shape[0] == 0:
        raise InputError(path, "a frames file needs at least one line")
    T_lh = np.swapaxes(rows[:, :16].reshape(-1, 4, 4), 1, 2)
    return matrix_from_uos(T_lh), rows[:, 16].astype(np.int64)


def write_points(path: str | os.PathLike[str], points: ArrayLike, decimals: int | None = None) -> None:
    """Write points ``(N, 3)`` (metres, right-handed) as a ``.3d`` file (cm, left-handed).

    ``decimals=None`` writes every value exactly (shortest round-trip form); an integer writes
    that many decimals of a centimetre with a fast vectorized formatter (1 → 0.1 mm).
    """
    p_cm = points_to_uos(np.asarray(points, dtype=float).reshape(-1, 3))
    if decimals is None:
        Path(path).write_text(format_exact(p_cm), encoding="utf-8")
    else:
        Path(path).write_bytes(format_fixed(p_cm, decimals))


def write_pose(path: str | os.PathLike[str], pose: ArrayLike) -> None:
    """Write a 4×4 pose (sigmaslam frame) as a ``.pose`` file (cm; degrees, ``R = Rx Ry Rz``)."""
    t_cm, theta = pose_to_uos(np.asarray(pose, dtype=float))
    Path(path).write_text(format_exact([t_cm, theta]), encoding="utf-8")


def write_frames(path: str | os.PathLike[str], poses: ArrayLike, tags: ArrayLike | None = None) -> None:
    """Write poses ``(M, 4, 4)`` (sigmaslam frame) as a ``.frames`` file (column-major, cm)."""
    T_lh = matrix_to_uos(np.asarray(poses, dtype=float).reshape(-1, 4, 4))
    tags = np.zeros(T_lh.shape[0], dtype=int) if tags is None else np.asarray(tags, dtype=int)
    cols = np.swapaxes(T_lh, 1, 2).reshape(-1, 16)
    lines = format_exact(cols).splitlines()
    Path(path).write_text("".join(f"{line} {int(tag)}\n" for line, tag in zip(lines, tags.tolist())),
                          encoding="utf-8")


def scan_file_name(number: int, suffix: str = ".3d") -> str:
    """``scanNNN<suffix>`` with at least three digits, as 3DTK names its files."""
    return f"scan{number:03d}{suffix}"


def read_metadata(folder: str | os.PathLike[str]) -> dict:
    """The folder's ``metadata.json`` (``{}`` when absent)."""
    path = Path(folder) / METADATA_FILE
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(path, f"cannot read metadata ({exc})") from exc
    if not isinstance(meta, dict):
        raise InputError(path, "metadata must be a JSON object")
    for key in ("min_range", "max_range"):
        value = meta.get(key, 0.0)
        try:
            number = isinstance(value, int | float) and not isinstance(value, bool)
            ok = number and 0.0 <= float(value) < np.inf
        except OverflowError:
            ok = False
        if not ok:
            raise InputError(path, f"{key} must be a finite number of metres >= 0, got {value!r:.40}")
    shape = meta.get("grid_shape", [1, 1])
    if not (isinstance(shape, list) and len(shape) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in shape)):
        raise InputError(path, f"grid_shape must be [rows, cols] (two positive integers), got {shape!r:.40}")
    if meta.get("min_range", MIN_RANGE) >= meta.get("max_range", MAX_RANGE):
        raise InputError(path, "min_range must be smaller than max_range")
    return meta


def find_scans(folder: str | os.PathLike[str]) -> list[tuple[int, Path]]:
    """``(number, path)`` of every ``scanNNN.3d`` in ``folder``, sorted by number (gaps allowed)."""
    found = []
    for entry in os.scandir(folder):
        m = _SCAN_NAME.match(entry.name)
        if m and entry.is_file():
            found.append((int(m.group(1)), Path(entry.path)))
    found.sort()
    return found


def _declared_sensor(folder: Path) -> SensorNoise | None:
    """The sensor noise model a synthetic world's ``world.json`` declares (``"scanner"``), else None
    (a real uos folder does not say which laser recorded it)."""
    path = folder / WORLD_FILE
    if not path.is_file():
        return None
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(path, f"cannot read the world description ({exc})") from exc
    return sensor_from_world_json(info.get("scanner")) if isinstance(info, dict) else None


class UosDataset(ScanDataset):
    """A folder of uos scans, streamed one :class:`Scan` at a time.

    ``len(ds)`` scans, ``ds[i]`` reads the i-th (by scan number), iteration reads them in order;
    only the scan being read sits in memory. ``ground_truth`` comes from ``groundtruth.txt``
    (TUM or KITTI, see :func:`~sigmaslam.datasets.trajectory.scan_ground_truth`) when present.

    Args:
        folder: the folder of ``scanNNN.3d`` / ``scanNNN.pose`` files, or one ``.3d`` file (a
            one-scan dataset).
        min_range, max_range: range limits in metres (default: ``metadata.json``, else
            :data:`MIN_RANGE`, :data:`MAX_RANGE`).
        grid_shape: ``"auto"`` (``metadata.json``'s ``grid_shape`` if given, else detection per
            scan), a ``(rows, cols)`` tuple, or ``None`` for unorganized.
        ground_truth: the trajectory file name inside the folder (or a path).

    Raises:
        InputError: no scans, or a ``.3d`` without its ``.pose``.
    """

    def __init__(self, folder: str | os.PathLike[str], min_range: float | None = None,
                 max_range: float | None = None, grid_shape: tuple[int, int] | str | None = _AUTO,
                 ground_truth: str | os.PathLike[str] = GROUND_TRUTH_FILE):
        root = Path(folder)
        if root.is_file():
            m = _SCAN_NAME.match(root.name)
            if not m:
                raise InputError(root, "not a uos scan file (expected a name like scan000.3d)")
            scans = [(int(m.group(1)), root)]
            folder_path = root.parent
        elif root.is_dir():
            scans = find_scans(root)
            folder_path = root
            if not scans:
                raise InputError(root, "no scanNNN.3d files in this folder")
        else:
            raise InputError(root, "no such file or folder")
        meta = read_metadata(folder_path)
        super().__init__(root, str(meta.get("name", folder_path.resolve().name)), [n for n, _ in scans])
        self.folder = folder_path
        self.metadata = meta
        self.min_range = float(meta.get("min_range", MIN_RANGE) if min_range is None else min_range)
        self.max_range = float(meta.get("max_range", MAX_RANGE) if max_range is None else max_range)
        check_range_limits(self.min_range, self.max_range)
        if grid_shape == _AUTO and "grid_shape" in meta:
            grid_shape = tuple(int(v) for v in meta["grid_shape"])
        self.grid_shape = grid_shape
        self._points_paths = [p for _, p in scans]
        self._pose_paths = [p.with_suffix(".pose") for p in self._points_paths]
        for p3d, pose in zip(self._points_paths, self._pose_paths):
            if not pose.is_file():
                raise InputError(pose, f"missing pose file for {p3d.name} (every scanNNN.3d needs its "
                                       f"scanNNN.pose)")
        self.sensor = _declared_sensor(folder_path)
        gt = Path(ground_truth)
        self._ground_truth_path = gt if gt.is_absolute() else folder_path / gt

    def load(self, i: int) -> Scan:
        path = self._points_paths[i]
        pts = read_points(path, self.min_range, self.max_range, self.grid_shape)
        extra: dict = {}
        if pts.reflectance is not None:
            extra["reflectance"] = pts.reflectance
        frames = path.with_suffix(".frames")
        if frames.is_file():
            extra["final_pose"] = read_frames(frames)[0][-1]
        return Scan(index=self.numbers[i], points=pts.points, odometry_pose=read_pose(self._pose_paths[i]),
                    grid_shape=pts.grid_shape, valid=pts.valid, timestamp=float(self.numbers[i]),
                    source=str(path), extra=extra, sensor=self.sensor)

    @cached_property
    def odometry_poses(self) -> Array:
        """``(N, 4, 4)`` the ``.pose`` of every scan (the initial, odometry-based estimates)."""
        if not self._pose_paths:
            return np.empty((0, 4, 4))
        return np.stack([read_pose(p) for p in self._pose_paths])

    @cached_property
    def ground_truth(self) -> Array | None:
        """``(N, 4, 4)`` true poses from ``groundtruth.txt``, aligned with the scans, or ``None``."""
        if not self._ground_truth_path.is_file():
            return None
        return scan_ground_truth(self._ground_truth_path, self.numbers)
