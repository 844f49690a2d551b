"""Checks of the depth stage that must pass before its output folder is touched, beyond the scene reader's:
the preview colormap, each view's network input size, the cameras' intrinsics (a focal length of 1e-300 px
or a skew of 1e12 is no camera), 8-bit images, and depth hypotheses that float32 can hold."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.prepare import plan_geometry

#: A focal length between these multiples of the image's larger side (a 0.06 degree to a 179.9 degree view).
FOCAL_RANGE = (1e-3, 1e3)


def check_colormap(name: str) -> None:
    import matplotlib

    if name not in matplotlib.colormaps:
        raise AarmvsError(f"--colormap {name!r} is not a matplotlib colormap (e.g. viridis, magma, turbo, jet)")


def camera_source(scene, view_id: int) -> str:
    """The file a view's camera came from, for messages (the scene folder when it is not a cam file)."""
    path = Path(scene.root) / "cams" / f"{view_id:08d}_cam.txt"
    return str(path) if path.is_file() else f"{scene.root} (view {view_id})"


def check_intrinsics(scene, view_id: int) -> None:
    """Refuses a camera whose intrinsics no lens has: focal lengths outside :data:`FOCAL_RANGE` times the image
    size, a skew larger than the focal length, a principal point far outside the image."""
    view = scene.views[view_id]
    K, width, height = np.asarray(view.camera.K, dtype=np.float64), view.camera.width, view.camera.height
    side = max(width, height)
    low, high = FOCAL_RANGE[0] * side, FOCAL_RANGE[1] * side
    where = camera_source(scene, view_id)
    for name, value in (("fx", K[0, 0]), ("fy", K[1, 1])):
        if not (np.isfinite(value) and low <= value <= high):
            raise file_error(where, f"focal length {name} = {value:g} px is not a camera's for a {width}x{height} "
                             f"image (expected {low:g} to {high:g} px)")
    if not (np.isfinite(K[0, 1]) and abs(K[0, 1]) <= min(K[0, 0], K[1, 1])):
        raise file_error(where, f"skew {K[0, 1]:g} is larger than the focal length ({K[0, 0]:g} px)")
    for name, value, size in (("cx", K[0, 2], width), ("cy", K[1, 2], height)):
        if not (np.isfinite(value) and -size <= value <= 2 * size):
            raise file_error(where, f"principal point {name} = {value:g} px lies far outside the {width}x{height} image")


def check_eight_bit(path: Path) -> None:
    """Refuses an image that is not 8 bits per channel (read from its header, without decoding it)."""
    from PIL import Image

    with Image.open(path) as image:
        mode = image.mode
    if mode not in ("L", "RGB", "RGBA", "P", "LA", "1", "CMYK", "YCbCr"):
        raise file_error(path, f"expected an 8-bit image, got PIL mode {mode} (convert it to 8 bits per channel)")


def check_input_size(scene, view_id: int, options: DepthOptions) -> None:
    view = scene.views[view_id]
    try:
        plan_geometry(view.camera.width, view.camera.height, options.prepare)
    except AarmvsError as error:
        width, height = options.prepare.max_size
        raise file_error(view.image_path, f"{error} at --max-size {width}x{height}") from None


def check_hypotheses(scene, view_id: int, values: np.ndarray) -> None:
    """The hypotheses as the network gets them (float32): finite and increasing."""
    with np.errstate(over="ignore"):  # beyond float32: inf, refused below
        as_float32 = np.asarray(values, dtype=np.float64).astype(np.float32)
    if not np.isfinite(as_float32).all() or not (np.diff(as_float32) > 0).all():
        raise file_error(camera_source(scene, view_id), f"depth range {float(values[0]):g} to {float(values[-1]):g} "
                         "does not fit float32 as distinct increasing values; check depth_min and the interval")


def check_depth_inputs(scene, references: dict[int, np.ndarray], used: Iterable[int], options: DepthOptions) -> None:
    """Every check of this module: ``references`` maps each reference view to its hypotheses, ``used`` are
    all views of their view sets."""
    check_colormap(options.colormap)
    for view_id, values in references.items():
        check_hypotheses(scene, view_id, values)
    for view_id in sorted(set(used)):
        check_intrinsics(scene, view_id)
        check_input_size(scene, view_id, options)
        check_eight_bit(scene.views[view_id].image_path)
