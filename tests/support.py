"""Paths and helpers shared by the test modules (the real `aarmvs` command in a subprocess)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

#: The repository's root folder and ``../shared`` beside it (real data, released weights, references).
ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


def open3d_or_skip():
    """Open3D, or a skip that says how to install it (its wheel fails with OSError without libusb-1.0)."""
    import pytest

    try:
        import open3d
    except (ImportError, OSError) as error:
        pytest.skip(f"needs Open3D: pip install 'aarmvs[mesh]' and apt-get install -y libusb-1.0-0 ({error})")
    return open3d


def run_aarmvs(*args: str, timeout: float = 300, env_extra: dict[str, str] | None = None,
               **popen) -> subprocess.CompletedProcess[str]:
    """Runs the real ``aarmvs`` command (this interpreter's entry point) with one torch thread."""
    import os
    import sys

    command = [str(Path(sys.executable).with_name("aarmvs")), *args]
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(env_extra or {})}
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=env, **popen)


def run_aarmvs_here(*args: str) -> subprocess.CompletedProcess[str]:
    """``aarmvs ARGS`` through ``aarmvs.cli.main`` in this process (for tests that are not about the
    process: no interpreter and torch start-up); the result has the form :func:`run_aarmvs` returns."""
    import io
    from contextlib import redirect_stderr, redirect_stdout

    from aarmvs.cli import main

    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as stop:  # a flag argparse refuses: the status a process would exit with
            code = stop.code if isinstance(stop.code, int) else int(stop.code is not None)
    return subprocess.CompletedProcess(["aarmvs", *args], code, out.getvalue(), err.getvalue())


def one_error_line(result: subprocess.CompletedProcess[str]) -> str:
    """The single stderr line of a command that failed as a user error (exit 2, no traceback)."""
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr[-3000:]
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in result.stderr, result.stderr[-3000:]
    return lines[0]


def write_png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG of a few hundred bytes whose header claims ``width`` x ``height`` RGB pixels (a decompression bomb)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b""))
    return path


def kernel_cache_without(folder: Path, root: Path, missing: list[str]) -> Path:
    """numba's cache folder of one kernel module (``folder``, each kernel cached there) copied into the cache
    folder ``root``, less the index files of the kernels ``missing``: a cache from which those kernels alone are
    to be compiled (numba finds no entry without its index). Returns the copy."""
    import shutil

    copy = root / folder.name
    shutil.copytree(folder, copy)
    for name in missing:
        indexes = list(copy.glob(f"*.{name}-*.nbi"))
        assert indexes, f"{name} is not cached in {folder}"
        for index in indexes:
            index.unlink()
    return copy


def colour_codes(image: np.ndarray) -> np.ndarray:
    """Each pixel's RGB of an 8-bit image as one integer (``r << 16 | g << 8 | b``): distinct colours are
    distinct codes, and ``np.unique`` sorts these integers about 6x faster than it sorts rows of pixels
    (1650x462 pixels of noise: 0.31 against 2.0 CPU s)."""
    rgb = np.asarray(image, np.uint32).reshape(-1, image.shape[-1])[:, :3]
    return rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2]
