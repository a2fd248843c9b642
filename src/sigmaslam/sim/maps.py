"""Simulation maps: point landmarks and the waypoints of the route, from a file or built in.

A map file is plain text, one record per line, whitespace-separated, ``#`` starts a comment::

    # x y in metres
    LANDMARK 11.2 13.5
    WAYPOINT 85 0
    START 0 0 0        # optional: start pose x y heading (degrees); default: origin, facing WAYPOINT 1

The route is driven in file order of the ``WAYPOINT`` records. Bad lines raise
:class:`~sigmaslam.errors.InputError` with the line number.

The built-in map (:func:`default_map`) follows the setting of the paper's Fig. 2, the classic
Bailey/Durrant-Whyte EKF-SLAM simulator: one loop of waypoints around a 200 m × 140 m block
(≈ 645 m, ≈ 6,450 control steps at 2 m/s and dt = 0.05 s) with 38 landmarks placed 6-18 m to either
side of the route.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

Array = NDArray[np.float64]

__all__ = ["SimMap", "default_map", "format_map", "parse_map", "read_map"]


@dataclass
class SimMap:
    """Landmarks ``(N, 2)``, waypoints ``(W, 2)`` and the start pose ``[x, y, φ]`` (radians).

    A NaN start position means the origin; a NaN start heading means facing the first waypoint.
    """

    landmarks: Array
    waypoints: Array
    start: Array = field(default_factory=lambda: np.full(3, np.nan))
    name: str = "map"

    def __post_init__(self) -> None:
        self.landmarks = np.asarray(self.landmarks, dtype=float).reshape(-1, 2)
        self.waypoints = np.asarray(self.waypoints, dtype=float).reshape(-1, 2)
        start = np.array(self.start, dtype=float).reshape(3)
        if np.isnan(start[:2]).any():
            start[:2] = 0.0
        if np.isnan(start[2]):
            d = (self.waypoints[0] - start[:2]) if len(self.waypoints) else np.zeros(2)
            start[2] = math.atan2(d[1], d[0]) if np.any(d) else 0.0
        self.start = start


_DEFAULT_WAYPOINTS = [
    (85, 0), (100, 15), (100, 125), (85, 140), (-85, 140), (-100, 125), (-100, 15), (-85, 0), (0, 0),
]

_DEFAULT_LANDMARKS = [
    (11.2, 13.5), (22.8, -15.3), (44.9, 9.6), (61.5, -6.1), (75.6, 15.6), (96.1, -2.5), (90.9, 18.2),
    (112.1, 36.0), (82.1, 54.9), (113.5, 73.4), (91.4, 83.8), (113.4, 99.8), (93.6, 120.5),
    (97.1, 144.3), (76.7, 126.4), (61.9, 152.0), (45.4, 133.9), (28.3, 154.3), (12.9, 129.6),
    (-5.2, 156.0), (-28.0, 130.8), (-44.7, 152.1), (-60.8, 126.3), (-76.2, 147.1), (-84.1, 123.8),
    (-110.3, 120.6), (-93.3, 105.3), (-109.9, 90.3), (-84.2, 71.4), (-117.7, 52.8), (-86.7, 35.4),
    (-114.1, 22.4), (-84.7, 15.7), (-80.1, -10.8), (-62.2, 17.6), (-44.5, -14.1), (-24.6, 16.5),
    (-6.2, -7.6),
]


def default_map() -> SimMap:
    """The built-in map and route (one loop, 38 landmarks), starting at the origin facing +x."""
    return SimMap(np.array(_DEFAULT_LANDMARKS), np.array(_DEFAULT_WAYPOINTS, dtype=float),
                  np.zeros(3), name="default")


def _numbers(path: str, lineno: int, fields: list[str], count: tuple[int, ...]) -> list[float]:
    if len(fields) - 1 not in count:
        want = " or ".join(str(c) for c in count)
        raise InputError(path, f"{fields[0]} needs {want} numbers, got {len(fields) - 1}", line=lineno)
    try:
        vals = [float(v) for v in fields[1:]]
    except ValueError:
        bad = " ".join(fields[1:])
        raise InputError(path, f"{fields[0]}: not a number in {bad!r}", line=lineno) from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError(path, f"{fields[0]}: values must be finite", line=lineno)
    return vals


def parse_map(text: str, path: str = "<map>") -> SimMap:
    """Parse the text of a map file (see the module docstring)."""
    landmarks: list[list[float]] = []
    waypoints: list[list[float]] = []
    start = [math.nan] * 3
    for lineno, raw in enumerate(text.replace("\r\n", "\n").replace("\r", "\n").split("\n"), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.split()
        kind = fields[0].upper()
        if kind == "LANDMARK":
            landmarks.append(_numbers(path, lineno, fields, (2,)))
        elif kind == "WAYPOINT":
            waypoints.append(_numbers(path, lineno, fields, (2,)))
        elif kind == "START":
            vals = _numbers(path, lineno, fields, (2, 3))
            start = [vals[0], vals[1], math.radians(vals[2]) if len(vals) == 3 else math.nan]
        else:
            raise InputError(path, f"unknown record {fields[0]!r} (expected LANDMARK, WAYPOINT or START)",
                             line=lineno)
    if not waypoints:
        raise InputError(path, "a map needs at least one WAYPOINT line")
    return SimMap(np.array(landmarks).reshape(-1, 2), np.array(waypoints), np.array(start),
                  name=Path(path).stem)


def read_map(path: str | os.PathLike[str]) -> SimMap:
    """Read a map file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(path, f"cannot read map file ({exc.strerror})") from exc
    except UnicodeDecodeError:
        raise InputError(path, "map file is not UTF-8 text") from None
    return parse_map(text, os.fspath(path))


def format_map(sim_map: SimMap) -> str:
    """The map as map-file text (:func:`parse_map` reads it back)."""
    x, y, phi = sim_map.start
    lines = [f"# sigmaslam simulation map: {sim_map.name}", f"START {x:g} {y:g} {math.degrees(phi):g}"]
    lines += [f"WAYPOINT {a:g} {b:g}" for a, b in sim_map.waypoints]
    lines += [f"LANDMARK {a:g} {b:g}" for a, b in sim_map.landmarks]
    return "\n".join(lines) + "\n"
