"""Whitespace-separated numeric text files, read fast, with errors that name the file and the line.

The fast path hands the whole file to numpy's C parser; files in the fixed-width layout that
:func:`format_fixed` writes (the synthetic campus) are parsed faster still by
:func:`parse_fixed_width`, vectorized over the whole file and exact. Only when both fail does a
slow pass walk the lines to find the first bad one, so a malformed file costs time only when it
is wrong.
Lines starting with ``#`` (and trailing ``# ...`` comments) and blank lines are skipped anywhere;
non-numeric lines are skipped only before the first numeric line (a header). Inside the data a
non-numeric line or a line with the wrong number of values is an error.
"""

from __future__ import annotations

import io
import os
import warnings
from collections.abc import Collection
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError


def _numbers(s: str) -> list[float] | None:
    toks = s.split()
    # float() also reads "1_0" and non-ASCII digits, which numpy's parser (the fast path) rejects
    if not all(tok.isascii() and "_" not in tok for tok in toks):
        return None
    try:
        return [float(tok) for tok in toks]
    except ValueError:
        return None


def _strip(line: str) -> str:
    return line.split("#", 1)[0].strip()


def read_text(path: str | os.PathLike[str]) -> str:
    """The file's text (UTF-8, undecodable bytes replaced), or an :class:`InputError`."""
    try:
        return Path(path).read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise InputError(path, f"cannot read file ({exc.strerror})") from exc


def _header_lines(text: str) -> int:
    """Number of leading lines before the first numeric one (header, comments, blanks)."""
    pos, count = 0, 0
    while pos < len(text):
        end = text.find("\n", pos)
        end = len(text) if end < 0 else end
        s = _strip(text[pos:end])
        if s and _numbers(s) is not None:
            return count
        count += 1
        pos = end + 1
    return count


#: at most this many digits per number in the fixed-width fast path (an integer of 15 decimal
#: digits is exact in a float64, so mantissa / 10^k is the correctly rounded value, as strtod's)
_MAX_DIGITS = 15


def parse_fixed_width(text: str) -> NDArray[np.float64] | None:
    """The table of a file whose lines all have one fixed-width layout, or None for any other file.

    The layout is that of :func:`format_fixed` (and of many scanner exports): lines of equal
    length, each number right-aligned in its field with an optional ``-``, digits, a decimal point
    in the same column on every line and the same number of decimals, fields separated by spaces.
    The values are exactly those of ``float(token)``. Anything else (comments, exponents, ragged
    columns, a header, a malformed line) returns None, and the caller parses the file generally.
    Vectorized over the whole file: the first line fixes each column's role, every line is checked
    against it with byte comparisons, and the digits are summed with their powers of ten.
    """
    first = text.find("\n")
    if first <= 0 or not text.isascii():
        return None
    width = first + 1
    raw = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
    if raw.size % width:
        return None
    n = raw.size // width
    value = raw - np.uint8(48)
    digit, space, minus, dot = value < 10, raw == 32, raw == 45, raw == 46
    # the roles of the columns, from the first line: field f spans [starts[f], ends[f]], its point at
    # dots[f]; it ends before the first space after its point (or at the end of the line)
    dots = np.flatnonzero(dot[:width - 1])
    if dots.size == 0:
        return None
    ends = []
    for d in dots:
        after = np.flatnonzero(space[d + 1:width - 1])
        ends.append(int(d + after[0]) if after.size else width - 2)
    ends_a = np.array(ends)
    starts = np.concatenate([[0], ends_a[:-1] + 1])
    if ends_a[-1] != width - 2 or np.any(starts > dots - 1) or np.any(ends_a[:-1] >= dots[1:]):
        return None
    if np.any(ends_a - starts > _MAX_DIGITS):  # columns besides the point: digits, sign, spaces
        return None
    is_dot = np.zeros(width, dtype=bool)
    need_digit = np.zeros(width, dtype=bool)  # after the point, and just before it
    need_space = np.zeros(width, dtype=bool)  # the first column of every field but the first
    lead = np.zeros(width, dtype=bool)  # spaces, an optional minus, digits
    inner = np.zeros(width, dtype=bool)  # lead columns after the first one of their field
    field = np.full(width, -1)
    power = np.zeros((width, len(dots)))
    for f, (s, d, e) in enumerate(zip(starts, dots, ends_a)):
        is_dot[d] = True
        need_digit[d - 1:e + 1] = True
        need_digit[d] = False
        need_space[s] = f > 0
        lead[s:d] = True
        inner[s + 1:d] = True
        field[s:e + 1] = f
        cols = [c for c in range(s, e + 1) if c != d]
        power[cols, f] = 10.0 ** np.arange(len(cols) - 1, -1, -1)
    newline = np.zeros(width, dtype=bool)
    newline[-1] = True
    rows = (n, width)
    digit, space, minus, dot = (m.reshape(rows) for m in (digit, space, minus, dot))
    allowed = digit | space | minus | dot
    if not ((allowed != newline) & (dot == is_dot) & (digit | ~need_digit) & (space | ~need_space)
            & (lead | ~minus)).all():
        return None  # a character out of place
    if not (raw[width - 1::width] == 10).all():
        return None  # the last column must be the newline, not any other byte
    body = ~space.reshape(-1)
    inner_flat = np.tile(inner, n)
    if (inner_flat[1:] & body[:-1] & (~body[1:] | minus.reshape(-1)[1:])).any():
        return None  # a space or a minus after the number has begun
    # the digits times their powers of ten: exact integers (in float32 too below 10^7 = 2^23.3)
    small = bool(np.all(ends_a - starts <= 7))
    kind = np.float32 if small else np.float64
    mantissa = ((value.reshape(rows) * digit).astype(kind) @ power.astype(kind)).astype(np.float64)
    out = mantissa / 10.0 ** (ends_a - dots)
    neg = np.flatnonzero(minus.reshape(-1))
    out[neg // width, field[neg % width]] *= -1.0
    return out


def _find_bad_line(path: str | os.PathLike[str], text: str, skip: int,
                   columns: Collection[int] | None, finite: bool) -> InputError:
    expected = None
    for k, line in enumerate(text.split("\n")[skip:], start=skip + 1):  # \n only, as numpy and editors
        s = _strip(line)
        if not s:
            continue
        values = _numbers(s)
        shown = s if len(s) <= 60 else s[:57] + "..."
        if values is None:
            return InputError(path, f"not a line of numbers: {shown!r}", line=k)
        if expected is None:
            expected = len(values)
            if columns is not None and expected not in columns:
                want = " or ".join(str(c) for c in sorted(columns))
                return InputError(path, f"expected {want} numbers per line, found {expected}: {shown!r}",
                                  line=k)
        elif len(values) != expected:
            return InputError(path, f"expected {expected} numbers as on the lines before, "
                                    f"found {len(values)}: {shown!r}", line=k)
        if finite and not np.all(np.isfinite(values)):
            return InputError(path, f"non-finite number: {shown!r}", line=k)
    return InputError(path, "unreadable numeric data")


def read_numeric_table(path: str | os.PathLike[str], columns: Collection[int] | None = None, *,
                       header: bool = True, finite: bool = True,
                       text: str | None = None) -> NDArray[np.float64]:
    """Rows of numbers ``(M, k)`` from a whitespace-separated text file.

    Args:
        path: the file (also used in error messages).
        columns: allowed numbers per line (all lines must agree); ``None`` allows any count.
        header: skip non-numeric lines before the first numeric one.
        finite: reject NaN and infinities.
        text: the file's content when the caller has already read it.

    Raises:
        InputError: ``path:line: message`` for the first malformed line.
    """
    if text is None:
        text = read_text(path)
    if "\r" in text:  # CRLF or old-Mac CR line endings: one line each, as editors show them
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    skip = _header_lines(text) if header else 0
    if skip == 0:
        table = parse_fixed_width(text)
        if table is not None and (columns is None or table.shape[1] in columns):
            return table
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data"
            table = np.loadtxt(io.StringIO(text), comments="#", skiprows=skip, ndmin=2, dtype=float)
    except ValueError:
        raise _find_bad_line(path, text, skip, columns, finite) from None
    if table.size == 0:
        return np.empty((0, min(columns) if columns else 0))
    if (columns is not None and table.shape[1] not in columns) or (finite and not np.isfinite(table).all()):
        raise _find_bad_line(path, text, skip, columns, finite)
    return table


def data_line_number(text: str, row: int, header: bool = False) -> int | None:
    """The 1-based line of ``text`` holding data row ``row`` of :func:`read_numeric_table` (for messages)."""
    lines = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    skip = _header_lines("\n".join(lines)) if header else 0
    seen = -1
    for k, line in enumerate(lines[skip:], start=skip + 1):
        if _strip(line):
            seen += 1
            if seen == row:
                return k
    return None


def format_exact(rows: ArrayLike) -> str:
    """Rows of numbers as text lines, values in Python's shortest round-trip form, single spaces.

    What is written reads back bit for bit (``float(repr(x)) == x``); evo and 3DTK split on spaces.
    """
    table = np.asarray(rows, dtype=float)
    table = table.reshape(1, -1) if table.ndim == 1 else table
    return "".join(" ".join(map(repr, row)) + "\n" for row in table.tolist())


def format_fixed(values: NDArray[np.float64], decimals: int) -> bytes:
    """Rows of numbers as text with ``decimals`` digits after the point, one row per line.

    Vectorized (no per-number Python formatting): about ten times faster than ``np.savetxt`` for
    the 20,000-line scans of the synthetic campus. Fields are right-aligned to a common width and
    separated by at least one space; values are rounded half to even at the last digit.
    """
    v = np.asarray(values, dtype=float)
    if v.ndim != 2:
        raise ValueError(f"values must be a 2-D array, got shape {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("cannot format non-finite values")
    n, k = v.shape
    q = np.rint(np.abs(v) * 10.0**decimals).astype(np.int64)
    ndig = max(decimals + 1, len(str(int(q.max()))) if q.size else 1)
    if ndig > 18:
        raise ValueError("values too large for fixed-point formatting")
    dot = 1 if decimals else 0
    width = 1 + ndig + dot  # sign, digits, decimal point
    pow10 = 10 ** np.arange(ndig, dtype=np.int64)
    nsig = np.maximum(decimals + 1, np.searchsorted(pow10, q, side="right"))  # digits shown
    j = np.arange(ndig)  # digit j is the j-th least significant
    col = np.where(j < decimals, width - 1 - j, width - 1 - dot - j)
    out = np.full((n, k, width + 1), ord(" "), dtype=np.uint8)
    rest = q.astype(np.int32) if ndig <= 9 else q.copy()
    for jj in range(ndig):  # a loop over the ≤ 18 digit positions, not over numbers
        out[..., col[jj]] = np.where(jj < nsig, (rest % 10).astype(np.uint8) + ord("0"), ord(" "))
        rest //= 10
    if decimals:
        out[..., width - 1 - decimals] = ord(".")
    neg = (v < 0) & (q > 0)
    rows, fields = np.nonzero(neg)
    out[rows, fields, col[nsig[neg] - 1] - 1] = ord("-")
    out[:, -1, width] = ord("\n")
    return out.tobytes()
