"""Property-based fuzzing of every reader (issue 7, part 1): bad input ends in a parse or an InputError.

Each property writes a generated file and calls the reader. The outcome must be either a correct
parse (compared with an independent reference parser written here) or an
:class:`~sigmaslam.errors.InputError` naming the file and, for a bad line, that line. Through the
CLI (``main([...])``) a bad file ends in exit status 2, one line on stderr, no traceback and no
output folder (not even a half-written one).

The generators produce truncated lines, wrong column counts, non-numeric tokens, NaN/Inf, huge
values, empty files, binary garbage, odd line endings (CR, CRLF, form feed), missing companions
(a ``.3d`` without its ``.pose``), gaps in the scan numbering and malformed ``metadata.json``.
Counts of the cases tried: ``pytest tests/test_fuzz_readers.py --hypothesis-show-statistics``; a
deeper search: ``SIGMASLAM_FUZZ_EXAMPLES=2000 pytest tests/test_fuzz_readers.py``.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math
import os
import re
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from sigmaslam.datasets import log2d, trajectory, uos
from sigmaslam.errors import InputError
from sigmaslam.sim import config as sim_config
from sigmaslam.sim import maps

#: examples per property; SIGMASLAM_FUZZ_EXAMPLES=2000 for a deeper (slower) search
EXAMPLES = int(os.environ.get("SIGMASLAM_FUZZ_EXAMPLES", "60"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FUZZ_CLI = settings(max_examples=max(1, EXAMPLES * 5 // 16), deadline=None, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
#: wall-clock limit of one example (generous: the machine may be busy)
EXAMPLE_SECONDS = 60


def bounded(test):
    """Fail an example that runs longer than EXAMPLE_SECONDS (a reader that hangs is a bug too)."""

    @functools.wraps(test)
    def run(*args, **kwargs):
        if not hasattr(signal, "setitimer"):  # not POSIX: no per-example time limit
            return test(*args, **kwargs)

        def expire(signum, frame):
            raise TimeoutError(f"one example took more than {EXAMPLE_SECONDS} s")

        previous = signal.signal(signal.SIGALRM, expire)
        signal.setitimer(signal.ITIMER_REAL, EXAMPLE_SECONDS)
        try:
            return test(*args, **kwargs)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)

    return run


# --------------------------------------------------------------------------------------------
# generators of numeric text
# --------------------------------------------------------------------------------------------

#: tokens Python's float() reads but a numeric file must not contain (numpy rejects them too)
PYTHON_ONLY = ["1_0", "\u0661", "\uff11", "1_000.5"]
GARBAGE = ["abc", "1.2.3", "--1", "1e", "e5", "0x10", "nan(1)", "1,5", "x", "+-3", ".", "1e+", "\x00",
           "\ufffd", "NaNa", "in", *PYTHON_ONLY]
NONFINITE = ["nan", "NaN", "-nan", "inf", "-Inf", "+infinity", "INF", "1e999", "-1e400"]

_FLOAT_RE = re.compile(r"[+-]?(([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?|inf|infinity|nan)",
                       re.IGNORECASE)  # ASCII digits only


def _format_number(draw, value: float) -> str:
    style = draw(st.sampled_from(["repr", "e", "g", "f", "int"]))
    if style == "repr":
        return repr(value)
    if style == "e":
        return f"{value:.6e}"
    if style == "g":
        return f"{value:.9g}"
    if style == "f" and abs(value) < 1e15:
        return f"{value:.4f}"
    return str(int(value)) if abs(value) < 1e15 else repr(value)


@st.composite
def number_tokens(draw) -> str:
    kind = draw(st.sampled_from(["small"] * 6 + ["huge", "tiny", "special", "garbage"]))
    if kind == "small":
        return _format_number(draw, draw(st.floats(-1e4, 1e4, allow_nan=False)))
    if kind == "huge":
        return _format_number(draw, draw(st.floats(1e15, 1e308)) * draw(st.sampled_from([1, -1])))
    if kind == "tiny":
        return repr(draw(st.floats(-1e-300, 1e-300, allow_nan=False)))
    if kind == "special":
        return draw(st.sampled_from(NONFINITE))
    return draw(st.sampled_from(GARBAGE))


SPACES = st.sampled_from([" ", " ", " ", "\t", "  ", " \t ", "\x0c", "\x0b", "\xa0"])


@st.composite
def numeric_lines(draw, columns: int) -> str:
    """One line: usually ``columns`` numbers, sometimes a wrong count, a comment, a header or blank."""
    kind = draw(st.sampled_from(["row"] * 8 + ["count", "comment", "blank", "text", "truncated"]))
    if kind == "comment":
        return draw(st.sampled_from(["# a comment", "#", "   # x y z", "#\u2028 odd separator"]))
    if kind == "blank":
        return draw(st.sampled_from(["", "   ", "\t"]))
    if kind == "text":
        return draw(st.sampled_from(["header line", "x y z", "points: 3", "\ufffd\ufffd", "scan 0 of 1"]))
    n = columns if kind != "count" else draw(st.integers(0, columns + 3).filter(lambda k: k != columns))
    toks = [draw(number_tokens()) for _ in range(n)]
    sep = draw(SPACES)
    line = draw(st.sampled_from(["", " ", "\t"])) + sep.join(toks)
    if kind == "truncated" and line:
        line = line[: draw(st.integers(0, len(line) - 1))]
    if draw(st.booleans()) and draw(st.booleans()):
        line += draw(st.sampled_from([" # trailing", "#c", "   "]))
    return line


@st.composite
def numeric_files(draw, columns: int, max_lines: int = 12) -> bytes:
    """A text file of numeric lines, or binary garbage, with assorted line endings."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=200))
    lines = draw(st.lists(numeric_lines(columns), max_size=max_lines))
    eol = draw(st.sampled_from(["\n", "\n", "\r\n", "\r"]))
    text = eol.join(lines) + (eol if lines and draw(st.booleans()) else "")
    data = text.encode("utf-8")
    if data and draw(st.integers(0, 5)) == 0:  # a file cut off mid-write
        data = data[: draw(st.integers(0, len(data) - 1))]
    return data


# --------------------------------------------------------------------------------------------
# the reference parser (written independently of sigmaslam.datasets.text)
# --------------------------------------------------------------------------------------------

class Bad(Exception):
    def __init__(self, line: int | None):
        self.line = line


def _reference_values(s: str) -> list[float] | None:
    toks = s.split()
    if not all(_FLOAT_RE.fullmatch(t) for t in toks):
        return None
    return [float(t) for t in toks]


def reference_table(data: bytes, columns: set[int], header: bool) -> np.ndarray:
    """Rows of a numeric file by the documented rules, or :class:`Bad` with the first bad line."""
    text = data.decode("utf-8", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
    rows: list[list[float]] = []
    started = not header
    width = None
    for k, raw in enumerate(text.split("\n"), start=1):
        s = raw.split("#", 1)[0].strip()
        if not s:
            continue
        values = _reference_values(s)
        if not started:
            if values is None:
                continue
            started = True
        if values is None:
            raise Bad(k)
        if width is None:
            width = len(values)
            if width not in columns:
                raise Bad(k)
        elif len(values) != width:
            raise Bad(k)
        if not all(math.isfinite(v) for v in values):
            raise Bad(k)
        rows.append(values)
    if not rows:
        return np.empty((0, min(columns)))
    return np.array(rows, dtype=float)


def check_error(exc: InputError, path: Path, line: int | None = None) -> None:
    """The error names the file (and the line when one is expected), in one line of text."""
    msg = str(exc)
    assert exc.path is not None and Path(exc.path).name == path.name, msg
    assert msg.startswith(exc.path), msg
    assert "\n" not in msg and "\r" not in msg, msg
    if line is not None:
        assert exc.line == line, msg
        assert msg.startswith(f"{exc.path}:{line}: "), msg


def _write(folder: str, name: str, data: bytes) -> Path:
    p = Path(folder) / name
    p.write_bytes(data)
    return p


def _expect(data: bytes, columns: set[int], header: bool):
    try:
        return reference_table(data, columns, header), None
    except Bad as bad:
        return None, bad.line


# --------------------------------------------------------------------------------------------
# uos .3d / .pose / .frames
# --------------------------------------------------------------------------------------------

@FUZZ
@given(data=numeric_files(3), grid=st.sampled_from([None, "auto"]))
@bounded
def test_fuzz_uos_points(data, grid):
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "scan000.3d", data)
        rows, bad_line = _expect(data, {3, 4}, header=True)
        try:
            pts = uos.read_points(path, grid_shape=grid)
        except InputError as exc:
            assert bad_line is not None, f"rejected a good file: {exc}"
            check_error(exc, path, bad_line)
            return
        assert bad_line is None, f"accepted a file bad at line {bad_line}"
        raw = uos.points_from_uos(rows[:, :3])
        with np.errstate(over="ignore"):
            r = np.linalg.norm(raw, axis=1)
        keep = (r >= uos.MIN_RANGE) & (r <= uos.MAX_RANGE)
        np.testing.assert_array_equal(pts.points, raw[keep])
        assert np.isfinite(pts.points).all()
        if rows.shape[1] == 4:
            np.testing.assert_array_equal(pts.reflectance, rows[keep, 3])


@FUZZ
@given(data=numeric_files(3, max_lines=4))
@bounded
def test_fuzz_uos_pose(data):
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "scan000.pose", data)
        rows, bad_line = _expect(data, {3}, header=False)
        try:
            T = uos.read_pose(path)
        except InputError as exc:
            check_error(exc, path, bad_line)
            assert bad_line is not None or rows.shape[0] != 2, str(exc)
            return
        assert bad_line is None and rows.shape[0] == 2
        np.testing.assert_allclose(T, uos.pose_from_uos(rows[0], rows[1]))
        assert np.isfinite(T).all()


@FUZZ
@given(data=numeric_files(17, max_lines=4))
@bounded
def test_fuzz_uos_frames(data):
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "scan000.frames", data)
        rows, bad_line = _expect(data, {17}, header=False)
        try:
            T, tags = uos.read_frames(path)
        except InputError as exc:
            check_error(exc, path, bad_line)
            assert bad_line is not None or rows.shape[0] == 0, str(exc)
            return
        assert bad_line is None and rows.shape[0] >= 1
        assert T.shape == (rows.shape[0], 4, 4)
        np.testing.assert_array_equal(T[:, 3, :], np.tile([0.0, 0.0, 0.0, 1.0], (rows.shape[0], 1)))


# --------------------------------------------------------------------------------------------
# trajectories (TUM, KITTI)
# --------------------------------------------------------------------------------------------

def _quaternion_ok(rows: np.ndarray) -> int | None:
    """Index of the first TUM row whose quaternion has no usable norm (zero or overflowing)."""
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(rows[:, 4:8], axis=1)
    bad = np.flatnonzero(~(np.isfinite(norm) & (norm > 0)))
    return int(bad[0]) if bad.size else None


def _data_line(data: bytes, row: int) -> int:
    text = data.decode("utf-8", errors="replace").replace("\r\n", "\n").replace("\r", "\n")
    seen = -1
    for k, raw in enumerate(text.split("\n"), start=1):
        if raw.split("#", 1)[0].strip():
            seen += 1
            if seen == row:
                return k
    raise AssertionError("row not found")


@FUZZ
@given(data=numeric_files(8, max_lines=6))
@bounded
def test_fuzz_tum(data):
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "traj.tum", data)
        rows, bad_line = _expect(data, {8}, header=False)
        if bad_line is None:
            q_bad = _quaternion_ok(rows)
            if q_bad is not None:
                bad_line = _data_line(data, q_bad)
        try:
            t, T = trajectory.read_tum(path)
        except InputError as exc:
            assert bad_line is not None, f"rejected a good file: {exc}"
            check_error(exc, path, bad_line)
            return
        assert bad_line is None, f"accepted a file bad at line {bad_line}"
        np.testing.assert_array_equal(t, rows[:, 0])
        np.testing.assert_array_equal(T[:, :3, 3], rows[:, 1:4])
        assert np.isfinite(T).all()
        R = T[:, :3, :3]
        np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)


@FUZZ
@given(data=numeric_files(12, max_lines=6))
@bounded
def test_fuzz_kitti_and_autodetect(data):
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "traj.txt", data)
        rows, bad_line = _expect(data, {12}, header=False)
        try:
            T = trajectory.read_kitti(path)
        except InputError as exc:
            assert bad_line is not None, f"rejected a good file: {exc}"
            check_error(exc, path, bad_line)
        else:
            assert bad_line is None, f"accepted a file bad at line {bad_line}"
            np.testing.assert_array_equal(T[:, :3, :].reshape(-1, 12), rows)
        # the format-detecting reader accepts 8 or 12 columns
        rows2, bad2 = _expect(data, {8, 12}, header=False)
        if bad2 is None and rows2.shape[1] == 8 and rows2.size:
            q_bad = _quaternion_ok(rows2)
            bad2 = None if q_bad is None else _data_line(data, q_bad)
        try:
            traj = trajectory.read_trajectory(path)
        except InputError as exc:
            assert bad2 is not None, f"rejected a good file: {exc}"
            check_error(exc, path, bad2)
        else:
            assert bad2 is None
            assert traj.poses.shape == (rows2.shape[0], 4, 4)
            assert np.isfinite(traj.poses).all()


@FUZZ
@given(numbers=st.lists(st.integers(0, 40), min_size=1, max_size=8, unique=True).map(sorted),
       stamps=st.lists(st.integers(-3, 45), max_size=12, unique=True),
       fmt=st.sampled_from(["tum", "kitti"]))
@bounded
def test_fuzz_ground_truth_matching_with_gaps(numbers, stamps, fmt):
    """Scan numbers with gaps against trajectories of any length: matched rows or an InputError."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "groundtruth.txt"
        poses = np.broadcast_to(np.eye(4), (len(stamps), 4, 4)).copy()
        poses[:, 0, 3] = stamps  # x marks the row
        if fmt == "tum":
            trajectory.write_tum(path, poses, np.asarray(stamps, dtype=float))
        else:
            trajectory.write_kitti(path, poses)
        try:
            T = trajectory.scan_ground_truth(path, numbers)
        except InputError as exc:
            check_error(exc, path)
            return
        assert T.shape == (len(numbers), 4, 4)
        x = T[:, 0, 3]
        if fmt == "tum" and set(numbers) <= set(stamps):
            np.testing.assert_array_equal(x, numbers)  # matched by timestamp
        elif len(stamps) == len(numbers):
            np.testing.assert_array_equal(x, stamps)  # row k ↔ k-th scan
        else:
            np.testing.assert_array_equal(x, np.asarray(stamps)[numbers])  # row i ↔ scan i


# --------------------------------------------------------------------------------------------
# uos folders: missing companions, gaps, metadata.json
# --------------------------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10**30, 10**30) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=6,
)
METADATA = st.one_of(
    st.dictionaries(st.sampled_from(["grid_shape", "min_range", "max_range", "name", "other"]), JSON_VALUES,
                    max_size=4),
    st.fixed_dictionaries({"grid_shape": st.lists(st.integers(-2, 30), max_size=3)}),
    st.fixed_dictionaries({"min_range": st.floats(-1, 5) | st.just(float("nan")),
                           "max_range": st.floats(-1, 50) | st.just(float("inf"))}),
    JSON_VALUES,
)


def _scan_points(n: int) -> np.ndarray:
    rng = np.random.default_rng(n)
    return rng.uniform(-5.0, 5.0, size=(12, 3))


@FUZZ
@given(numbers=st.lists(st.integers(0, 2000), min_size=0, max_size=5, unique=True),
       missing_pose=st.sets(st.integers(0, 4), max_size=2),
       metadata=st.none() | METADATA | st.binary(max_size=30))
@bounded
def test_fuzz_uos_folder(numbers, missing_pose, metadata):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        for k, n in enumerate(numbers):
            uos.write_points(folder / uos.scan_file_name(n), _scan_points(n))
            if k not in missing_pose:
                uos.write_pose(folder / uos.scan_file_name(n, ".pose"), np.eye(4))
        meta_path = folder / uos.METADATA_FILE
        if isinstance(metadata, bytes):
            meta_path.write_bytes(metadata)
        elif metadata is not None:
            meta_path.write_text(json.dumps(metadata), encoding="utf-8")
        poses_missing = sorted(n for k, n in enumerate(numbers) if k in missing_pose)
        try:
            ds = uos.UosDataset(folder)
            scans = list(ds)
        except InputError as exc:
            msg = str(exc)
            assert "\n" not in msg
            names = {Path(exc.path).name}
            expected = {uos.METADATA_FILE, folder.name} | {uos.scan_file_name(n, s) for n in numbers
                                                          for s in (".3d", ".pose")}
            assert names <= expected, msg
            if not numbers:
                assert "no scan" in msg
            return
        assert numbers and not poses_missing, "a .3d without its .pose was accepted"
        assert [s.index for s in scans] == sorted(numbers)  # gaps kept, order by number
        for s in scans:
            assert np.isfinite(s.points).all()
            np.testing.assert_allclose(s.odometry_pose, np.eye(4), atol=1e-12)


# --------------------------------------------------------------------------------------------
# the 2D log format
# --------------------------------------------------------------------------------------------

@st.composite
def log_lines(draw) -> tuple[list[str], int]:
    """A valid log (lines) and how many data records it has."""
    kind = draw(st.sampled_from(["ODOM_VW", "ODOM_STEER", "ODOM_DELTA"]))
    nvals = 3 if kind == "ODOM_DELTA" else 2
    lines = [f"NOISE control {' '.join(['0.1'] * nvals)}", "NOISE observation 0.5 0.01"]
    t = 0.0
    for _ in range(draw(st.integers(1, 8))):
        t += draw(st.floats(0.0, 2.0))
        vals = " ".join(repr(draw(st.floats(-3, 3))) for _ in range(nvals))
        lines.append(f"{draw(st.sampled_from([kind, kind.lower()]))} {t!r} {vals}")
        for _ in range(draw(st.integers(0, 2))):
            lid = draw(st.sampled_from(["", " a", " 7", " L1"]))
            lines.append(f"OBS {t!r} {draw(st.floats(0, 50))!r} {draw(st.floats(-3.2, 3.2))!r}{lid}")
        if draw(st.booleans()):
            lines.append(f"TRUTH {t!r} 1 2 {draw(st.floats(-3.2, 3.2))!r}")
        if draw(st.integers(0, 3)) == 0:
            lines.append(draw(st.sampled_from(["# comment", "", "   ", "#\x0c form feed", "# \u2028 sep"])))
    return lines, len(lines)


def _mutate_line(draw, line: str) -> str:
    tok = line.split()
    if not tok:
        return draw(st.sampled_from(GARBAGE))
    how = draw(st.sampled_from(["truncate", "drop", "extra", "garbage", "nan", "huge", "type", "binary"]))
    if how == "truncate":
        return line[: draw(st.integers(0, max(0, len(line) - 1)))]
    if how == "drop" and len(tok) > 1:
        del tok[draw(st.integers(1, len(tok) - 1))]
    elif how == "extra":
        tok.append(draw(number_tokens()))
    elif how in ("garbage", "nan", "huge") and len(tok) > 1:
        repl = {"garbage": draw(st.sampled_from(GARBAGE)), "nan": draw(st.sampled_from(NONFINITE)),
                "huge": "1e308"}[how]
        tok[draw(st.integers(1, len(tok) - 1))] = repl
    elif how == "type":
        tok[0] = draw(st.sampled_from(["ODOM", "OBSX", "odom_vw", "ODOM_DELTA", "TRUTH", "LANDMARK", "?"]))
    elif how == "binary":
        return line + "\x00\x01"
    return " ".join(tok)


@FUZZ
@given(st.data())
@bounded
def test_fuzz_log2d(data):
    lines, _ = data.draw(log_lines())
    mutated = None
    if data.draw(st.booleans()):
        k = data.draw(st.integers(0, len(lines) - 1))
        lines[k] = _mutate_line(data.draw, lines[k])
        mutated = k + 1
    eol = data.draw(st.sampled_from(["\n", "\r\n", "\r"]))
    raw = eol.join(lines).encode("utf-8")
    if data.draw(st.integers(0, 9)) == 0:
        raw = data.draw(st.binary(max_size=100))
        mutated = 0
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "run.log", raw)
        try:
            log = log2d.read_log2d(path)
        except InputError as exc:
            assert mutated is not None, f"rejected a good log: {exc}"
            check_error(exc, path)
            if exc.line is not None:
                assert mutated == 0 or exc.line >= mutated, str(exc)  # never blames an earlier good line
                assert exc.line <= len(lines) if mutated else True
            return
        assert np.isfinite(log.odometry_u).all() and np.isfinite(log.observation_z).all()
        assert np.all(np.diff(log.odometry_t) >= 0) and np.all(np.diff(log.observation_t) >= 0)
        assert np.all(log.observation_z[:, 0] >= 0)
        if mutated is None:
            n_odo = sum(1 for s in lines if s.upper().startswith("ODOM"))
            n_obs = sum(1 for s in lines if s.startswith("OBS"))
            assert log.odometry_t.size == n_odo and log.observation_t.size == n_obs


@FUZZ
@given(before=st.integers(0, 4), sep=st.sampled_from(["\x0c", "\x0b", "\x1c", "\x85", "\u2028", "\u2029"]))
@bounded
def test_log2d_line_numbers_count_newlines_only(before, sep):
    """Line numbers are those an editor shows: odd Unicode separators inside comments do not count."""
    lines = [f"# comment{sep}with a separator"] * before + ["ODOM_VW 0 1 0", "OBS 0 1 x"]
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "sep.log", "\n".join(lines).encode("utf-8"))
        with pytest.raises(InputError) as err:
            log2d.read_log2d(path)
        check_error(err.value, path, before + 2)


# --------------------------------------------------------------------------------------------
# simulation map files
# --------------------------------------------------------------------------------------------

@st.composite
def map_files(draw) -> tuple[bytes, int | None]:
    lines = []
    for _ in range(draw(st.integers(0, 8))):
        kind = draw(st.sampled_from(["LANDMARK", "WAYPOINT", "waypoint", "START", "#", ""]))
        if kind in ("#", ""):
            lines.append(kind + draw(st.sampled_from(["", " note", "\x0c"])) if kind else "  ")
            continue
        n = 2 if kind != "START" else draw(st.sampled_from([2, 3]))
        values = [_format_number(draw, draw(st.floats(-500, 500))) for _ in range(n)]
        lines.append(kind + " " + " ".join(values))
    mutated = None
    if lines and draw(st.booleans()):
        k = draw(st.integers(0, len(lines) - 1))
        lines[k] = _mutate_line(draw, lines[k])
        mutated = k + 1
    return "\n".join(lines).encode("utf-8"), mutated


@FUZZ
@given(map_files())
@bounded
def test_fuzz_map_file(case):
    data, mutated = case
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "route.map", data)
        try:
            m = maps.read_map(path)
        except InputError as exc:
            check_error(exc, path)
            if exc.line is not None:
                assert mutated is not None and exc.line == mutated, str(exc)
            else:
                assert "WAYPOINT" in str(exc) or "UTF-8" in str(exc)
            return
        assert len(m.waypoints) >= 1
        assert np.isfinite(m.landmarks).all() and np.isfinite(m.waypoints).all()
        assert np.isfinite(m.start).all()


# --------------------------------------------------------------------------------------------
# simulation config files (TOML / JSON)
# --------------------------------------------------------------------------------------------

SIM_KEYS = [f.name for f in sim_config.SimSettings.__dataclass_fields__.values()]
NUMBERS = st.one_of(st.integers(-5, 10**6), st.floats(), st.integers(-10**400, 10**400),
                    st.sampled_from([0.05, 2.5, 1.0, 50, 1e308, -0.0]))
CONFIG_VALUES = st.one_of(NUMBERS, NUMBERS, st.booleans(), st.text(max_size=5),
                          st.lists(st.integers(), max_size=2))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


@FUZZ
@given(values=st.dictionaries(st.sampled_from([*SIM_KEYS, "speeed", "sim"]), CONFIG_VALUES, max_size=4),
       fmt=st.sampled_from(["toml", "json", "toml-table", "garbage"]),
       garbage=st.binary(max_size=60))
@bounded
def test_fuzz_sim_config(values, fmt, garbage):
    if fmt == "json":
        data = json.dumps(values).encode()
    elif fmt == "garbage":
        data = garbage
    else:
        body = "".join(f"{k} = {_toml_value(v)}\n" for k, v in values.items() if k != "sim")
        data = (("[sim]\n" if fmt == "toml-table" else "") + body).encode()
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "study.json" if fmt == "json" else "study.toml", data)
        try:
            cfg = sim_config.load_config(path)
        except InputError as exc:
            check_error(exc, path)
            return
        for name in SIM_KEYS:
            v = getattr(cfg, name)
            assert isinstance(v, int | float) and math.isfinite(v), (name, v)
        assert cfg.observation_steps >= 1


# --------------------------------------------------------------------------------------------
# through the command line: exit status 2, one line on stderr, no output folder
# --------------------------------------------------------------------------------------------

def run_cli(argv: list[str]) -> tuple[int, str, str]:
    from sigmaslam.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(argv)
    return status, out.getvalue(), err.getvalue()


def assert_user_error(status: int, err: str, out_dir: Path, names: set[str]) -> None:
    assert status == 2, err
    lines = [s for s in err.splitlines() if s.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ") and "Traceback" not in err, err
    assert any(n in lines[0] for n in names), err
    assert not out_dir.exists(), "output folder written for a failed run"
    leftovers = [p.name for p in out_dir.parent.iterdir() if p.name.startswith(f".{out_dir.name}.")]
    assert not leftovers, f"half-written output left behind: {leftovers}"


def _good_dataset(folder: Path, n: int = 2) -> None:
    for k in range(n):
        uos.write_points(folder / uos.scan_file_name(k), _scan_points(k))
        uos.write_pose(folder / uos.scan_file_name(k, ".pose"), np.eye(4))


@FUZZ_CLI
@given(data=numeric_files(3, max_lines=6), target=st.sampled_from(["scan001.3d", "scan001.pose",
                                                                   "scan000.pose", "groundtruth.txt"]))
@bounded
def test_fuzz_cli_run_bad_dataset(data, target):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "data"
        folder.mkdir()
        _good_dataset(folder)
        (folder / target).write_bytes(data)
        if target.endswith(".3d"):
            _, bad = _expect(data, {3, 4}, header=True)
        elif target.endswith(".pose"):
            rows, bad = _expect(data, {3}, header=False)
            bad = bad if bad is not None else (None if rows.shape[0] == 2 else 0)
        else:
            rows, bad = _expect(data, {8, 12}, header=False)
            if bad is None and rows.shape[1] == 8 and rows.size and _quaternion_ok(rows) is not None:
                bad = 0
            if bad is None and rows.shape[0] not in (2,) and rows.shape[0] <= 1:
                bad = 0  # 0 or 1 poses cannot match 2 scans
        assume(bad is not None)  # this property is about bad input
        out = Path(d) / "out"
        status, _, err = run_cli(["run", str(folder), "--out", str(out), "--no-figures", "--filter", "ekf"])
        assert_user_error(status, err, out, {target})
        if bad:
            assert f"{target}:{bad}:" in err, err


@FUZZ_CLI
@given(missing=st.sampled_from(["scan000.pose", "scan001.pose"]), meta=st.none() | st.binary(max_size=20))
@bounded
def test_cli_run_missing_companion(missing, meta):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d) / "data"
        folder.mkdir()
        _good_dataset(folder)
        (folder / missing).unlink()
        if meta is not None:
            (folder / uos.METADATA_FILE).write_bytes(meta)
        out = Path(d) / "out"
        status, _, err = run_cli(["run", str(folder), "--out", str(out), "--no-figures"])
        assert_user_error(status, err, out, {missing, uos.METADATA_FILE})


@FUZZ_CLI
@given(st.data())
@bounded
def test_fuzz_cli_slam2d_bad_log(data):
    lines, _ = data.draw(log_lines())
    k = data.draw(st.integers(0, len(lines) - 1))
    lines[k] = _mutate_line(data.draw, lines[k])
    with tempfile.TemporaryDirectory() as d:
        path = _write(d, "bad.log", "\n".join(lines).encode())
        try:
            log2d.read_log2d(path)
        except InputError:
            pass
        else:
            assume(False)  # the mutation happened to keep the log valid
        out = Path(d) / "out"
        status, _, err = run_cli(["slam2d", str(path), "--out", str(out), "--no-figures", "--filter", "ekf"])
        assert_user_error(status, err, out, {"bad.log"})


@FUZZ_CLI
@given(text=st.one_of(
    st.dictionaries(st.sampled_from(["filter", "association", "mode", "control_noise", "observation_noise",
                                     "initial_noise", "wheelbase", "p_match", "p_new", "seed",
                                     "n_max", "bogus"]), CONFIG_VALUES, min_size=1, max_size=3)
    .map(lambda v: "".join(f"{k} = {_toml_value(x)}\n" for k, x in v.items())),
    st.text(max_size=40)))
@bounded
def test_fuzz_cli_slam2d_config(text):
    """A stranger's TOML config: a run or a one-line error, never a traceback."""
    log = Path(__file__).parents[1] / "src" / "sigmaslam" / "data" / "example2d.log"
    with tempfile.TemporaryDirectory() as d:
        cfg = _write(d, "cfg.toml", text.encode("utf-8", errors="replace"))
        short = Path(d) / "short.log"
        short.write_text("\n".join(log.read_text().splitlines()[:60]) + "\n")
        out = Path(d) / "out"
        status, _, err = run_cli(["slam2d", str(short), "--config", str(cfg), "--out", str(out),
                                  "--no-figures"])
        if status == 0:
            assert out.is_dir()
            return
        lines = [s for s in err.splitlines() if s.strip()]
        assert status == 2 and len(lines) == 1 and lines[0].startswith("error: "), err
        assert not out.exists()


def test_cli_run_good_tiny_dataset_writes_folder(tmp_path):
    """The control case of the CLI properties: the same dataset unharmed runs and writes OUT."""
    folder = tmp_path / "data"
    folder.mkdir()
    _good_dataset(folder)
    out = tmp_path / "out"
    status, _, err = run_cli(["run", str(folder), "--out", str(out), "--no-figures", "--filter", "ekf"])
    assert status == 0, err
    assert (out / "trajectory.tum").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


def test_reader_errors_are_input_errors_for_missing_files(tmp_path):
    missing = tmp_path / "nope" / "scan000.3d"
    for reader in (uos.read_points, uos.read_pose, uos.read_frames, trajectory.read_tum,
                   trajectory.read_kitti, log2d.read_log2d, maps.read_map, sim_config.load_config):
        with pytest.raises(InputError) as err:
            reader(missing)
        check_error(err.value, missing)
    with pytest.raises(InputError):
        uos.UosDataset(tmp_path / "nope")
    assert not os.path.exists(missing)


# --------------------------------------------------------------------------------------------
# point files of other tools: .ply, .pcd, .xyz, .npy
# --------------------------------------------------------------------------------------------

def _mutate_header(draw, lines: list[str]) -> list[str]:
    """Change one header line: drop or replace a token, negative/huge/garbage numbers, duplicates."""
    lines = list(lines)
    k = draw(st.integers(0, len(lines) - 1))
    tok = lines[k].split()
    how = draw(st.sampled_from(["drop", "garbage", "negative", "huge", "zero", "duplicate", "delete", "odd"]))
    if how == "drop" and tok:
        del tok[draw(st.integers(0, len(tok) - 1))]
    elif how in ("garbage", "negative", "huge", "zero", "odd") and tok:
        odd = draw(st.sampled_from(["3", "16", "2", "7", "1.5", "list", "F", "U"]))
        repl = {"garbage": draw(st.sampled_from(GARBAGE)), "negative": "-3", "huge": "99999999999999999999",
                "zero": "0", "odd": odd}[how]
        tok[draw(st.integers(0, len(tok) - 1))] = repl
    elif how == "duplicate":
        lines.insert(k, lines[k])
    elif how == "delete":
        del lines[k]
        return lines
    if tok or how == "drop":
        lines[k] = " ".join(tok)
    return lines


def _check_points(path: Path) -> None:
    from sigmaslam.datasets.pointfiles import read_point_file

    try:
        pts = read_point_file(path)
    except InputError as exc:
        check_error(exc, path)
        return
    assert pts.points.ndim == 2 and pts.points.shape[1] == 3
    assert np.isfinite(pts.points).all()


def _check_header_and_body(data, header: list[str], end: str | None, ascii_body: bool, name: str) -> None:
    """Maybe mutate the header, append an ASCII table or random bytes, and read the file."""
    if data.draw(st.booleans()):
        header = _mutate_header(data.draw, header)
    body = (data.draw(numeric_files(3, max_lines=6)) if ascii_body
            else data.draw(st.binary(min_size=0, max_size=120)))
    raw = ("\n".join([*header, end] if end else header) + "\n").encode() + body
    with tempfile.TemporaryDirectory() as d:
        _check_points(_write(d, name, raw))


@FUZZ
@given(st.data())
@bounded
def test_fuzz_ply(data):
    n = data.draw(st.integers(0, 5))
    fmt = data.draw(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"]))
    types = [data.draw(st.sampled_from(["float", "double", "int", "uchar"])) for _ in range(3)]
    header = ["ply", f"format {fmt} 1.0", "comment fuzz", f"element vertex {n}"]
    header += [f"property {t} {axis}" for t, axis in zip(types, "xyz")]
    if data.draw(st.booleans()):
        header += ["property float intensity"]
    _check_header_and_body(data, header, "end_header", fmt == "ascii", "cloud.ply")


@FUZZ
@given(st.data())
@bounded
def test_fuzz_pcd(data):
    n = data.draw(st.integers(0, 5))
    kind = data.draw(st.sampled_from(["ascii", "binary"]))
    size = data.draw(st.sampled_from(["4", "8"]))
    header = ["# .PCD v0.7", "VERSION 0.7", "FIELDS x y z", f"SIZE {size} {size} {size}", "TYPE F F F",
              "COUNT 1 1 1", f"WIDTH {n}", "HEIGHT 1", "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {n}",
              f"DATA {kind}"]
    _check_header_and_body(data, header, None, kind == "ascii", "cloud.pcd")


@FUZZ
@given(st.data())
@bounded
def test_fuzz_pcd_compressed(data):
    """binary_compressed: sizes that may or may not agree with the header, then random LZF tokens."""
    import struct

    n = data.draw(st.integers(0, 5))
    header = ["VERSION 0.7", "FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1 1 1", f"WIDTH {n}",
              "HEIGHT 1", f"POINTS {n}", "DATA binary_compressed"]
    if data.draw(st.booleans()):
        header = _mutate_header(data.draw, header)
    tokens = data.draw(st.binary(min_size=0, max_size=80))
    sizes = (len(tokens) + data.draw(st.integers(-2, 2)),
             12 * n + data.draw(st.sampled_from([0, 0, 0, 4, -4])))
    body = struct.pack("<II", *(max(v, 0) for v in sizes))[: data.draw(st.sampled_from([8, 8, 8, 5]))]
    raw = ("\n".join(header) + "\n").encode() + body + tokens
    with tempfile.TemporaryDirectory() as d:
        _check_points(_write(d, "cloud.pcd", raw))


@FUZZ
@given(data=numeric_files(3, max_lines=8), commas=st.booleans())
@bounded
def test_fuzz_xyz(data, commas):
    if commas:
        data = data.replace(b" ", b",")
    with tempfile.TemporaryDirectory() as d:
        _check_points(_write(d, "cloud.xyz", data))


NPY_ARRAYS = st.one_of(
    st.builds(lambda shape, dtype: np.zeros(shape, dtype=dtype),
              st.lists(st.integers(0, 4), max_size=4).map(tuple),
              st.sampled_from(["f4", "f8", "i2", "u1", "bool", "c16", "U2", "M8[s]", "f2"])),
    st.just(np.zeros(2, dtype=[("x", "f4"), ("y", "f4"), ("z", [("a", "f4"), ("b", "f4")])])),
    st.just(np.zeros(2, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4", (2,))])),
    st.just(np.zeros(2, dtype=[("x", "f8"), ("y", "U3"), ("z", "f8")])),
    st.just(np.full((3, 3), np.nan)),
)


@FUZZ
@given(arr=NPY_ARRAYS, cut=st.integers(0, 200), garbage=st.booleans())
@bounded
def test_fuzz_npy(arr, cut, garbage):
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    raw = buf.getvalue()
    if garbage:
        raw = raw[:cut]
    with tempfile.TemporaryDirectory() as d:
        _check_points(_write(d, "cloud.npy", raw))


_PLY = ("ply\nformat {fmt} 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n")
_PCD = "FIELDS x y z\nSIZE {size}\nTYPE {type}\nCOUNT {count}\nWIDTH 1\nPOINTS {n}\nDATA binary\n"


@pytest.mark.parametrize(("name", "raw"), [
    # the point-file cases the fuzzing found (each crashed with IndexError/ValueError/TypeError/KeyError)
    ("a.ply", _PLY.format(fmt="ascii", n="abc") + "1 2 3\n"),
    ("a.ply", _PLY.format(fmt="binary_little_endian", n="-1") + "\0" * 12),
    ("a.ply", "ply\nformat\nend_header\n"),
    ("a.ply", "ply\nformat ascii 1.0\nelement\nend_header\n"),
    ("a.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float\nend_header\n"),
    ("a.ply", _PLY.format(fmt="binary_little_endian", n=1).replace("float y", "float x") + "\0" * 12),
    ("a.pcd", _PCD.format(size="3 3 3", type="F F F", count="1 1 1", n=1) + "\0" * 9),
    ("a.pcd", _PCD.format(size="-4 4 4", type="F F F", count="1 1 1", n=1) + "\0" * 12),
    ("a.pcd", _PCD.format(size="4", type="F F F", count="1 1 1", n=1) + "\0" * 12),
    ("a.pcd", _PCD.format(size="4 4 4", type="F F F", count="0 1 1", n=1) + "\0" * 12),
    ("a.pcd", _PCD.format(size="4 4 4", type="F F F", count="1 1 1", n=-1) + "\0" * 12),
    ("a.pcd", _PCD.format(size="16 16 16", type="I I I", count="1 1 1", n=1) + "\0" * 48),
    ("a.pcd", _PCD.format(size="4 4 4", type="F F F", count="99999999999999999999 1 1", n=1)),  # hung
    ("a.npy", ""),
])
def test_point_file_cases_found_by_fuzzing(tmp_path, name, raw):
    from sigmaslam.datasets.pointfiles import read_point_file

    path = tmp_path / name
    path.write_bytes(raw.encode("latin-1"))
    with pytest.raises(InputError) as err:
        read_point_file(path)
    check_error(err.value, path)


def test_every_seed_option_rejects_negative_seeds(tmp_path):
    """numpy raises a bare ValueError for a negative seed: every CLI seed option must refuse one,
    by its type (a non-negative IntRange) or, for a list of seeds (``study3d --seeds 0-9``), with
    a one-line error and exit status 2 before anything is written."""
    import importlib

    import click

    from sigmaslam.cli.main import COMMANDS, main

    checked = []
    for name, (module, attr, _) in COMMANDS.items():
        cmd = getattr(importlib.import_module(module), attr)
        commands = list(cmd.commands.values()) if isinstance(cmd, click.Group) else [cmd]
        for c in commands:
            for p in c.params:
                if p.name and "seed" in p.name:
                    option = f"--{p.name.replace('_', '-')}"
                    if isinstance(p.type, click.IntRange):
                        ok = p.type.min is not None and p.type.min >= 0
                    else:  # a list of seeds: the command must refuse "-1" itself
                        out = tmp_path / f"{name}-{p.name}"
                        ok = main([name, option, "-1", "--out", str(out)]) == 2 and not out.exists()
                    assert ok, f"sigmaslam {name} {option} accepts negative seeds"
                    checked.append(f"{name} {p.name}")
    assert len(checked) >= 3, checked


@FUZZ_CLI
@given(case=map_files(), values=st.dictionaries(st.sampled_from(SIM_KEYS), CONFIG_VALUES, max_size=3),
       which=st.sampled_from(["map", "config"]))
@bounded
def test_fuzz_cli_sim2d_bad_map_or_config(case, values, which):
    """A study with a broken map or config stops before it starts: status 2, one line, no folder."""
    from sigmaslam.cli.main import COMMANDS

    assume("sim2d" in COMMANDS)
    with tempfile.TemporaryDirectory() as d:
        if which == "map":
            path = _write(d, "route.map", case[0])
            reader = maps.read_map
        else:
            path = _write(d, "study.json", json.dumps(values).encode())
            reader = sim_config.load_config
        try:
            reader(path)
        except InputError:
            pass
        else:
            assume(False)  # a valid file would run a whole study: not this property
        out = Path(d) / "out"
        status, _, err = run_cli(["sim2d", "--runs", "1", "--filters", "ekf", "--workers", "1",
                                  "--no-figures", f"--{which}", str(path), "--out", str(out)])
        assert_user_error(status, err, out, {path.name})


@FUZZ
@given(rows=st.integers(1, 6), cols=st.integers(4, 24), drop=st.lists(st.integers(0, 143), max_size=3),
       far=st.lists(st.integers(0, 143), max_size=5), seed=st.integers(0, 10**6))
@bounded
def test_fuzz_organized_scan_grid(rows, cols, drop, far, seed):
    """A sweep grid with lines dropped and "no return" values: a consistent grid or none, no crash."""
    rng = np.random.default_rng(seed)
    el = np.deg2rad(np.linspace(-40, 40, cols))
    az = np.deg2rad(np.linspace(-170, 170, rows))
    A, E = np.meshgrid(az, el, indexing="ij")
    dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    p = dirs * rng.uniform(1, 20, (len(dirs), 1))
    p_cm = uos.points_to_uos(p)
    gone = [i for i in far if i < len(p_cm)]
    p_cm[gone] = uos.points_to_uos(dirs[gone]) / 100.0 * uos.NO_RETURN_CM  # "no return" along the beam
    keep = np.ones(len(p_cm), dtype=bool)
    keep[[i for i in drop if i < len(p_cm)]] = False
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "scan000.3d"
        path.write_text("".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in p_cm[keep].tolist()))
        pts = uos.read_points(path)
        assert np.isfinite(pts.points).all()
        n = int(keep.sum())
        if pts.grid_shape is not None:
            r, c = pts.grid_shape
            assert r * c == n and pts.valid.shape == (n,) and pts.valid.sum() == len(pts.points)
        if not drop and rows >= 2 and cols >= 8:
            assert pts.grid_shape == (rows, cols)  # an intact sweep grid is recognised


def test_pcd_with_a_multi_count_coordinate_is_a_clear_error(tmp_path):
    """Found by test_fuzz_pcd: COUNT 2 on x made the reader fail with a bare KeyError."""
    from sigmaslam.datasets.pointfiles import read_point_file

    header = ["VERSION 0.7", "FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 2 1 1", "WIDTH 1",
              "HEIGHT 1", "POINTS 1", "DATA ascii"]
    f = tmp_path / "cloud.pcd"
    f.write_text("\n".join(header) + "\n1 2 3 4\n")
    with pytest.raises(InputError, match="COUNT 1") as err:
        read_point_file(f)
    assert str(f) in str(err.value)
