"""Scan datasets: readers and writers (3DTK uos, trajectories, point folders) and the synthetic campus.

The entry points: :func:`open_dataset` (any registered format, auto-detected),
:func:`register_loader` (add a format), :class:`UosDataset`, :class:`PointFolderDataset`, and the
synthetic campus in :mod:`sigmaslam.datasets.campus` (``generate_campus``,
``ensure_default_campus``).
"""

from .base import ScanDataset
from .pointfolder import PointFolderDataset
from .registry import available_loaders, open_dataset, register_loader
from .scan import Scan
from .uos import UosDataset

__all__ = [
    "PointFolderDataset",
    "Scan",
    "ScanDataset",
    "UosDataset",
    "available_loaders",
    "open_dataset",
    "register_loader",
]
