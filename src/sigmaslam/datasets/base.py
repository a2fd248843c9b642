"""What every scan dataset offers: a sized, indexable, streaming sequence of :class:`Scan`.

A dataset knows where its scans are but reads one only when asked (``dataset[i]`` or during
iteration), so a 468-scan set never sits in memory at once. Subclasses implement
:meth:`ScanDataset.load` and fill ``numbers`` (the scan numbers, in order).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import ParameterError
from .scan import Scan

Array = NDArray[np.float64]


@dataclass
class ScanPoints:
    """The points of one scan file after conversion and range filtering.

    Attributes:
        points: ``(N, 3)`` kept points in metres, right-handed, in file order.
        grid_shape: ``(rows, cols)`` of the file's organized grid (rows = sweeps), or ``None``.
        valid: ``(rows * cols,)`` mask of the grid cells kept (``None`` when unorganized).
        reflectance: ``(N,)`` fourth column when the file has one, else ``None``.
    """

    points: Array
    grid_shape: tuple[int, int] | None
    valid: NDArray[np.bool_] | None
    reflectance: Array | None = None


def check_range_limits(min_range: float, max_range: float) -> None:
    """Raise :class:`ParameterError` unless ``0 <= min_range < max_range``."""
    if not 0.0 <= min_range < max_range:
        raise ParameterError(f"need 0 <= min_range < max_range, got {min_range} and {max_range}")


def range_mask(points: Array, min_range: float, max_range: float) -> NDArray[np.bool_]:
    """Which points are finite, not at the origin and within ``[min_range, max_range]`` metres."""
    check_range_limits(min_range, max_range)
    with np.errstate(invalid="ignore", over="ignore"):  # a 1e308 coordinate is dropped, not warned
        r = np.linalg.norm(points, axis=1)
        return np.isfinite(r) & (r > 0.0) & (r >= min_range) & (r <= max_range)


class ScanDataset:
    """Base class of the scan datasets (uos folders, folders of point files, ...).

    Attributes:
        root: the folder (or file) the dataset was opened from.
        name: a short name for reports (the folder name unless the dataset says otherwise).
        numbers: the scan numbers in dataset order (``dataset[i]`` is scan ``numbers[i]``).
    """

    def __init__(self, root: Path, name: str, numbers: list[int]):
        self.root = root
        self.name = name
        self.numbers = numbers

    def __len__(self) -> int:
        return len(self.numbers)

    def __getitem__(self, i: int) -> Scan:
        n = len(self.numbers)
        if not isinstance(i, int | np.integer):
            raise TypeError(f"dataset indices must be integers, not {type(i).__name__}")
        if not -n <= i < n:
            raise IndexError(f"scan index {i} out of range for a dataset of {n} scans")
        return self.load(int(i) % n)

    def __iter__(self) -> Iterator[Scan]:
        for i in range(len(self.numbers)):
            yield self.load(i)

    def load(self, i: int) -> Scan:
        """Read scan ``i`` (0-based position in the dataset)."""
        raise NotImplementedError

    @property
    def odometry_poses(self) -> NDArray[np.float64]:
        """``(N, 4, 4)`` initial (odometry) pose of every scan, without reading the points."""
        raise NotImplementedError

    @property
    def ground_truth(self) -> NDArray[np.float64] | None:
        """``(N, 4, 4)`` true poses aligned with the scans, or ``None`` when the dataset has none."""
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r}, {len(self)} scans)"
