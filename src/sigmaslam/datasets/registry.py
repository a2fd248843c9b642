"""Dataset loaders by name, so a user can add a format (as KISS-ICP's dataloaders do).

A loader is a factory ``factory(path, **options) -> dataset`` (anything with ``len``, integer
indexing and iteration yielding :class:`~.scan.Scan`, ideally a :class:`~.base.ScanDataset`) plus
an optional ``detect(path) -> bool`` used by :func:`open_dataset` when no format is named. Loaders
registered later are tried first, so a user's loader can claim paths a built-in would take.
Built-ins: ``uos`` (3DTK scan folders, the Hannover layout), ``points`` (folders of
``.npy``/``.ply``/``.pcd``/``.xyz`` files plus a poses file, named by time or number), ``depth``
(folders of 16-bit depth images: the TUM RGB-D and slambook layouts, :mod:`.depth`), ``kitti``
(the KITTI odometry layout, :mod:`.kitti`) and ``rosbag`` (ROS 1/ROS 2 bags and MCAP files,
:mod:`.rosbag`, with the optional extra ``ros``).

Example::

    from sigmaslam.datasets.registry import register_loader, open_dataset
    register_loader("mylidar", MyLidarDataset, detect=lambda p: (p / "mylidar.yaml").exists())
    ds = open_dataset("recordings/run1")
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import InputError, ParameterError
from .depth import DepthFolderDataset, detect_layout
from .kitti import KittiDataset, is_kitti
from .pointfiles import POINT_SUFFIXES
from .pointfolder import PointFolderDataset
from .rosbag import RosbagDataset, is_rosbag
from .uos import UosDataset, find_scans


@dataclass(frozen=True)
class Loader:
    """A registered dataset format."""

    name: str
    factory: Callable[..., Any]
    detect: Callable[[Path], bool] | None
    description: str


_LOADERS: dict[str, Loader] = {}


def register_loader(name: str, factory: Callable[..., Any], detect: Callable[[Path], bool] | None = None,
                    description: str = "") -> None:
    """Register (or replace) the loader ``name``; ``detect`` makes it eligible for auto-detection."""
    _LOADERS.pop(name, None)
    _LOADERS[name] = Loader(name, factory, detect, description)


def available_loaders() -> dict[str, str]:
    """Registered format names and their descriptions."""
    return {name: loader.description for name, loader in _LOADERS.items()}


def detect_format(path: str | os.PathLike[str]) -> str:
    """The name of the first loader (latest registered first) that recognises ``path``."""
    p = Path(path)
    if not p.exists():
        raise InputError(p, "no such file or folder")
    for loader in reversed(list(_LOADERS.values())):
        if loader.detect is not None and loader.detect(p):
            return loader.name
    raise InputError(p, f"cannot tell the dataset format; name one with --format (data.format): "
                        f"{', '.join(_LOADERS)}")


def open_dataset(path: str | os.PathLike[str], format: str | None = None, **options: Any) -> Any:
    """Open the dataset at ``path`` with the named loader, or the detected one when ``format`` is None.

    ``options`` go to the loader's factory (e.g. ``min_range``, ``max_range``).
    """
    name = detect_format(path) if format is None else format
    if name not in _LOADERS:
        raise ParameterError(f"unknown dataset format {name!r}; known: {', '.join(_LOADERS)}")
    return _LOADERS[name].factory(Path(path), **options)


def _is_uos(p: Path) -> bool:
    if p.is_file():
        return p.suffix == ".3d"
    return p.is_dir() and bool(find_scans(p))


def _is_point_folder(p: Path) -> bool:
    if p.is_file():
        return p.suffix.lower() in POINT_SUFFIXES
    return p.is_dir() and any(Path(e.name).suffix.lower() in POINT_SUFFIXES for e in os.scandir(p))


register_loader("points", PointFolderDataset, _is_point_folder,
                "folder of .npy/.ply/.pcd/.xyz point files (metres) + poses.txt (TUM or KITTI)")
register_loader("uos", UosDataset, _is_uos,
                "3DTK uos folder: scanNNN.3d (cm, left-handed) + scanNNN.pose, groundtruth.txt")
register_loader("depth", DepthFolderDataset, lambda p: detect_layout(p) is not None,
                "16-bit depth images: TUM RGB-D (depth.txt, groundtruth.txt) or slambook (pose.txt, depth/)")
register_loader("kitti", KittiDataset, is_kitti,
                "KITTI odometry sequence: velodyne/*.bin (float32 x y z r), calib.txt (Tr), times.txt, poses")
register_loader("rosbag", RosbagDataset, is_rosbag,
                "ROS 1 .bag, ROS 2 bag folder or .mcap/.db3 file: sensor_msgs/PointCloud2 + Odometry or /tf "
                "(extra 'ros')")
