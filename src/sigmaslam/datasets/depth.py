"""Folders of 16-bit depth images as organized scan datasets (RGB-D cameras: Kinect, TUM RGB-D).

Each depth image becomes one :class:`~.scan.Scan`: every pixel ``(u, v)`` with raw value
``D > 0`` is back-projected through the pinhole intrinsics to the camera frame (x right, y down,
z forward, the optical convention)::

    z = D / depth_scale,    x = (u − cx) z / fx,    y = (v − cy) z / fy

and then turned into sigmaslam's sensor frame (x forward, y left, z up) by the signed
permutation ``p = C p_cam`` with ``C`` = :data:`CAMERA_TO_RH` (``x = z_cam, y = −x_cam,
z = −y_cam``). The image is the organized grid: ``grid_shape = (height, width)`` in row-major
pixel order, ``valid`` marks the pixels that kept a point (``D > 0`` and within the range limits),
so the plane extractor can use grid neighbourhoods.

Two layouts are recognised (:func:`detect_layout`):

* **TUM RGB-D** (Sturm et al., IROS 2012): ``depth.txt`` lists ``timestamp filename`` of the depth
  PNGs (16-bit, ``depth_scale = 5000`` per metre); ``groundtruth.txt`` holds
  ``t tx ty tz qx qy qz qw`` camera-to-world poses of the motion-capture system, whose world frame
  has z up: it is kept as it is, only the camera axes are converted (``R = R_wc Cᵀ``). A depth
  frame gets the ground-truth pose nearest in time when it lies within ``tolerance`` seconds
  (0.02 s, as TUM's ``associate.py``); frames with none are left out. Default intrinsics: the
  TUM "ROS default" ``fx = fy = 525, cx = 319.5, cy = 239.5``. The initial (odometry) poses come
  from an optional ``odometry.txt`` in the same TUM format (matched the same way), else identity.
* **slambook** (``gaoxiang12/slambook2``, ch5/rgbd; ``../shared/data/kinect-5frames``): ``depth/N.pgm``
  (or ``.png``) for N = 1, 2, …, and ``pose.txt`` with one ``tx ty tz qx qy qz qw`` line per frame,
  camera-to-world, in a world frame with the camera's axis convention (the first camera's,
  roughly): both frames are converted (``R = C R_wc Cᵀ``, ``t = C t_wc``) so z points up when
  the camera was held level. Defaults: ``fx = 518, fy = 519, cx = 325.5, cy = 253.5``,
  ``depth_scale = 1000`` (millimetres). These poses are the source's reference poses, used as the
  initial (odometry) poses; ``poses_as_truth=True`` also offers them as ground truth.

Every scan carries the sensor's point noise model
(:class:`~sigmaslam.datasets.sensor.DepthCameraNoise`: ``σ_z = k z²`` with Khoshelham & Elberink's
``k``, half a pixel across the image, the folder's focal lengths), from which the plane extractor
computes each plane's covariance.

An optional ``camera.json`` in the folder (``{"fx": .., "fy": .., "cx": .., "cy": ..,
"depth_scale": ..}``, any subset) overrides the layout's defaults; constructor arguments override
both.

Depth images: binary PGM (``P5``, maxval ≤ 65535, two bytes big-endian per pixel when maxval > 255,
as the Netpbm format says) read exactly with numpy; 16-bit grayscale PNG read with Pillow (exact:
see ``tests/test_datasets_depth.py``).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError, ParameterError
from ..geometry import make_pose
from .base import ScanDataset, check_range_limits
from .scan import Scan
from .sensor import DEPTH_PIXEL_SIGMA, KINECT_DEPTH_K, DepthCameraNoise
from .text import read_numeric_table, read_text
from .trajectory import read_tum, tum_rows_to_poses

Array = NDArray[np.float64]

__all__ = [
    "CAMERA_TO_RH",
    "DepthFolderDataset",
    "Intrinsics",
    "associate_nearest",
    "backproject",
    "detect_layout",
    "read_depth_image",
    "read_pgm",
    "read_png16",
]

#: sigmaslam sensor frame (x forward, y left, z up) from the optical camera frame (x right, y down,
#: z forward): ``p = CAMERA_TO_RH @ p_cam``
CAMERA_TO_RH: Array = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
DEPTH_SUFFIXES = (".png", ".pgm")
CAMERA_FILE = "camera.json"
TUM_DEPTH_LIST = "depth.txt"
TUM_GROUND_TRUTH = "groundtruth.txt"
TUM_ODOMETRY = "odometry.txt"
#: default largest range (m) of a depth folder's points. The Kinect's specified operating range is
#: 0.8-4 m; its depth noise σ_z ≈ 1.4e-3·z² m (Khoshelham & Elberink, Sensors 2012) reaches 3.6 cm
#: at 5 m, and its disparity quantization step grows as z² too, so a plane fitted to farther points
#: carries errors of several degrees that are systematic over the plane (not the independent point
#: noise its fit covariance assumes): on the Kinect frames such planes at 7-9 m turned the estimated
#: orientation by 6° where the odometry was within 0.3°.
DEPTH_MAX_RANGE = 5.0
SLAMBOOK_POSES = "pose.txt"
SLAMBOOK_DEPTH_DIR = "depth"
#: largest time difference (s) between a depth frame and its ground-truth pose (TUM's associate.py)
DEFAULT_TOLERANCE = 0.02


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels) and the raw depth units per metre."""

    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float

    def check(self, where: str) -> None:
        vals = (self.fx, self.fy, self.cx, self.cy, self.depth_scale)
        if not all(np.isfinite(vals)) or self.fx <= 0 or self.fy <= 0 or self.depth_scale <= 0:
            raise ParameterError(f"{where}: intrinsics need finite fx, fy, depth_scale > 0 and "
                                 f"finite cx, cy; got {self}")


#: the layouts' defaults (see the module docstring)
TUM_INTRINSICS = Intrinsics(525.0, 525.0, 319.5, 239.5, 5000.0)
SLAMBOOK_INTRINSICS = Intrinsics(518.0, 519.0, 325.5, 253.5, 1000.0)


# --- depth images ----------------------------------------------------------------------------------

def _pgm_header(data: bytes, path: Path) -> tuple[list[int], int]:
    """The four header fields (magic excluded: width, height, maxval) and the offset of the pixels."""
    fields: list[int] = []
    pos = 2
    while len(fields) < 3:
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if pos < len(data) and data[pos:pos + 1] == b"#":  # a comment runs to the end of the line
            end = data.find(b"\n", pos)
            pos = len(data) if end < 0 else end + 1
            continue
        start = pos
        while pos < len(data) and data[pos:pos + 1].isdigit():
            pos += 1
        if pos == start:
            raise InputError(path, "malformed PGM header (expected width, height and maxval)")
        fields.append(int(data[start:pos]))
    if pos >= len(data) or not data[pos:pos + 1].isspace():
        raise InputError(path, "malformed PGM header (no whitespace after maxval)")
    return fields, pos + 1


def read_pgm(path: str | os.PathLike[str]) -> NDArray[np.uint16]:
    """A binary PGM (``P5``) image as ``(height, width)`` uint16, exactly as stored.

    maxval ≤ 255: one byte per pixel; 256 ≤ maxval ≤ 65535: two bytes, most significant first.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(p, f"cannot read image ({exc.strerror})") from None
    if data[:2] != b"P5":
        raise InputError(p, "not a binary PGM (P5) image")
    (width, height, maxval), offset = _pgm_header(data, p)
    if width < 1 or height < 1 or not 1 <= maxval <= 65535:
        raise InputError(p, f"PGM size {width}x{height} or maxval {maxval} out of range")
    dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
    need = width * height * dtype.itemsize
    if len(data) - offset < need:
        raise InputError(p, f"PGM data truncated: {len(data) - offset} bytes for a {width}x{height} "
                            f"image needing {need}")
    img = np.frombuffer(data, dtype=dtype, count=width * height, offset=offset).reshape(height, width)
    return img.astype(np.uint16)


def read_png16(path: str | os.PathLike[str]) -> NDArray[np.uint16]:
    """A 16-bit single-channel PNG as ``(height, width)`` uint16 (Pillow; values kept exactly)."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    try:
        with Image.open(p) as img:
            mode = img.mode
            if mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise InputError(p, f"expected a 16-bit single-channel depth image, found mode {mode}")
            arr = np.array(img)
    except FileNotFoundError:
        raise InputError(p, "no such file") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise InputError(p, f"cannot read PNG ({exc})") from None
    if arr.dtype != np.uint16:
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise InputError(p, "depth values outside 0..65535")
        arr = arr.astype(np.uint16)
    return arr


def read_depth_image(path: str | os.PathLike[str]) -> NDArray[np.uint16]:
    """A depth image (``.pgm`` or ``.png``) as raw uint16 ``(height, width)``."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pgm":
        return read_pgm(p)
    if suffix == ".png":
        return read_png16(p)
    raise InputError(p, f"unsupported depth image type {p.suffix!r} (expected .png or .pgm)")


def backproject(depth: ArrayLike, intrinsics: Intrinsics, min_range: float = 0.0,
                max_range: float = np.inf) -> tuple[Array, NDArray[np.bool_]]:
    """Points of a raw depth image in sigmaslam's sensor frame, and the mask of pixels kept.

    Returns ``(points (M, 3), valid (H·W,))``: the points of the pixels with ``D > 0`` whose range
    ``‖p‖`` lies in ``[min_range, max_range]``, in row-major pixel order, ``p = C p_cam`` with
    ``p_cam = ((u − cx) z / fx, (v − cy) z / fy, z)`` and ``z = D / depth_scale``.
    """
    check_range_limits(min_range, max_range)
    d = np.asarray(depth)
    if d.ndim != 2:
        raise ParameterError(f"a depth image is 2-D, got shape {d.shape}")
    h, w = d.shape
    z = d.reshape(-1).astype(np.float64) / intrinsics.depth_scale
    u = np.tile(np.arange(w, dtype=np.float64), h)
    v = np.repeat(np.arange(h, dtype=np.float64), w)
    x_cam = (u - intrinsics.cx) * z / intrinsics.fx
    y_cam = (v - intrinsics.cy) * z / intrinsics.fy
    pts = np.column_stack([z, -x_cam, -y_cam])  # C p_cam, applied as the permutation it is
    valid = z > 0.0
    if min_range > 0.0 or np.isfinite(max_range):
        r = np.linalg.norm(pts, axis=1)
        valid &= (r >= min_range) & (r <= max_range)
    return pts[valid], valid


# --- layouts and poses -----------------------------------------------------------------------------

def detect_layout(folder: str | os.PathLike[str]) -> str | None:
    """``"tum"`` (a ``depth.txt``), ``"slambook"`` (``pose.txt``, a ``depth/`` folder of images) or None."""
    p = Path(folder)
    if not p.is_dir():
        return None
    if (p / TUM_DEPTH_LIST).is_file():
        return "tum"
    d = p / SLAMBOOK_DEPTH_DIR
    if (p / SLAMBOOK_POSES).is_file() and d.is_dir() and any(
            Path(e.name).suffix.lower() in DEPTH_SUFFIXES for e in os.scandir(d)):
        return "slambook"
    return None


def read_tum_list(path: Path) -> tuple[Array, list[Path]]:
    """A TUM ``depth.txt``: timestamps and image paths (relative to its folder), in file order."""
    times: list[float] = []
    files: list[Path] = []
    for ln, raw in enumerate(read_text(path).replace("\r\n", "\n").split("\n"), start=1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        tok = text.split()
        if len(tok) != 2:
            raise InputError(path, f"expected 'timestamp filename', got {text!r}", line=ln)
        try:
            t = float(tok[0])
        except ValueError:
            raise InputError(path, f"timestamp {tok[0]!r} is not a number", line=ln) from None
        if not np.isfinite(t):
            raise InputError(path, "timestamp must be finite", line=ln)
        if times and t < times[-1]:
            raise InputError(path, f"timestamp {tok[0]} goes back (previous {times[-1]!r})", line=ln)
        times.append(t)
        files.append(path.parent / tok[1])
    if not files:
        raise InputError(path, "lists no depth images")
    return np.asarray(times), files


def associate_nearest(times: ArrayLike, reference: ArrayLike, tolerance: float) -> NDArray[np.int64]:
    """For every time, the index of the nearest ``reference`` time, or −1 when farther than ``tolerance``.

    Ties go to the earlier reference time. ``reference`` need not be sorted.
    """
    t = np.asarray(times, dtype=float)
    ref = np.asarray(reference, dtype=float)
    if ref.size == 0:
        return np.full(t.shape, -1, dtype=np.int64)
    order = np.argsort(ref, kind="stable")
    s = ref[order]
    hi = np.clip(np.searchsorted(s, t, side="left"), 1, max(s.size - 1, 1))
    lo = hi - 1
    if s.size == 1:
        lo = hi = np.zeros_like(hi)
    pick = np.where(np.abs(t - s[lo]) <= np.abs(s[hi] - t), lo, hi)
    out = order[pick].astype(np.int64)
    out[np.abs(s[pick] - t) > tolerance] = -1
    return out


def _camera_json(folder: Path, base: Intrinsics) -> Intrinsics:
    path = folder / CAMERA_FILE
    if not path.is_file():
        return base
    try:
        data = json.loads(read_text(path))
    except json.JSONDecodeError as exc:
        raise InputError(path, f"not valid JSON: {exc}") from None
    known = {"fx", "fy", "cx", "cy", "depth_scale"}
    if not isinstance(data, dict) or set(data) - known:
        raise InputError(path, f"expected an object with keys among {', '.join(sorted(known))}")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in data.values()):
        raise InputError(path, "intrinsics must be numbers")
    return replace(base, **{k: float(v) for k, v in data.items()})


def _sensor_poses(T_wc: Array, convert_world: bool) -> Array:
    """Camera-to-world poses → sigmaslam sensor poses: ``R_wc Cᵀ`` (and ``C·`` on the world side)."""
    R = T_wc[:, :3, :3] @ CAMERA_TO_RH.T
    t = T_wc[:, :3, 3]
    if convert_world:
        R = CAMERA_TO_RH @ R
        t = t @ CAMERA_TO_RH.T
    return make_pose(R, t)


class DepthFolderDataset(ScanDataset):
    """A folder of depth images (TUM RGB-D or slambook layout) streamed as organized scans.

    Args:
        folder: the dataset folder.
        layout: ``"tum"``, ``"slambook"`` or None (detected).
        fx, fy, cx, cy, depth_scale: override the intrinsics (layout default, then ``camera.json``).
        min_range, max_range: range limits in metres (zero depth is always dropped); the default
            :data:`DEPTH_MAX_RANGE` is the range beyond which a structured-light depth camera's
            points stop being useful for planes.
        tolerance: TUM layout: largest time difference between a frame and its pose (s).
        poses_as_truth: slambook layout: also give ``pose.txt`` as ``ground_truth``.
    """

    def __init__(self, folder: str | os.PathLike[str], layout: str | None = None, *,
                 fx: float | None = None, fy: float | None = None, cx: float | None = None,
                 cy: float | None = None, depth_scale: float | None = None,
                 min_range: float = 0.0, max_range: float = DEPTH_MAX_RANGE,
                 tolerance: float = DEFAULT_TOLERANCE, poses_as_truth: bool = False):
        root = Path(folder)
        if not root.is_dir():
            raise InputError(root, "not a folder (a depth dataset is a folder)")
        found = detect_layout(root)
        layout = found if layout is None else layout
        if layout not in ("tum", "slambook"):
            raise InputError(root, "not a depth-image folder: expected depth.txt (TUM RGB-D) or "
                                   "pose.txt with a depth/ folder of images (slambook)"
                             if layout is None else f"unknown depth layout {layout!r} (tum or slambook)")
        check_range_limits(min_range, max_range)
        if not tolerance >= 0.0:
            raise ParameterError(f"tolerance must be >= 0 s, got {tolerance}")
        self.layout = layout
        self.min_range, self.max_range = float(min_range), float(max_range)
        base = TUM_INTRINSICS if layout == "tum" else SLAMBOOK_INTRINSICS
        intr = _camera_json(root, base)
        given = {k: float(v) for k, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy),
                                          ("depth_scale", depth_scale)) if v is not None}
        self.intrinsics = replace(intr, **given)
        self.intrinsics.check(str(root))
        self.n_unmatched = 0
        intr = self.intrinsics
        self.sensor = DepthCameraNoise(KINECT_DEPTH_K, DEPTH_PIXEL_SIGMA, intr.fx, intr.fy)
        if layout == "tum":
            self._init_tum(root, tolerance)
        else:
            self._init_slambook(root, poses_as_truth)
        super().__init__(root, root.resolve().name, self._numbers)

    def _init_tum(self, root: Path, tolerance: float) -> None:
        times, files = read_tum_list(root / TUM_DEPTH_LIST)
        gt_path = root / TUM_GROUND_TRUTH
        truth: Array | None = None
        keep = np.arange(times.size)
        if gt_path.is_file():
            gt_t, gt_T = read_tum(gt_path)
            match = associate_nearest(times, gt_t, tolerance)
            keep = np.flatnonzero(match >= 0)
            if keep.size == 0:
                raise InputError(gt_path, f"no pose within {tolerance:g} s of any depth frame")
            self.n_unmatched = int(times.size - keep.size)
            truth = _sensor_poses(gt_T[match[keep]], convert_world=False)
        odo_path = root / TUM_ODOMETRY
        if odo_path.is_file():
            od_t, od_T = read_tum(odo_path)
            match = associate_nearest(times[keep], od_t, tolerance)
            if np.any(match < 0):
                k = int(keep[np.flatnonzero(match < 0)[0]])
                raise InputError(odo_path, f"no pose within {tolerance:g} s of depth frame {files[k].name}")
            odo = _sensor_poses(od_T[match], convert_world=False)
        else:
            odo = np.broadcast_to(np.eye(4), (keep.size, 4, 4)).copy()
        self._times = times[keep]
        self._paths = [files[k] for k in keep]
        self._numbers = list(range(keep.size))
        self._odometry, self._truth = odo, truth

    def _init_slambook(self, root: Path, poses_as_truth: bool) -> None:
        folder = root / SLAMBOOK_DEPTH_DIR
        images: dict[int, Path] = {}
        for e in os.scandir(folder):
            p = Path(e.path)
            if p.suffix.lower() not in DEPTH_SUFFIXES:
                continue
            if not p.stem.isdigit():
                raise InputError(p, "slambook depth images are named N.pgm or N.png (N = 1, 2, ...)")
            n = int(p.stem)
            if n in images:
                raise InputError(p, f"frame {n} also given as {images[n].name}")
            images[n] = p
        numbers = sorted(images)
        pose_path = root / SLAMBOOK_POSES
        rows = read_numeric_table(pose_path, {7}, header=False)
        if numbers[0] < 1 or numbers[-1] > rows.shape[0]:
            raise InputError(pose_path, f"{rows.shape[0]} poses (one per line, frame N on line N) cannot "
                                        f"cover frames {numbers[0]}..{numbers[-1]}")
        _, T_wc = tum_rows_to_poses(np.column_stack([np.zeros(rows.shape[0]), rows]))
        poses = _sensor_poses(T_wc[np.asarray(numbers) - 1], convert_world=True)
        self._times = np.asarray(numbers, dtype=float)
        self._paths = [images[n] for n in numbers]
        self._numbers = numbers
        self._odometry = poses
        self._truth = poses.copy() if poses_as_truth else None

    def load(self, i: int) -> Scan:
        raw = read_depth_image(self._paths[i])
        pts, valid = backproject(raw, self.intrinsics, self.min_range, self.max_range)
        return Scan(index=self.numbers[i], points=pts, odometry_pose=self._odometry[i].copy(),
                    grid_shape=(int(raw.shape[0]), int(raw.shape[1])), valid=valid,
                    timestamp=float(self._times[i]), source=str(self._paths[i]),
                    extra={"intrinsics": asdict(self.intrinsics)}, sensor=self.sensor)

    @cached_property
    def odometry_poses(self) -> Array:
        """``(N, 4, 4)`` initial poses (sigmaslam sensor frame, see the module docstring)."""
        return self._odometry.copy()

    @cached_property
    def ground_truth(self) -> Array | None:
        """``(N, 4, 4)`` true poses (TUM ``groundtruth.txt``), or None."""
        return None if self._truth is None else self._truth.copy()

    @property
    def timestamps(self) -> Array:
        """``(N,)`` the frames' times (TUM: seconds; slambook: the frame numbers)."""
        return self._times.copy()
