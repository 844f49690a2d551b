"""IDR / NeuS scenes: ``cameras_sphere.npz`` (or ``cameras.npz``) and ``image/`` or ``images/``.

``world_mat_i`` is the 4x4 ``K [R | t]`` of the i-th image in name order; it is split into
``K, R, t`` by RQ decomposition. ``scale_mat_i``, when present, maps the unit sphere onto the
object's bounding sphere (centre ``scale_mat[:3, 3]``, radius its largest singular value), which
gives each camera its depth range (the sphere's depth extent, see :mod:`.common`) and the points
used for view selection.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.geometry.camera import Camera
from aarmvs.io.images import IMAGE_SUFFIXES, image_size
from aarmvs.io.importers.common import (
    DepthRange,
    assemble_scene,
    no_depth_range_error,
    sphere_points,
    user_depth_range,
    volume_depth_ranges,
)
from aarmvs.io.importers.options import ImportOptions
from aarmvs.io.scene import Scene

CAMERA_FILES = ("cameras_sphere.npz", "cameras.npz", "cameras_large.npz")
IMAGE_FOLDERS = ("image", "images")


def find_camera_file(src: Path) -> Path | None:
    """The IDR camera file of ``src`` (the file itself or the first of CAMERA_FILES in it)."""
    if src.is_file():
        return src if src.suffix == ".npz" else None
    return next((src / name for name in CAMERA_FILES if (src / name).is_file()), None)


def load_idr(src: str | Path, options: ImportOptions | None = None) -> Scene:
    """Reads an IDR/NeuS scene into a :class:`Scene` whose images are the source files.

    ``options`` are validated by the caller (:func:`.convert.load_source`, :func:`.convert.import_scene`).
    """
    src, options = Path(src), options or ImportOptions()
    camera_file = find_camera_file(src)
    if camera_file is None:
        raise file_error(src, f"no IDR camera file ({', '.join(CAMERA_FILES)})")
    image_paths = _image_paths(camera_file.parent, options)
    matrices = _load_matrices(camera_file, len(image_paths))
    cameras = []
    for index, path in enumerate(image_paths):
        width, height = image_size(path)
        cameras.append(Camera.from_projection(matrices["world_mat"][index], width, height))
    spheres = [_sphere(camera_file, m) for m in matrices["scale_mat"]] if matrices["scale_mat"] else None
    ranges = _depth_ranges(src, cameras, spheres, options)
    volume = sphere_points(*spheres[0]) if spheres else None
    return assemble_scene(src, image_paths, cameras, ranges, options, volume)


def object_sphere(src: str | Path) -> tuple[np.ndarray, float] | None:
    """The object's bounding sphere (centre, radius) from the first ``scale_mat``, or None without one."""
    camera_file = find_camera_file(Path(src))
    if camera_file is None:
        return None
    try:
        with np.load(camera_file, allow_pickle=False) as data:
            scale = np.asarray(data["scale_mat_0"], dtype=np.float64) if "scale_mat_0" in data.files else None
    except (OSError, ValueError, TypeError, EOFError, zipfile.BadZipFile) as error:
        raise file_error(camera_file, f"cannot read camera file ({error})") from None
    return None if scale is None else _sphere(camera_file, scale)


def _image_paths(folder: Path, options: ImportOptions) -> list[Path]:
    candidates = [Path(options.images)] if options.images else [folder / name for name in IMAGE_FOLDERS]
    image_dir = next((c for c in candidates if c.is_dir()), None)
    if image_dir is None:
        raise file_error(folder, f"no image folder ({' or '.join(c.name + '/' for c in candidates)})")
    paths = sorted(p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not paths:
        raise file_error(image_dir, "no images")
    return paths


def _load_matrices(camera_file: Path, count: int) -> dict[str, list[np.ndarray]]:
    """``world_mat`` (and ``scale_mat`` if all present) for images 0..count-1, checked."""
    try:
        data = np.load(camera_file, allow_pickle=False)
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError("a single array (.npy), not an .npz archive of world_mat_i arrays")
        with data:
            arrays = {key: np.asarray(data[key], dtype=np.float64) for key in data.files}
    except (OSError, ValueError, TypeError, EOFError, zipfile.BadZipFile) as error:
        raise file_error(camera_file, f"cannot read camera file ({error})") from None
    world_count = sum(1 for key in arrays if re.fullmatch(r"world_mat_\d+", key))
    if world_count != count:
        raise file_error(camera_file, f"has {world_count} world_mat_i entries for {count} images")
    result: dict[str, list[np.ndarray]] = {"world_mat": [], "scale_mat": []}
    for i in range(count):
        world = arrays.get(f"world_mat_{i}")
        if world is None or world.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(world)):
            raise file_error(camera_file, f"world_mat_{i} is missing or not a finite 3x4/4x4 matrix")
        result["world_mat"].append(world)
        scale = arrays.get(f"scale_mat_{i}")
        if scale is not None:
            result["scale_mat"].append(scale)
    if len(result["scale_mat"]) not in (0, count):
        raise file_error(camera_file, "scale_mat_i is present for some images only")
    return result


def _sphere(camera_file: Path, scale_mat: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and radius of the image of the unit sphere under ``scale_mat``."""
    if scale_mat.shape != (4, 4) or not np.all(np.isfinite(scale_mat)):
        raise file_error(camera_file, "scale_mat is not a finite 4x4 matrix")
    radius = float(np.linalg.svd(scale_mat[:3, :3], compute_uv=False).max())
    if radius <= 0:
        raise file_error(camera_file, "scale_mat has zero scale")
    return scale_mat[:3, 3].copy(), radius


def _depth_ranges(
    src: Path, cameras: list[Camera], spheres: list[tuple[np.ndarray, float]] | None, options: ImportOptions
) -> list[DepthRange]:
    if options.has_depth_range:
        return [user_depth_range(options)] * len(cameras)
    if not spheres:
        raise no_depth_range_error(src, "the camera file has no scale_mat")

    def extent(index: int, camera: Camera) -> tuple[float, float]:
        # The depth z is linear with unit gradient, so a sphere spans exactly centre depth +- radius.
        center, radius = spheres[index]
        center_depth = float(camera.world_to_camera(center)[2])
        return center_depth - radius, center_depth + radius

    return volume_depth_ranges(src, cameras, extent, options)
