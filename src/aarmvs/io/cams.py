"""MVSNet camera files (``%08d_cam.txt``).

Format (DTU, BlendedMVS, Tanks and Temples as distributed with MVSNet)::

    extrinsic
    r11 r12 r13 t1        4x4 world-to-camera matrix, x_cam = R x_world + t
    r21 r22 r23 t2
    r31 r32 r33 t3
    0 0 0 1

    intrinsic
    fx 0 cx               3x3 intrinsics at the resolution of the image the file belongs to
    0 fy cy
    0 0 1

    depth_min depth_interval [num_depth [depth_max]]

The reader tolerates extra whitespace and blank lines and names the part that is missing or
malformed. The writer prints every number with the shortest text that reads back exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.io.atomic import atomic_write_text

# How far R^T R may be from the identity before the extrinsic is rejected (files often carry
# only 6-8 significant digits).
_ROTATION_TOLERANCE = 1e-3


@dataclass(frozen=True)
class CamFile:
    """The contents of one MVSNet cam file."""

    extrinsic: np.ndarray
    intrinsic: np.ndarray
    depth_min: float
    depth_interval: float
    num_depth: int | None = None
    depth_max: float | None = None


def read_cam(path: str | Path) -> CamFile:
    """Reads an MVSNet cam file; raises :class:`AarmvsError` naming the file and the problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise file_error(path, f"cannot read cam file ({error})") from None
    return parse_cam(text, path)


def parse_cam(text: str, path: str | Path = "<cam>") -> CamFile:
    """Parses the text of a cam file; ``path`` is only used in error messages."""
    lines = [line.split() for line in text.splitlines()]
    extrinsic_at = _find_header(lines, "extrinsic", path)
    intrinsic_at = _find_header(lines, "intrinsic", path)
    if extrinsic_at != _first_content_line(lines) or intrinsic_at < extrinsic_at:
        raise file_error(path, "expected 'extrinsic' header first, then 'intrinsic'")
    extrinsic = _matrix(lines[extrinsic_at + 1 : intrinsic_at], 4, "extrinsic", path)
    intrinsic_lines, depth_lines = _split_intrinsic_and_depth(lines[intrinsic_at + 1 :], path)
    intrinsic = _matrix(intrinsic_lines, 3, "intrinsic", path)
    _check_extrinsic(extrinsic, path)
    _check_intrinsic(intrinsic, path)
    depth_min, depth_interval, num_depth, depth_max = _depth_line(depth_lines, path)
    return CamFile(extrinsic, intrinsic, depth_min, depth_interval, num_depth, depth_max)


def write_cam(path: str | Path, *camera_and_depths, **named) -> None:
    """Writes an MVSNet cam file atomically; the arguments after ``path`` are those of :func:`format_cam`
    (extrinsic, intrinsic, depth_min, depth_interval, num_depth, depth_max; ``depth_max`` needs
    ``num_depth``)."""
    atomic_write_text(path, format_cam(path, *camera_and_depths, **named))


def format_cam(
    path: str | Path,
    extrinsic: np.ndarray,
    intrinsic: np.ndarray,
    depth_min: float,
    depth_interval: float,
    num_depth: int | None = None,
    depth_max: float | None = None,
) -> str:
    """The text of a cam file, checked with the reader's rules (errors name ``path``)."""
    extrinsic = np.asarray(extrinsic, dtype=np.float64)
    intrinsic = np.asarray(intrinsic, dtype=np.float64)
    if extrinsic.shape == (3, 4):
        extrinsic = np.vstack([extrinsic, [0.0, 0.0, 0.0, 1.0]])
    if extrinsic.shape != (4, 4) or intrinsic.shape != (3, 3):
        raise ValueError(f"extrinsic must be 4x4 and intrinsic 3x3, got {extrinsic.shape}, {intrinsic.shape}")
    if depth_max is not None and num_depth is None:
        raise ValueError("depth_max can only be written together with num_depth")
    depth_numbers = [_number(depth_min), _number(depth_interval)]
    if num_depth is not None:
        depth_numbers.append(str(int(num_depth)))
    if depth_max is not None:
        depth_numbers.append(_number(depth_max))
    text = "\n".join(
        ["extrinsic", *_rows(extrinsic), "", "intrinsic", *_rows(intrinsic), "", " ".join(depth_numbers), ""]
    )
    # Check what we write with the reader's rules, so no invalid file is ever produced.
    parse_cam(text, path)
    return text


# Parsing helpers -----------------------------------------------------------------------------------
def _find_header(lines: list[list[str]], name: str, path: str | Path) -> int:
    matches = [i for i, tokens in enumerate(lines) if tokens and tokens[0].lower() == name]
    if not matches:
        raise file_error(path, f"expected '{name}' header")
    if len(matches) > 1:
        raise file_error(path, f"'{name}' header appears {len(matches)} times")
    if len(lines[matches[0]]) != 1:
        raise file_error(path, f"'{name}' header line has extra text")
    return matches[0]


def _first_content_line(lines: list[list[str]]) -> int:
    return next(i for i, tokens in enumerate(lines) if tokens)


def _split_intrinsic_and_depth(
    lines: list[list[str]], path: str | Path
) -> tuple[list[list[str]], list[list[str]]]:
    """Splits the lines after 'intrinsic' into the matrix block and the depth line.

    Blank lines separate the two when present; otherwise the last non-blank line is the depth line.
    """
    groups: list[list[list[str]]] = []
    current: list[list[str]] = []
    for tokens in lines:
        if tokens:
            current.append(tokens)
        elif current:
            groups.append(current)
            current = []
    if current:
        groups.append(current)
    if not groups:
        raise file_error(path, "intrinsic has 0 numbers, expected 9")
    if len(groups) == 1:
        block = groups[0]
        if len(block) <= 3:
            return block, []
        return block[:-1], block[-1:]
    if len(groups) > 2:
        raise file_error(path, "unexpected extra lines after the depth line")
    return groups[0], groups[1]


def _matrix(lines: list[list[str]], size: int, name: str, path: str | Path) -> np.ndarray:
    tokens = [token for line in lines for token in line]
    if len(tokens) != size * size:
        raise file_error(path, f"{name} has {len(tokens)} numbers, expected {size * size}")
    values = [_float(token, name, path) for token in tokens]
    matrix = np.array(values, dtype=np.float64).reshape(size, size)
    if not np.all(np.isfinite(matrix)):
        raise file_error(path, f"{name} has non-finite numbers")
    return matrix


def _float(token: str, what: str, path: str | Path) -> float:
    try:
        return float(token)
    except ValueError:
        raise file_error(path, f"{what}: {token!r} is not a number") from None


def _check_extrinsic(extrinsic: np.ndarray, path: str | Path) -> None:
    if not np.allclose(extrinsic[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise file_error(path, f"extrinsic last row must be 0 0 0 1, got {extrinsic[3].tolist()}")
    rotation = extrinsic[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=_ROTATION_TOLERANCE) or np.linalg.det(rotation) < 0:
        raise file_error(path, "extrinsic rotation is not a rotation matrix (not orthonormal or det < 0)")


def _check_intrinsic(intrinsic: np.ndarray, path: str | Path) -> None:
    if not np.allclose(intrinsic[2], [0.0, 0.0, 1.0], atol=1e-6):
        raise file_error(path, f"intrinsic last row must be 0 0 1, got {intrinsic[2].tolist()}")
    if intrinsic[0, 0] <= 0 or intrinsic[1, 1] <= 0:
        raise file_error(path, "intrinsic focal lengths must be positive")


def _depth_line(lines: list[list[str]], path: str | Path) -> tuple[float, float, int | None, float | None]:
    if not lines:
        raise file_error(path, "missing depth line 'depth_min depth_interval [num_depth [depth_max]]'")
    if len(lines) > 1:
        raise file_error(path, "depth range must be one line 'depth_min depth_interval [num_depth [depth_max]]'")
    tokens = lines[0]
    if not 2 <= len(tokens) <= 4:
        raise file_error(path, f"depth line has {len(tokens)} numbers, expected 2 to 4")
    depth_min = _float(tokens[0], "depth line", path)
    depth_interval = _float(tokens[1], "depth line", path)
    num_depth = None
    depth_max = None
    if len(tokens) >= 3:
        count = _float(tokens[2], "depth line", path)
        if not math.isfinite(count) or count != int(count) or count < 1:
            raise file_error(path, f"num_depth must be a positive integer, got {tokens[2]!r}")
        num_depth = int(count)
    if len(tokens) == 4:
        depth_max = _float(tokens[3], "depth line", path)
    check_depth_range(depth_min, depth_interval, depth_max, path)
    return depth_min, depth_interval, num_depth, depth_max


def check_depth_range(
    depth_min: float, depth_interval: float, depth_max: float | None, where: str | Path
) -> None:
    """Raises unless the depths are finite and positive and ``depth_max > depth_min``."""
    values = [depth_min, depth_interval] + ([depth_max] if depth_max is not None else [])
    if not all(math.isfinite(v) and v > 0 for v in values):
        shown = " ".join(f"{v:g}" for v in values)
        raise AarmvsError(f"{where}: depth range must be finite and positive, got {shown}")
    if depth_max is not None and depth_max <= depth_min:
        raise AarmvsError(f"{where}: depth_max {depth_max:g} must exceed depth_min {depth_min:g}")


# Writing helpers ------------------------------------------------------------------------------------
def _number(value: float) -> str:
    """The shortest text that reads back as exactly ``value`` (as float64)."""
    value = float(value)
    return repr(0.0 if value == 0 else value)


def _rows(matrix: np.ndarray) -> list[str]:
    return [" ".join(_number(v) for v in row) for row in matrix]
