"""Portable Float Map (PFM) depth and confidence maps.

Header: ``PF`` (3 channels) or ``Pf`` (1 channel), then ``width height``, then a scale whose sign
gives the byte order (negative: little-endian), each followed by whitespace; exactly one
whitespace character ends the header. Rows are stored bottom-up; this module returns and takes
arrays with rows top-down.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_path

_HEADER = re.compile(rb"\A(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s")


def read_pfm(path: str | Path) -> np.ndarray:
    """Reads a PFM file: float32 ``(H, W)`` for ``Pf`` or ``(H, W, 3)`` for ``PF``, rows top-down."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            kind, width, height, scale, expected, start = _read_header(handle, path)
            handle.seek(start)
            payload = handle.read(expected)  # only what the header declares, never more than the file holds
    except OSError as error:
        raise file_error(path, f"cannot read PFM file ({error})") from None
    channels = 3 if kind == b"PF" else 1
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    values = np.frombuffer(payload, dtype=dtype, count=width * height * channels)
    shape = (height, width, 3) if channels == 3 else (height, width)
    return np.ascontiguousarray(np.flipud(values.reshape(shape)).astype(np.float32))


def pfm_shape(path: str | Path) -> tuple[int, int]:
    """``(height, width)`` of a PFM file from its header alone, checked as :func:`read_pfm` checks it
    (a truncated file fails here too); the pixels are not read."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            _, width, height, _, _, _ = _read_header(handle, path)
    except OSError as error:
        raise file_error(path, f"cannot read PFM file ({error})") from None
    return height, width


def _read_header(handle, path: Path) -> tuple[bytes, int, int, float, int, int]:
    """``(kind, width, height, scale, payload bytes, payload offset)`` of an open PFM file, checked against
    the file's size."""
    match = _HEADER.match(handle.read(256))
    if match is None:
        raise file_error(path, "not a PFM file (expected a 'Pf' or 'PF' header, size and scale)")
    kind, width, height, scale, expected = _parse_header(path, match)
    available = path.stat().st_size - match.end()
    if available < expected:
        shape = f"{width}x{height}x{3 if kind == b'PF' else 1}"
        raise file_error(path, f"truncated PFM data: {available} bytes, expected {expected} for {shape}")
    return kind, width, height, scale, expected, match.end()


def _parse_header(path: Path, match: re.Match) -> tuple[bytes, int, int, float, int]:
    """``(kind, width, height, scale, payload bytes)`` of a matched header, checked."""
    kind, width, height, scale_text = match.groups()
    width, height = int(width), int(height)
    try:
        scale = float(scale_text)
    except ValueError:
        raise file_error(path, f"PFM scale {scale_text.decode()!r} is not a number") from None
    if scale == 0 or not np.isfinite(scale) or width == 0 or height == 0:
        raise file_error(path, f"PFM header has zero size or scale ({width}x{height}, scale {scale:g})")
    return kind, width, height, scale, width * height * (3 if kind == b"PF" else 1) * 4


def write_pfm(path: str | Path, array: np.ndarray) -> None:
    """Writes a ``(H, W)``, ``(H, W, 1)`` or ``(H, W, 3)`` array (rows top-down) as little-endian PFM."""
    array = np.asarray(array)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[..., 0]
    if not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)) or array.size == 0:
        raise ValueError(f"PFM holds (H, W) or (H, W, 3) arrays, got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.number) and array.dtype != np.bool_:
        raise ValueError(f"PFM holds numbers, got dtype {array.dtype}")
    kind = "PF" if array.ndim == 3 else "Pf"
    height, width = array.shape[:2]
    header = f"{kind}\n{width} {height}\n-1.0\n".encode("ascii")
    body = np.ascontiguousarray(np.flipud(array), dtype="<f4").tobytes()
    with atomic_path(path) as temporary:
        temporary.write_bytes(header + body)
