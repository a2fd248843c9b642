"""Trajectory files as evo reads them: TUM (``t tx ty tz qx qy qz qw``) and KITTI (row-major 3×4).

Both hold poses ``T`` with ``p_world = R p_local + t`` in metres. TUM quaternions are in the order
``qx qy qz qw``. Values are separated by single spaces (evo splits on one space) and written with
Python's shortest round-trip float format, so a written trajectory reads back unchanged.
:func:`scan_ground_truth` matches a trajectory file to the scans of a dataset.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from ..geometry import make_pose, matrix_to_quaternion, quaternion_to_matrix
from .text import data_line_number, format_exact, read_numeric_table, read_text

Poses = NDArray[np.float64]

TUM_COLUMNS = 8
KITTI_COLUMNS = 12


@dataclass
class Trajectory:
    """Poses read from a file: ``poses`` ``(N, 4, 4)``, TUM ``timestamps`` (``None`` for KITTI)."""

    poses: Poses
    timestamps: NDArray[np.float64] | None
    format: str


def _check_poses(poses: ArrayLike) -> Poses:
    T = np.asarray(poses, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"poses must have shape (N, 4, 4), got {T.shape}")
    return T


def _write_rows(path: str | os.PathLike[str], rows: NDArray[np.float64], header: str = "") -> None:
    Path(path).write_text(header + format_exact(rows), encoding="utf-8")


def tum_rows_to_poses(rows: NDArray[np.float64]) -> tuple[NDArray[np.float64], Poses]:
    """Timestamps and poses from TUM rows ``(N, 8)``."""
    return rows[:, 0].copy(), make_pose(quaternion_to_matrix(rows[:, 4:8]), rows[:, 1:4])


def kitti_rows_to_poses(rows: NDArray[np.float64]) -> Poses:
    """Poses from KITTI rows ``(N, 12)`` (row-major 3×4 ``[R | t]``)."""
    T = np.zeros((rows.shape[0], 4, 4))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    return T


def _check_quaternions(path: str | os.PathLike[str], rows: NDArray[np.float64], text: str) -> None:
    """A TUM row's quaternion must have a usable norm (not zero, not overflowing): else no rotation."""
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(rows[:, 4:8], axis=1)
    bad = np.flatnonzero(~(np.isfinite(norm) & (norm > 0.0)))
    if bad.size:
        raise InputError(path, "the quaternion qx qy qz qw has zero or overflowing norm",
                         line=data_line_number(text, int(bad[0])))


def read_tum(path: str | os.PathLike[str]) -> tuple[NDArray[np.float64], Poses]:
    """``(timestamps (N,), poses (N, 4, 4))`` of a TUM file."""
    text = read_text(path)
    rows = read_numeric_table(path, {TUM_COLUMNS}, header=False, text=text)
    _check_quaternions(path, rows, text)
    return tum_rows_to_poses(rows)


def write_tum(path: str | os.PathLike[str], poses: ArrayLike, timestamps: ArrayLike | None = None) -> None:
    """Write poses ``(N, 4, 4)`` as TUM lines; timestamps default to ``0, 1, ..., N-1``."""
    T = _check_poses(poses)
    t = np.arange(T.shape[0], dtype=float) if timestamps is None else np.asarray(timestamps, dtype=float)
    if t.shape != (T.shape[0],):
        raise ValueError(f"need {T.shape[0]} timestamps, got shape {t.shape}")
    rows = np.column_stack([t, T[:, :3, 3], matrix_to_quaternion(T[:, :3, :3])])
    _write_rows(path, rows, header="# timestamp tx ty tz qx qy qz qw\n")


def read_kitti(path: str | os.PathLike[str]) -> Poses:
    """Poses ``(N, 4, 4)`` of a KITTI file (12 numbers per line)."""
    return kitti_rows_to_poses(read_numeric_table(path, {KITTI_COLUMNS}, header=False))


def write_kitti(path: str | os.PathLike[str], poses: ArrayLike) -> None:
    """Write poses ``(N, 4, 4)`` as KITTI lines (first three rows of each matrix, row-major)."""
    T = _check_poses(poses)
    _write_rows(path, T[:, :3, :].reshape(-1, 12))


def read_trajectory(path: str | os.PathLike[str]) -> Trajectory:
    """A TUM or KITTI file, told apart by its number of columns (8 or 12)."""
    text = read_text(path)
    rows = read_numeric_table(path, {TUM_COLUMNS, KITTI_COLUMNS}, header=False, text=text)
    if rows.shape[1] == TUM_COLUMNS:
        _check_quaternions(path, rows, text)
        t, T = tum_rows_to_poses(rows)
        return Trajectory(T, t, "tum")
    return Trajectory(kitti_rows_to_poses(rows), None, "kitti")


def scan_ground_truth(path: str | os.PathLike[str], numbers: Sequence[int]) -> Poses:
    """The poses of a trajectory file matched to scans ``numbers``: ``(len(numbers), 4, 4)``.

    Matching, first rule that applies: TUM timestamps that are integers and include every scan
    number (row with timestamp i ↔ scan i); as many rows as scans (row k ↔ k-th scan); more rows
    than the largest scan number (row i ↔ scan i, for a dataset with gaps in its numbering).
    """
    traj = read_trajectory(path)
    numbers = np.asarray(numbers, dtype=int)
    rows = traj.poses.shape[0]
    if traj.timestamps is not None and numbers.size:
        stamps = traj.timestamps
        whole = np.abs(stamps - np.rint(stamps)) < 1e-6
        if whole.all():
            lookup = {int(s): k for k, s in enumerate(np.rint(stamps).astype(int))}
            if all(int(n) in lookup for n in numbers):
                return traj.poses[[lookup[int(n)] for n in numbers]]
    if rows == numbers.size:
        return traj.poses
    if numbers.size and rows > numbers.max():
        return traj.poses[numbers]
    raise InputError(path, f"{rows} poses cannot be matched to {numbers.size} scans "
                           f"(numbers {numbers.min() if numbers.size else '-'}.."
                           f"{numbers.max() if numbers.size else '-'})")
