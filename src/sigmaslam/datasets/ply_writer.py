"""Binary little-endian PLY files of vertices and polygon faces, each with named properties.

A PLY file is a text header naming its elements (here ``vertex`` and optionally ``face``), each
with a count and typed properties, then the rows of every element in order. ``write_ply_mesh``
packs each element's properties into one numpy structured array (little-endian fields in the
header's order), so writing costs one ``tobytes`` per element; the faces' ``vertex_indices`` is a
list property (``uchar`` count, then ``int`` indices), packed per polygon size. The file is written
through a temporary file renamed over the target (:func:`sigmaslam.outputs.atomic_write_bytes`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..outputs import atomic_write_bytes

__all__ = ["PLY_TYPES", "ply_header", "write_ply_mesh"]

#: numpy dtype → PLY scalar type name
PLY_TYPES = {
    np.dtype("int8"): "char", np.dtype("uint8"): "uchar", np.dtype("int16"): "short",
    np.dtype("uint16"): "ushort", np.dtype("int32"): "int", np.dtype("uint32"): "uint",
    np.dtype("float32"): "float", np.dtype("float64"): "double",
}


def _columns(props: Mapping[str, ArrayLike], n: int, element: str) -> dict[str, np.ndarray]:
    out = {}
    for name, values in props.items():
        a = np.asarray(values)
        if a.dtype == np.dtype("int64"):  # numpy's default integer: PLY has no 64-bit type
            a = a.astype(np.int32)
        if a.dtype == np.dtype("bool"):
            a = a.astype(np.uint8)
        if a.dtype not in PLY_TYPES:
            raise ValueError(f"{element}.{name}: PLY has no type for {a.dtype}")
        if a.shape != (n,):
            raise ValueError(f"{element}.{name}: expected {n} values, got shape {a.shape}")
        if not name.isidentifier():
            raise ValueError(f"{element}.{name}: a property name must be one word")
        out[name] = a
    return out


def _packed(cols: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    rows = np.empty(n, dtype=[(k, v.dtype.newbyteorder("<")) for k, v in cols.items()])
    for k, v in cols.items():
        rows[k] = v
    return rows


def ply_header(n_vertices: int, vertex_props: Mapping[str, np.dtype], n_faces: int | None = None,
               face_props: Mapping[str, np.dtype] | None = None, comments: Sequence[str] = ()) -> str:
    """The header of a binary little-endian PLY file: ``element vertex`` with ``vertex_props`` and,
    unless ``n_faces`` is None (a point cloud), ``element face`` with ``vertex_indices`` then
    ``face_props``."""
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}".rstrip() for text in comments for c in text.splitlines()]
    lines.append(f"element vertex {n_vertices}")
    lines += [f"property {PLY_TYPES[np.dtype(t)]} {k}" for k, t in vertex_props.items()]
    if n_faces is not None:
        lines.append(f"element face {n_faces}")
        lines.append("property list uchar int vertex_indices")
        lines += [f"property {PLY_TYPES[np.dtype(t)]} {k}" for k, t in (face_props or {}).items()]
    lines.append("end_header")
    return "\n".join(lines) + "\n"


def write_ply_mesh(
    path: str | os.PathLike[str],
    vertex: Mapping[str, ArrayLike],
    faces: Sequence[ArrayLike] | None = None,
    face: Mapping[str, ArrayLike] | None = None,
    comments: Sequence[str] = (),
) -> Path:
    """Write a binary little-endian PLY file and return its path.

    ``vertex``: property name → ``(V,)`` values (``x``, ``y``, ``z`` first by convention, then e.g.
    ``red``, ``green``, ``blue`` as uint8); int64 is stored as int32 (PLY has no 64-bit integer).
    ``faces``: one index array per polygon (3 to 255 vertex indices, each in ``0..V-1``), or None
    for a point cloud. ``face``: property name → ``(F,)`` values, one per polygon. The faces are
    stored grouped by their number of vertices (triangles first), in the given order within a group,
    each row with its own properties.
    """
    n_v = len(next(iter(vertex.values()))) if vertex else 0
    vcols = _columns(vertex, n_v, "vertex")
    polys = [np.asarray(f, dtype=np.int64).ravel() for f in (faces or [])]
    fcols = _columns(face or {}, len(polys), "face")
    sizes = np.array([len(p) for p in polys], dtype=np.int64)
    if polys and (sizes.min() < 3 or sizes.max() > 255):
        raise ValueError("a face needs 3 to 255 vertices")
    if polys and (min(p.min() for p in polys) < 0 or max(p.max() for p in polys) >= n_v):
        raise ValueError(f"a face refers to a vertex outside 0..{n_v - 1}")
    header = ply_header(n_v, {k: v.dtype for k, v in vcols.items()}, None if faces is None else len(polys),
                        {k: v.dtype for k, v in fcols.items()}, comments)
    chunks: list = [header.encode("ascii"), _packed(vcols, n_v).tobytes()]
    for m in np.unique(sizes):  # faces of one size share a row layout: one packed block each
        sel = np.flatnonzero(sizes == m)
        dt = np.dtype([("n", "u1"), ("idx", "<i4", (int(m),))]
                      + [(k, v.dtype.newbyteorder("<")) for k, v in fcols.items()])
        block = np.empty(len(sel), dtype=dt)
        block["n"] = m
        block["idx"] = np.stack([polys[i] for i in sel])
        for k, v in fcols.items():
            block[k] = v[sel]
        chunks.append(block.tobytes())
    return atomic_write_bytes(path, chunks)
