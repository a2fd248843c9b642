"""LZF decompression (the codec of PCD ``DATA binary_compressed``), exact and checked.

An LZF stream is a sequence of tokens, each starting with a control byte ``c``:

* ``c < 32``: a literal run, the next ``c + 1`` bytes are copied to the output;
* otherwise a back reference: length ``L = c >> 5`` (when ``L = 7``, the next byte is added to
  it), then one more byte ``b``; ``L + 2`` bytes are copied from ``D + 1`` bytes back in the output,
  ``D = (c & 31) · 256 + b``. The copy may overlap what it writes (a run of one repeated pattern).

:func:`lzf_decompress` returns exactly ``size`` bytes or raises :class:`LzfError` naming what is
wrong (a token running past the end of the input, a reference before the start of the output,
output longer or shorter than ``size``). The token loop is compiled with numba when the ``fast``
extra is installed (and ``SIGMASLAM_JIT`` is not 0, as for :mod:`sigmaslam.compiled`); otherwise a
Python loop copies whole runs with slice assignments. For a 300,000-point scan (x, y, z, intensity
as float32: 4.8 MB) the Python loop takes about 0.4 s of CPU, the compiled one 0.02 s.
"""

from __future__ import annotations

import numpy as np

#: status codes of the token loop
_OK, _INPUT_ENDS, _BAD_REFERENCE, _OUTPUT_OVERFLOWS = 0, 1, 2, 3
_REASONS = {
    _INPUT_ENDS: "the compressed data ends inside a token (truncated)",
    _BAD_REFERENCE: "a back reference points before the start of the data (corrupt)",
    _OUTPUT_OVERFLOWS: "the data decompresses to more bytes than the header says (corrupt)",
}


class LzfError(ValueError):
    """A corrupt or truncated LZF stream; the message says what is wrong."""


def _decode_python(src: bytes, size: int) -> tuple[bytearray, int, int]:
    """The token loop over ``src`` into a new buffer of ``size`` bytes: (buffer, bytes written, status)."""
    out = bytearray(size)
    ip, op, n = 0, 0, len(src)
    while ip < n:
        c = src[ip]
        ip += 1
        if c < 32:  # literal run of c + 1 bytes
            run = c + 1
            if ip + run > n:
                return out, op, _INPUT_ENDS
            if op + run > size:
                return out, op, _OUTPUT_OVERFLOWS
            out[op:op + run] = src[ip:ip + run]
            ip += run
            op += run
            continue
        length = c >> 5
        if length == 7:
            if ip >= n:
                return out, op, _INPUT_ENDS
            length += src[ip]
            ip += 1
        if ip >= n:
            return out, op, _INPUT_ENDS
        ref = op - ((c & 31) << 8) - src[ip] - 1
        ip += 1
        length += 2
        if ref < 0:
            return out, op, _BAD_REFERENCE
        if op + length > size:
            return out, op, _OUTPUT_OVERFLOWS
        back = op - ref
        if back >= length:  # no overlap: one slice copy
            out[op:op + length] = out[ref:ref + length]
        else:  # the copy reads what it writes: the last `back` bytes repeated
            pattern = out[ref:op]
            out[op:op + length] = (pattern * (length // back + 1))[:length]
        op += length
    return out, op, _OK


def _decode_loop(src, out):  # pragma: no cover - compiled (its Python twin is _decode_python)
    """The token loop, byte by byte, on uint8 arrays: (bytes written, status)."""
    ip, op, n, size = 0, 0, src.shape[0], out.shape[0]
    while ip < n:
        c = np.int64(src[ip])
        ip += 1
        if c < 32:
            run = c + 1
            if ip + run > n:
                return op, _INPUT_ENDS
            if op + run > size:
                return op, _OUTPUT_OVERFLOWS
            for k in range(run):
                out[op + k] = src[ip + k]
            ip += run
            op += run
            continue
        length = c >> 5
        if length == 7:
            if ip >= n:
                return op, _INPUT_ENDS
            length += np.int64(src[ip])
            ip += 1
        if ip >= n:
            return op, _INPUT_ENDS
        ref = op - ((c & 31) << 8) - np.int64(src[ip]) - 1
        ip += 1
        length += 2
        if ref < 0:
            return op, _BAD_REFERENCE
        if op + length > size:
            return op, _OUTPUT_OVERFLOWS
        for k in range(length):  # forward, byte by byte: overlapping copies repeat the pattern
            out[op + k] = out[ref + k]
        op += length
    return op, _OK


_compiled_loop: list = []  # the numba-compiled _decode_loop (or None without numba), made once


def _compiled_decoder():
    """The compiled token loop, or ``None`` when numba is not in use (``compiled.AVAILABLE``)."""
    # imported here, not at the top: numba stays out of ``import sigmaslam.datasets`` until a
    # compressed PCD is read (the CLI imports the readers to check its arguments)
    from .. import compiled

    if not compiled.AVAILABLE:
        return None
    if not _compiled_loop:
        _compiled_loop.append(compiled.jit(_decode_loop))
    return _compiled_loop[0]


def lzf_decompress(data: bytes, size: int) -> bytes:
    """The ``size`` bytes that the LZF stream ``data`` decompresses to.

    Raises :class:`LzfError` when the stream is truncated or corrupt, or decompresses to a
    different number of bytes than ``size``.
    """
    if size < 0:
        raise LzfError(f"negative decompressed size {size}")
    kernel = _compiled_decoder()
    if kernel is not None:
        buf = np.empty(size, dtype=np.uint8)
        written, status = kernel(np.frombuffer(data, dtype=np.uint8), buf)
        result = buf.tobytes()
    else:
        out, written, status = _decode_python(bytes(data), size)
        result = bytes(out)
    if status != _OK:
        raise LzfError(f"{_REASONS[status]}, after {written} of {size} bytes")
    if written != size:
        raise LzfError(f"the data decompresses to {written} bytes, the header says {size} (truncated)")
    return result
