"""PCD files in every encoding (ascii, binary, binary_compressed) against a real PCD writer (pypcd4),
and the LZF decoder against the C implementation of LZF (python-neo-lzf, pypcd4's codec)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from sigmaslam import compiled
from sigmaslam.datasets.lzf import LzfError, lzf_decompress
from sigmaslam.datasets.pointfiles import read_pcd_columns, read_point_file
from sigmaslam.errors import InputError

lzf = pytest.importorskip("lzf", reason="python-neo-lzf (the test extra) writes the reference streams")

RNG = np.random.default_rng(14)
ENCODINGS = ("ascii", "binary", "binary_compressed")
# every numpy type a PCD field can have (pypcd4 writes all of them)
TYPES = ("f4", "f8", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8")


def _values(dtype: str, n: int) -> np.ndarray:
    """Values of ``dtype`` that every encoding holds exactly: pypcd4's ascii writes floats with 10
    decimals, so floats are multiples of 1/1024 (exact in binary and in 10 decimals)."""
    if dtype.startswith("f"):
        return (RNG.integers(-40_000, 40_000, n) / 1024.0).astype(dtype)
    info = np.iinfo(dtype)
    lo, hi = max(info.min, -(2**40)), min(info.max, 2**40)  # float64 holds these exactly
    return RNG.integers(lo, hi, n, endpoint=True).astype(dtype)


def _decoders(monkeypatch):
    """The Python token loop, and the compiled one when numba is installed."""
    yield "python"
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    if compiled.INSTALLED:
        monkeypatch.setattr(compiled, "AVAILABLE", True)
        yield "numba"


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("xyz_type", ["f4", "f8", "i2"])
def test_pypcd4_files_read_exactly(tmp_path, encoding, xyz_type):
    pypcd4 = pytest.importorskip("pypcd4", reason="pypcd4 (the test extra) is the reference PCD writer")
    n = 257
    names = ("x", "y", "z", "intensity", *(f"c_{t}" for t in TYPES))
    columns = [_values(xyz_type, n) for _ in range(3)] + [_values("f4", n)] + [_values(t, n) for t in TYPES]
    cloud = pypcd4.PointCloud.from_points(columns, names, [c.dtype for c in columns])
    path = tmp_path / f"cloud_{encoding}.pcd"
    cloud.save(path, encoding=pypcd4.Encoding(encoding))
    assert f"DATA {encoding}" in path.read_bytes()[:1000].decode("ascii", errors="replace")
    got, grid = read_pcd_columns(path)
    assert grid is None and set(got) == set(names)
    for name, values in zip(names, columns):
        assert got[name].dtype == np.float64
        np.testing.assert_array_equal(got[name], values.astype(np.float64), err_msg=name)
    scan = read_point_file(path)
    xyz = np.column_stack(columns[:3]).astype(float)
    keep = np.linalg.norm(xyz, axis=1) > 0  # the reader drops points at the origin
    np.testing.assert_array_equal(scan.points, xyz[keep])
    np.testing.assert_array_equal(scan.reflectance, columns[3].astype(float)[keep])


def _pcl_compressed(tmp_path, fields, width, height, name="pcl.pcd"):
    """A binary_compressed file in PCL's layout: the fields one after the other, a point's COUNT
    values together; ``fields`` = [(name, numpy type, (n, count) values)]."""
    n = width * height
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS " + " ".join(f for f, _, _ in fields)
            + "\nSIZE " + " ".join(str(np.dtype(t).itemsize) for _, t, _ in fields)
            + "\nTYPE " + " ".join({"f": "F", "i": "I", "u": "U"}[np.dtype(t).kind] for _, t, _ in fields)
            + "\nCOUNT " + " ".join(str(v.shape[1]) for _, _, v in fields)
            + f"\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}"
            + "\nDATA binary_compressed\n")
    raw = b"".join(np.ascontiguousarray(v.astype("<" + t)).tobytes() for _, t, v in fields)
    packed = lzf.compress(raw)
    path = tmp_path / name
    path.write_bytes(head.encode() + struct.pack("<II", len(packed), len(raw)) + packed)
    return path


def test_compressed_organized_cloud_with_counts_and_nan_cells(tmp_path):
    """PCL's layout for COUNT > 1 (a point's values together inside the field's block), the grid of
    an organized cloud and NaN cells (no return) dropped from the points but kept in the mask."""
    h, w = 4, 6
    xyz = RNG.uniform(-5, 5, (h * w, 3)).astype("f4")
    xyz[7] = np.nan
    normal = RNG.normal(size=(h * w, 3)).astype("f4")
    ring = np.repeat(np.arange(h, dtype="u2"), w)[:, None]
    fields = [("x", "f4", xyz[:, :1]), ("y", "f4", xyz[:, 1:2]), ("z", "f4", xyz[:, 2:]),
              ("normal", "f4", normal), ("ring", "u2", ring)]
    path = _pcl_compressed(tmp_path, fields, w, h)
    got, grid = read_pcd_columns(path)
    assert grid == (h, w)
    for j in range(3):
        np.testing.assert_array_equal(got[f"normal_{j}"], normal[:, j].astype(float))
    np.testing.assert_array_equal(got["ring"], ring[:, 0])
    scan = read_point_file(path)
    assert scan.grid_shape == (h, w) and scan.valid.sum() == h * w - 1 and not scan.valid[7]
    np.testing.assert_array_equal(scan.points, np.delete(xyz, 7, axis=0).astype(float))


@pytest.mark.parametrize("data", [
    b"",
    b"a",
    bytes(range(256)) * 40,                                   # incompressible runs
    b"abc" * 5000,                                            # overlapping back references
    b"\x00" * 70_000,                                         # the longest references (264 bytes)
    bytes(RNG.integers(0, 4, 30_000, dtype=np.uint8)),        # short random matches
    np.linspace(0, 1, 9000).astype("<f4").tobytes(),          # float data as in a scan
])
def test_lzf_decoder_matches_the_c_library(monkeypatch, data):
    packed = lzf.compress(data) if data else b""
    if packed is None:  # the C library refuses to expand: store it as literal runs ourselves
        packed = b"".join(bytes([len(data[i:i + 32]) - 1]) + data[i:i + 32] for i in range(0, len(data), 32))
    for _ in _decoders(monkeypatch):
        assert lzf_decompress(packed, len(data)) == data


def test_lzf_errors(monkeypatch):
    packed = lzf.compress(b"abcd" * 100)
    for _ in _decoders(monkeypatch):
        with pytest.raises(LzfError, match="truncated"):
            lzf_decompress(packed[:-1], 400)
        with pytest.raises(LzfError, match="header says 401"):
            lzf_decompress(packed, 401)
        with pytest.raises(LzfError, match="more bytes"):
            lzf_decompress(packed, 399)
        with pytest.raises(LzfError, match="before the start"):
            lzf_decompress(b"\x20\x00", 3)  # a reference as the first token
        with pytest.raises(LzfError, match="truncated"):
            lzf_decompress(b"\x05ab", 6)  # a literal run longer than what follows


def test_truncated_and_corrupt_compressed_pcd_are_input_errors(tmp_path):
    xyz = np.column_stack([np.arange(100) / 8, np.full(100, 2.5), np.repeat(np.arange(10), 10)]).astype("f4")
    good = _pcl_compressed(tmp_path, [("x", "f4", xyz[:, :1]), ("y", "f4", xyz[:, 1:2]),
                                      ("z", "f4", xyz[:, 2:])], 100, 1)
    raw = good.read_bytes()
    start = raw.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    size, usize = struct.unpack_from("<II", raw, start)
    cases = {
        "cut.pcd": (raw[:-5], "truncated"),
        "nosizes.pcd": (raw[:start + 3], "ends before its two sizes"),
        "usize.pcd": (raw[:start] + struct.pack("<II", size, usize + 4) + raw[start + 8:], "need 1200"),
        "ratio.pcd": (raw[:start].replace(b"100", b"9000000") + struct.pack("<II", 10, 108_000_000)
                      + raw[start + 8:], "cannot hold"),
        "corrupt.pcd": (raw[:start + 8] + b"\x3f\xff" + raw[start + 10:], "before the start"),
    }
    for name, (data, reason) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(InputError, match=reason) as err:
            read_point_file(tmp_path / name)
        assert str(err.value).startswith(str(tmp_path / name) + ": ")
