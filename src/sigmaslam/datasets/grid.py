"""Organized scans: recognise the sweep grid of a rotating 2D scanner from its points in scanner order.

A rotating (pitching or yawing) 2D laser scanner writes its points sweep by sweep: the beam
direction moves in small steps along a sweep and jumps back at the start of the next one. Those
jumps, at a constant period ``cols``, reveal the grid ``(rows, cols)`` (rows = sweeps). The test
uses beam directions only, so depth edges inside a sweep do not disturb it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

#: a jump between consecutive beam directions larger than this (radians) marks a new sweep
SWEEP_JUMP_ANGLE = np.deg2rad(20.0)


def detect_grid(points: NDArray[np.float64], min_cols: int = 8, min_rows: int = 2,
                agreement: float = 0.9) -> tuple[int, int] | None:
    """The organized grid ``(rows, cols)`` of ``points`` (``(N, 3)``, scanner order), or ``None``.

    A grid is accepted when the direction jumps larger than :data:`SWEEP_JUMP_ANGLE` fall at a
    constant period ``cols`` dividing N: at least ``agreement`` of the ``rows - 1`` sweep
    boundaries show a jump, and at least ``agreement`` of all jumps sit on a boundary. Points at
    the origin (no direction) never count as jumps.
    """
    p = np.asarray(points, dtype=float)
    n = p.shape[0]
    if n < min_cols * min_rows:
        return None
    with np.errstate(over="ignore", invalid="ignore"):  # absurd coordinates: no direction, no jump
        r = np.linalg.norm(p, axis=1)
        has_dir = (r > 0.0) & np.isfinite(r)
        u = p / np.where(has_dir, r, 1.0)[:, None]
        cos = np.einsum("ij,ij->i", u[1:], u[:-1])
    jump = (cos < np.cos(SWEEP_JUMP_ANGLE)) & has_dir[1:] & has_dir[:-1]
    starts = np.flatnonzero(jump) + 1  # index of the first point of each new sweep
    if starts.size < min_rows - 1:
        return None
    gaps, counts = np.unique(np.diff(np.concatenate([[0], starts])), return_counts=True)
    cols = int(gaps[np.argmax(counts)])
    if cols < min_cols or n % cols != 0 or n // cols < min_rows:
        return None
    rows = n // cols
    on_boundary = starts % cols == 0
    if on_boundary.sum() < agreement * (rows - 1) or on_boundary.mean() < agreement:
        return None
    return rows, cols
