"""Scan times from file names, the order of a folder's scans by time, and poses matched by time.

Recorders name their point files after the scan's time; the patterns recognised (on the name
without its suffix), first that applies to **every** file of the folder:

=========================  ===================================  ====================================
kind                       example                              time (s)
=========================  ===================================  ====================================
``iso``: PCL grabbers      ``frame_20121214T142255.814212``     ISO 8601 basic date-time, taken as
                                                                UTC, seconds since 1970
``seconds``: ROS 1         ``1561043765.100000000``             the decimal number (ROS 1's
``bag_to_pcd``, any                                             ``sec.nsec``, nsec zero-padded to
decimal seconds                                                 9 digits, is that number)
``sec_nanosec``: ROS 2     ``1561043765_5000``                  ``sec + nanosec · 10⁻⁹`` (the
``pointcloud_to_pcd``                                           nanoseconds are not zero-padded);
                                                                ``sec`` has 9 or 10 digits
``epoch``: integers        ``1561043765100000000``,             an integer of 12 or more digits is
of 12+ digits                                                   a time since 1970: 18-19 digits ns,
                                                                15-17 µs, 12-14 ms
``number``: scan numbers   ``000123``, ``cloud_7``              the last integer of the name is the
                                                                scan number, and the time is that
                                                                number (no clock)
``name``                   anything else                        files in name order, numbered 0, 1,
                                                                …; the time is the position
=========================  ===================================  ====================================

Scans are ordered by time (then by name); two files with the same time are an error naming both.
Timed kinds (all but ``number`` and ``name``) number the scans 0, 1, … in time order.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from .trajectory import read_trajectory, scan_ground_truth

_ISO = re.compile(r"(?<!\d)(\d{4})(\d{2})(\d{2})T(\d{2})(\d{2})(\d{2})(?:[.,](\d{1,9}))?$")
_SECONDS = re.compile(r"(?<![\d.])(\d+)\.(\d+)$")
_SEC_NANOSEC = re.compile(r"(?<!\d)(\d{9,10})_(\d{1,9})$")
_LAST_NUMBER = re.compile(r"(\d+)(?!.*\d)")
_EPOCH_DIGITS = 12
#: kinds whose times are clock times (the scans are numbered by position)
TIMED_KINDS = ("iso", "seconds", "sec_nanosec", "epoch")


@dataclass(frozen=True)
class StampedFile:
    """One scan file with its scan number and time (s) from its name (:mod:`.stamps`)."""

    number: int
    time: float
    path: Path


def _iso_time(m: re.Match) -> float | None:
    y, mo, d, h, mi, s, frac = m.groups()
    try:
        t = _dt.datetime(int(y), int(mo), int(d), int(h), int(mi), int(s), tzinfo=_dt.UTC)
    except ValueError:  # month 13, hour 25: not a time
        return None
    return t.timestamp() + (int(frac) / 10 ** len(frac) if frac else 0.0)


def _epoch_seconds(digits: str) -> float:
    """An integer time since 1970 in ns (18-19 digits), µs (15-17) or ms (12-14), in seconds."""
    n = len(digits.lstrip("0"))
    scale = 1e9 if n >= 18 else 1e6 if n >= 15 else 1e3
    whole, rest = divmod(int(digits), int(scale))
    return whole + rest / scale


def name_time(stem: str) -> tuple[str, float | None]:
    """The kind of time a file name (without suffix) carries and the time in seconds.

    Kinds as in the table of :mod:`.stamps`; ``("number", n)`` for a plain scan number,
    ``("name", None)`` without any number.
    """
    m = _ISO.search(stem)
    if m and (t := _iso_time(m)) is not None:
        return "iso", t
    m = _SEC_NANOSEC.search(stem)
    if m:
        return "sec_nanosec", int(m.group(1)) + int(m.group(2)) * 1e-9
    m = _SECONDS.search(stem)
    if m:
        return "seconds", int(m.group(1)) + int(m.group(2)) / 10 ** len(m.group(2))
    m = _LAST_NUMBER.search(stem)
    if m:
        digits = m.group(1)
        if len(digits.lstrip("0")) >= _EPOCH_DIGITS:
            return "epoch", _epoch_seconds(digits)
        return "number", float(int(digits))
    return "name", None


def order_by_name_time(paths: Sequence[str | os.PathLike[str]]) -> tuple[str, list[StampedFile]]:
    """The kind shared by every name and the files in scan order with their numbers and times.

    The kind is the first of ``iso``, ``sec_nanosec``, ``seconds``, ``epoch``, ``number`` that
    every name has (``epoch`` and ``number`` are both "integer names": when some integers are
    epochs and others are not, all are scan numbers), else ``name``. Raises :class:`InputError`
    naming both files when two have the same number or time.
    """
    files = sorted(Path(p) for p in paths)
    parsed = [name_time(p.stem) for p in files]
    kinds = {k for k, _ in parsed}
    if kinds == {"epoch", "number"}:  # integer names, not all of them times: scan numbers
        kinds = {"number"}
        parsed = [("number", float(int(_LAST_NUMBER.search(p.stem).group(1)))) for p in files]
    if len(kinds) != 1 or "name" in kinds:
        return "name", [StampedFile(k, float(k), p) for k, p in enumerate(files)]
    kind = kinds.pop()
    order = sorted(range(len(files)), key=lambda k: (parsed[k][1], files[k].name))
    out = []
    for position, k in enumerate(order):
        t = float(parsed[k][1])
        if position and t == out[-1].time:
            what = "scan number" if kind == "number" else "time"
            value = int(t) if kind == "number" else repr(t)
            raise InputError(files[k], f"{what} {value} (from the file name) also used by "
                                       f"{out[-1].path.name}")
        out.append(StampedFile(int(t) if kind == "number" else position, t, files[k]))
    return kind, out


def poses_for_scans(path: str | os.PathLike[str], numbers: Sequence[int], times: ArrayLike | None,
                    tolerance: float) -> NDArray[np.float64]:
    """The poses of a trajectory file for the scans: ``(len(numbers), 4, 4)``.

    With scan ``times`` (clock times from the names) and a TUM file, each scan takes the row
    nearest in time, which must lie within ``tolerance`` seconds (else :class:`InputError` naming
    the scan's time). Otherwise (no clock times, or a KITTI file) the rules of
    :func:`~.trajectory.scan_ground_truth` (by scan number, by row order).
    """
    traj = read_trajectory(path)
    if times is None or traj.timestamps is None:
        return scan_ground_truth(path, numbers)
    t = np.asarray(times, dtype=float)
    if not traj.timestamps.size:
        raise InputError(path, "no poses")
    order = np.argsort(traj.timestamps, kind="stable")
    s = traj.timestamps[order]
    after = np.searchsorted(s, t)
    lo, hi = np.clip(after - 1, 0, s.size - 1), np.clip(after, 0, s.size - 1)
    pick = np.where(np.abs(s[hi] - t) < np.abs(s[lo] - t), hi, lo)
    gap = np.abs(s[pick] - t)
    bad = np.flatnonzero(~(gap <= tolerance))
    if bad.size:
        k = int(bad[0])
        raise InputError(path, f"no pose within {tolerance:g} s of the scan at time {float(t[k])!r} "
                               f"(nearest {gap[k]:.6g} s away; {bad.size} of {t.size} scans unmatched)")
    return traj.poses[order[pick]]
