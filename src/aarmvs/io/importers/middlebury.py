"""Middlebury multi-view scenes: ``<name>_par.txt`` beside the images.

``<name>_par.txt``: a count line, then per image ``name k11..k33 r11..r33 t1 t2 t3`` with
projection ``K [R | t]``. The depth range comes from the bounding box that the dataset's
``README.txt`` gives as two lines ``(x y z)`` (its depth extent in each camera, see
:mod:`.common`), unless the options fix one; the box also supplies the points for view selection.
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.geometry.camera import Camera
from aarmvs.io.images import image_size
from aarmvs.io.importers.common import (
    DepthRange,
    assemble_scene,
    box_points,
    no_depth_range_error,
    user_depth_range,
    volume_depth_ranges,
)
from aarmvs.io.importers.options import ImportOptions
from aarmvs.io.scene import Scene

_TRIPLE = r"\(\s*([-+0-9.eE]+)[\s,]+([-+0-9.eE]+)[\s,]+([-+0-9.eE]+)\s*\)"
_BOUNDING_BOX = re.compile(r"bounding box[^(]*" + _TRIPLE + r"\s*" + _TRIPLE, re.IGNORECASE)


def find_par_file(src: Path) -> Path | None:
    """The ``*_par.txt`` of ``src`` (the file itself or the only one in the folder)."""
    if src.is_file():
        return src if src.name.endswith("_par.txt") else None
    found = sorted(src.glob("*_par.txt"))
    if len(found) > 1:
        raise file_error(src, f"several Middlebury parameter files ({', '.join(p.name for p in found)}); pass one")
    return found[0] if found else None


def read_par_file(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """``[(image name, K, R, t)]`` in file order."""
    try:
        lines = [line.split() for line in path.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as error:
        raise file_error(path, f"cannot read ({error})") from None
    try:
        count = int(lines[0][0]) if lines and len(lines[0]) == 1 else -1
    except ValueError:
        count = -1
    if count < 1:
        raise file_error(path, "line 1 must be the number of images")
    if len(lines) - 1 != count:
        raise file_error(path, f"line 1 says {count} images, found {len(lines) - 1} image lines")
    cameras = []
    for number, tokens in enumerate(lines[1:], start=2):
        if len(tokens) != 22:
            raise file_error(path, f"image line {number - 1} has {len(tokens)} fields, expected a name and 21 numbers")
        try:
            values = np.array([float(v) for v in tokens[1:]])
        except ValueError:
            raise file_error(path, f"line {number}: image line {number - 1} ({tokens[0]}) has a non-number") from None
        if not np.all(np.isfinite(values)):
            raise file_error(path, f"line {number}: image line {number - 1} ({tokens[0]}) has a non-finite number")
        cameras.append((tokens[0], values[:9].reshape(3, 3), values[9:18].reshape(3, 3), values[18:]))
    return cameras


def read_bounding_box(readme: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """The ``(lower, upper)`` corners from a Middlebury README, or None when it has none."""
    if not readme.is_file():
        return None
    match = _BOUNDING_BOX.search(readme.read_text(errors="replace"))
    if match is None:
        return None
    values = np.array([float(v) for v in match.groups()])
    return np.minimum(values[:3], values[3:]), np.maximum(values[:3], values[3:])


def load_middlebury(src: str | Path, options: ImportOptions | None = None) -> Scene:
    """Reads a Middlebury scene into a :class:`Scene` whose images are the source files.

    ``options`` are validated by the caller (:func:`.convert.load_source`, :func:`.convert.import_scene`).
    """
    src, options = Path(src), options or ImportOptions()
    par_file = find_par_file(src)
    if par_file is None:
        raise file_error(src, "no Middlebury *_par.txt file")
    image_dir = Path(options.images) if options.images else par_file.parent
    entries = read_par_file(par_file)
    cameras, paths = [], []
    for name, K, R, t in entries:
        path = image_dir / name
        if not path.is_file():
            raise file_error(par_file, f"names image {name}, which is not in {image_dir}")
        width, height = image_size(path)
        cameras.append(Camera(K, R, t, width, height))
        paths.append(path)
    box = read_bounding_box(par_file.parent / "README.txt")
    ranges = _depth_ranges(src, cameras, box, options)
    volume = box_points(*box) if box is not None else None
    return assemble_scene(src, paths, cameras, ranges, options, volume)


def _depth_ranges(
    src: Path, cameras: list[Camera], box: tuple[np.ndarray, np.ndarray] | None, options: ImportOptions
) -> list[DepthRange]:
    if options.has_depth_range:
        return [user_depth_range(options)] * len(cameras)
    if box is None:
        raise no_depth_range_error(src, "no bounding box in README.txt")
    # Depth is linear, so a box's depth extent is that of its eight corners.
    corners = np.array(list(itertools.product(*zip(box[0], box[1]))))

    def extent(index: int, camera: Camera) -> tuple[float, float]:
        depths = camera.world_to_camera(corners)[:, 2]
        return float(depths.min()), float(depths.max())

    return volume_depth_ranges(src, cameras, extent, options)
