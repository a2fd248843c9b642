"""Point files of other tools: ``.npy``, ``.ply`` (ascii, binary), ``.pcd`` (ascii, binary,
binary_compressed), ``.xyz``.

Points are taken as they are, in metres, in the sensor's right-handed frame (the convention of
these formats in robotics); no unit or handedness conversion. Organized clouds keep their grid:
a PCD with ``HEIGHT > 1`` or an ``.npy`` array of shape ``(H, W, 3)``, where non-finite points
mark grid cells without a return. ``np.load`` never unpickles (``allow_pickle=False``).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import InputError
from .base import ScanPoints, range_mask
from .lzf import LzfError, lzf_decompress
from .ply_writer import write_ply_mesh
from .text import format_exact, read_numeric_table, read_text

Array = NDArray[np.float64]

#: most bytes an LZF stream can expand to per compressed byte (a 3-byte reference writes 264)
_LZF_MAX_RATIO = 88

#: file suffixes this module reads
POINT_SUFFIXES = (".npy", ".ply", ".pcd", ".xyz")

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def _finish(path, xyz: Array, grid: tuple[int, int] | None, intensity: Array | None,
            min_range: float, max_range: float) -> ScanPoints:
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    keep = range_mask(xyz, min_range, max_range)
    return ScanPoints(xyz[keep], grid, keep if grid is not None else None,
                      None if intensity is None else np.asarray(intensity, dtype=float)[keep])


def _is_real(dtype: np.dtype) -> bool:
    """Integer or floating point (not complex, bool, string or object)."""
    return np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)


def _read_npy(path: Path) -> tuple[Array, tuple[int, int] | None]:
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(path, f"not a readable .npy array ({exc})") from exc
    if arr.dtype.names:
        if not {"x", "y", "z"} <= set(arr.dtype.names):
            raise InputError(path, f"structured array without x, y, z fields: {arr.dtype.names}")
        if not all(arr.dtype[f].shape == () and _is_real(arr.dtype[f]) for f in "xyz"):
            raise InputError(path, "structured array whose x, y, z fields are not plain real numbers")
        arr = np.stack([arr["x"], arr["y"], arr["z"]], axis=-1)
    if not _is_real(arr.dtype):
        raise InputError(path, f"expected a real numeric array, got dtype {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] >= 3:
        return arr[..., :3].astype(float).reshape(-1, 3), (arr.shape[0], arr.shape[1])
    if arr.ndim == 2 and arr.shape[1] >= 3:
        return arr[:, :3].astype(float), None
    raise InputError(path, f"expected an array of shape (N, 3) or (H, W, 3), got {arr.shape}")


def _read_xyz(path: Path) -> Array:
    text = read_text(path)
    if "," in text:
        text = text.replace(",", " ")
    table = read_numeric_table(path, None, text=text)
    if table.shape[0] and table.shape[1] < 3:
        raise InputError(path, f"expected at least 3 numbers per line, found {table.shape[1]}")
    return table[:, :3] if table.shape[0] else np.empty((0, 3))


def _header(raw: bytes, path: Path, end_marker: bytes, first: bytes | None) -> tuple[list[str], int]:
    """Header lines (decoded) and the byte offset where the data starts."""
    lines, pos = [], 0
    while True:
        nl = raw.find(b"\n", pos)
        if nl < 0:
            raise InputError(path, "header does not end (missing '" + end_marker.decode() + "')")
        line = raw[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if first is not None and not lines and line != first.decode():
            raise InputError(path, f"not a {first.decode().upper()} file (first line {line!r})", line=1)
        lines.append(line)
        if line.split()[:1] == [end_marker.decode()]:
            return lines, pos


def _read_ply(path: Path) -> tuple[Array, Array | None]:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read file ({exc.strerror})") from exc
    lines, start = _header(raw, path, b"end_header", b"ply")
    fmt, elements = None, []  # elements: [name, count, [(prop, dtype | None for lists)]]
    for k, line in enumerate(lines, start=1):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] in ("format", "element", "property") and len(tok) < {"format": 2}.get(tok[0], 3):
            raise InputError(path, f"incomplete header line {line!r}", line=k)
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            if not (tok[2].isdigit() and tok[2].isascii()):
                raise InputError(path, f"element count must be a whole number >= 0, got {tok[2]!r}", line=k)
            elements.append([tok[1], int(tok[2]), []])
        elif tok[0] == "property":
            if not elements:
                raise InputError(path, "property before any element", line=k)
            if tok[-1] in [name for name, _ in elements[-1][2]]:
                raise InputError(path, f"property {tok[-1]!r} given twice", line=k)
            if tok[1] == "list":
                elements[-1][2].append((tok[-1], None))
            elif tok[1] in _PLY_TYPES:
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise InputError(path, f"unknown property type {tok[1]!r}", line=k)
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(path, f"unsupported PLY format {fmt!r}")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise InputError(path, "no vertex element")
    before = elements[: names.index("vertex")]
    vertex = elements[names.index("vertex")]
    props = [p for p, _ in vertex[2]]
    if not {"x", "y", "z"} <= set(props):
        raise InputError(path, f"vertex element without x, y, z properties: {props}")
    if any(t is None for _, t in vertex[2]) or any(t is None for e in before for _, t in e[2]):
        raise InputError(path, "list properties before or in the vertex element are not supported")
    if fmt == "ascii":
        body = raw[start:].decode("ascii", errors="replace").splitlines()
        skip = sum(e[1] for e in before)
        rows = body[skip: skip + vertex[1]]
        if len(rows) < vertex[1]:
            raise InputError(path, f"{vertex[1]} vertices declared, {len(rows)} found")
        try:
            table = np.array(" ".join(rows).split(), dtype=float).reshape(vertex[1], len(props))
        except ValueError:
            # blank lines in front keep the line numbers of error messages those of the file
            text = "\n" * (len(lines) + skip) + "\n".join(rows)
            table = read_numeric_table(path, {len(props)}, header=False, text=text)
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        offset = start + sum(e[1] * np.dtype([(p, order + t) for p, t in e[2]]).itemsize for e in before)
        dtype = np.dtype([(p, order + t) for p, t in vertex[2]])
        if len(raw) < offset + vertex[1] * dtype.itemsize:
            raise InputError(path, f"file too short for {vertex[1]} vertices")
        data = np.frombuffer(raw, dtype=dtype, count=vertex[1], offset=offset)
        table = np.column_stack([data[p].astype(float) for p in props])
    xyz = table[:, [props.index("x"), props.index("y"), props.index("z")]]
    inten = next((table[:, props.index(n)] for n in ("intensity", "reflectance", "scalar_intensity")
                  if n in props), None)
    return xyz, inten


def _pcd_compressed_columns(path: Path, raw: bytes, start: int, n: int,
                            field_columns: list[tuple[str, list[str]]]) -> dict[str, Array]:
    """The columns of a PCD ``DATA binary_compressed`` body (PCL's layout).

    After the header: ``compressed_size`` and ``uncompressed_size`` (uint32, little-endian), then
    ``compressed_size`` bytes of LZF (:mod:`.lzf`). The decompressed buffer holds the fields one
    after the other (structure of arrays): field f is ``n · COUNT_f · SIZE_f`` bytes, the COUNT_f
    values of a point next to each other.
    """
    if len(raw) < start + 8:
        raise InputError(path, "binary_compressed data ends before its two sizes (truncated)")
    compressed_size, uncompressed_size = struct.unpack_from("<II", raw, start)
    itemsize = sum(np.dtype(t).itemsize * len(names) for t, names in field_columns)
    if uncompressed_size != n * itemsize:
        raise InputError(path, f"binary_compressed: {uncompressed_size} uncompressed bytes, but {n} points "
                               f"of {itemsize} bytes need {n * itemsize}")
    body = raw[start + 8: start + 8 + compressed_size]
    if len(body) < compressed_size:
        raise InputError(path, f"binary_compressed: {compressed_size} compressed bytes declared, the file "
                               f"holds {len(body)} (truncated)")
    if uncompressed_size > _LZF_MAX_RATIO * compressed_size:
        raise InputError(path, f"binary_compressed: {compressed_size} compressed bytes cannot hold "
                               f"{uncompressed_size} bytes (corrupt sizes)")
    try:
        buf = lzf_decompress(body, uncompressed_size)
    except LzfError as exc:
        raise InputError(path, f"binary_compressed: {exc}") from exc
    get, offset = {}, 0
    for t, names in field_columns:
        values = np.frombuffer(buf, dtype=t, count=n * len(names), offset=offset).reshape(n, len(names))
        offset += values.nbytes
        for j, name in enumerate(names):
            get[name] = values[:, j].astype(float)
    return get


def read_pcd_columns(path: str | os.PathLike[str]) -> tuple[dict[str, Array], tuple[int, int] | None]:
    """Every column of a PCD file (``DATA ascii``, ``binary`` or ``binary_compressed``) as float64.

    Returns ``({name: (POINTS,) values}, grid)``: a field with ``COUNT c > 1`` gives the columns
    ``name_0 … name_{c-1}``; a repeated name (PCL's ``_`` padding) gets ``#k`` appended, k the
    field's position. ``grid`` is ``(HEIGHT, WIDTH)`` when ``HEIGHT > 1`` and the cloud is the full
    grid, else ``None``. Fields may be ``F`` of 2, 4 or 8 bytes, ``I`` or ``U`` of 1, 2, 4 or 8
    (little-endian, as PCL writes them); 64-bit integers above 2⁵³ lose precision as float64.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read file ({exc.strerror})") from exc
    lines, start = _header(raw, path, b"DATA", None)
    head: dict[str, list[str]] = {}
    for line in lines:
        tok = line.split()
        if tok and not tok[0].startswith("#"):
            head[tok[0].upper()] = tok[1:]
    try:
        fields = head["FIELDS"]
        sizes = [int(v) for v in head.get("SIZE", ["4"] * len(fields))]
        types = head.get("TYPE", ["F"] * len(fields))
        counts = [int(v) for v in head.get("COUNT", ["1"] * len(fields))]
        width, height = int(head["WIDTH"][0]), int(head.get("HEIGHT", ["1"])[0])
        n = int(head.get("POINTS", [str(width * height)])[0])
        data_kind = head["DATA"][0].lower()
    except (KeyError, ValueError, IndexError) as exc:
        raise InputError(path, f"incomplete PCD header ({exc})") from exc
    if not {"x", "y", "z"} <= set(fields):
        raise InputError(path, f"PCD without x, y, z fields: {fields}")
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise InputError(path, "PCD header: FIELDS, SIZE, TYPE and COUNT differ in length")
    multi = [f for f, c in zip(fields, counts) if f in ("x", "y", "z") and c != 1]
    if multi:
        raise InputError(path, f"PCD header: field(s) {', '.join(multi)} must have COUNT 1")
    if min(counts) < 1 or n < 0 or width < 0 or height < 0:
        raise InputError(path, "PCD header: COUNT must be >= 1, WIDTH, HEIGHT and POINTS >= 0")
    if sum(counts) > len(raw):  # each value takes at least one byte: a COUNT like 1e20 is no file
        raise InputError(path, f"PCD header: {sum(counts)} values per point is more than the file holds")
    cols: list[str] = []
    dtype_fields = []
    field_columns: list[tuple[str, list[str]]] = []  # (numpy type, its column names) per field
    for k, (f, s, t, c) in enumerate(zip(fields, sizes, types, counts)):
        code = {"F": "f", "I": "i", "U": "u"}.get(t.upper())
        if code is None:
            raise InputError(path, f"unknown PCD field type {t!r}")
        if s not in ((2, 4, 8) if code == "f" else (1, 2, 4, 8)):
            raise InputError(path, f"PCD field {f!r}: no {t} type of {s} bytes")
        names = []
        for j in range(c):
            name = f if c == 1 else f"{f}_{j}"
            if name in cols:  # PCL repeats "_" padding fields
                name = f"{name}#{k}"
            cols.append(name)
            names.append(name)
            dtype_fields.append((name, f"<{code}{s}"))
        field_columns.append((f"<{code}{s}", names))
    if data_kind == "ascii":
        table = read_numeric_table(path, {len(cols)}, header=False, finite=False,
                                   text="\n" * len(lines) + raw[start:].decode("ascii", errors="replace"))
        if table.shape[0] != n:
            raise InputError(path, f"{n} points declared, {table.shape[0]} found")
        get = {name: table[:, k] for k, name in enumerate(cols)}
    elif data_kind == "binary":
        dtype = np.dtype(dtype_fields)
        if len(raw) < start + n * dtype.itemsize:
            raise InputError(path, f"file too short for {n} points")
        data = np.frombuffer(raw, dtype=dtype, count=n, offset=start)
        get = {name: data[name].astype(float) for name in dtype.names}
    elif data_kind == "binary_compressed":
        get = _pcd_compressed_columns(path, raw, start, n, field_columns)
    else:
        raise InputError(path, f"PCD DATA {data_kind!r} is not supported "
                               "(ascii, binary or binary_compressed)")
    return get, (height, width) if height > 1 and height * width == n else None


def _read_pcd(path: Path) -> tuple[Array, tuple[int, int] | None, Array | None]:
    get, grid = read_pcd_columns(path)
    return np.column_stack([get["x"], get["y"], get["z"]]), grid, get.get("intensity")


def read_point_file(path: str | os.PathLike[str], min_range: float = 0.0,
                    max_range: float = np.inf) -> ScanPoints:
    """Read one ``.npy`` / ``.ply`` / ``.pcd`` / ``.xyz`` file, range-filtered (metres)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if not p.is_file():
        raise InputError(p, "no such file")
    if suffix == ".npy":
        xyz, grid = _read_npy(p)
        return _finish(p, xyz, grid, None, min_range, max_range)
    if suffix == ".xyz":
        return _finish(p, _read_xyz(p), None, None, min_range, max_range)
    if suffix == ".ply":
        xyz, inten = _read_ply(p)
        return _finish(p, xyz, None, inten, min_range, max_range)
    if suffix == ".pcd":
        xyz, grid, inten = _read_pcd(p)
        return _finish(p, xyz, grid, inten, min_range, max_range)
    raise InputError(p, f"unknown point file type {suffix!r} (expected one of {', '.join(POINT_SUFFIXES)})")


def write_ply(path: str | os.PathLike[str], points: ArrayLike, binary: bool = True) -> None:
    """Write points ``(N, 3)`` as a PLY file: binary little-endian doubles (the map's writer,
    :func:`~sigmaslam.datasets.ply_writer.write_ply_mesh`), or ascii with exact round-trip floats."""
    xyz = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 3))
    if binary:
        write_ply_mesh(path, {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]},
                       comments=["written by sigmaslam"])
        return
    header = (f"ply\nformat ascii 1.0\ncomment written by sigmaslam\nelement vertex {xyz.shape[0]}\n"
              "property double x\nproperty double y\nproperty double z\nend_header\n")
    Path(path).write_bytes(header.encode("ascii") + format_exact(xyz).encode("ascii"))


def write_pcd(path: str | os.PathLike[str], points: ArrayLike, binary: bool = True,
              grid_shape: tuple[int, int] | None = None) -> None:
    """Write points ``(N, 3)`` as a PCD v0.7 file (float64 fields); ``grid_shape`` = (HEIGHT, WIDTH)."""
    xyz = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 3))
    height, width = grid_shape if grid_shape is not None else (1, xyz.shape[0])
    if height * width != xyz.shape[0]:
        raise ValueError(f"grid {height}×{width} does not hold {xyz.shape[0]} points")
    header = ("# .PCD v0.7 - written by sigmaslam\nVERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\n"
              f"COUNT 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {xyz.shape[0]}\nDATA {'binary' if binary else 'ascii'}\n")
    if binary:
        body = xyz.astype("<f8").tobytes()
    else:
        body = format_exact(xyz).encode("ascii")
    Path(path).write_bytes(header.encode("ascii") + body)


def write_xyz(path: str | os.PathLike[str], points: ArrayLike) -> None:
    """Write points ``(N, 3)`` as ``x y z`` lines (exact round-trip floats)."""
    xyz = np.asarray(points, dtype=float).reshape(-1, 3)
    Path(path).write_text(format_exact(xyz), encoding="utf-8")
