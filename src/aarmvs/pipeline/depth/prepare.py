"""Network inputs from a scene: standardised, resized, cropped or padded images and cameras.

The depth hypotheses are :mod:`aarmvs.pipeline.depth.sweep`'s.

This follows the authors' DTU test path (``docs/pipeline.md``):

1. the image is read as RGB and standardised per channel with the mean and the population standard
   deviation over the full-resolution image (float32);
2. it is resized by ONE scale ``s = min(W / w, H / h)`` so that it fits the ``W x H`` limit
   (bilinear on pixel centres, ``align_corners=False``, no antialiasing: OpenCV ``INTER_LINEAR``);
3. it is centre-cropped to a multiple of 8 (``fit="crop"``), or padded with zeros (the standardised
   mean) up to ``W x H`` (``fit="pad"``, the Tanks and Temples presets);
4. the intrinsics follow: the ``"mvsnet"`` convention scales ``fx, fy, cx, cy`` by ``s`` (what the
   released weights were trained and tested with), ``"exact"`` maps ``u -> s (u + 0.5) - 0.5``; a crop
   subtracts its start from ``cx, cy`` and padding adds its offset.

Steps 1 and 2 run in the other order (resize, then standardise with the full image's statistics): the
same numbers within float32 rounding, on the small image. Decoding a 1600x1200 image and its statistics
are the costly part (about 12 + 35 ms), so :class:`ViewLoader` prepares views in a background thread
ahead of the network and keeps the most recent ones.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import Iterable

import numpy as np
import torch
import torch.nn.functional as F

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.geometry.conventions import ResizeConvention
from aarmvs.pipeline.depth.options import PrepareOptions


@dataclass(frozen=True)
class InputGeometry:
    """How one image size maps to the network input: scale, resized size, crop or pad offsets."""

    source_size: tuple[int, int]
    scale: float
    resized_size: tuple[int, int]
    offset: tuple[int, int]  # crop start (positive) or minus the padding (negative), (x, y)
    size: tuple[int, int]  # final (width, height)


def plan_geometry(width: int, height: int, options: PrepareOptions) -> InputGeometry:
    """The resize scale and the crop or padding that turn a ``width x height`` image into an input."""
    max_width, max_height = options.max_size
    scale = min(max_width / width, max_height / height)
    if not options.upscale:
        scale = min(scale, 1.0)
    # The limiting side lands exactly on the limit; the small epsilon guards against 159.9999.
    resized = (max(1, math.floor(width * scale + 1e-6)), max(1, math.floor(height * scale + 1e-6)))
    if options.fit == "crop":
        size = tuple(max(options.multiple, side // options.multiple * options.multiple) for side in resized)
        if size[0] > resized[0] or size[1] > resized[1]:
            raise AarmvsError(f"image {width}x{height} is too small for the network (needs {options.multiple} px)")
        # The authors round the crop start up: ceil((h - new_h) / 2).
        offset = (math.ceil((resized[0] - size[0]) / 2), math.ceil((resized[1] - size[1]) / 2))
    else:
        size = (max_width, max_height)
        offset = (-((max_width - resized[0]) // 2), -((max_height - resized[1]) // 2))
    return InputGeometry((width, height), scale, resized, offset, (int(size[0]), int(size[1])))


def channel_statistics(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and population std of an ``(H, W, C)`` image as float32 ``(1, 1, C)`` arrays.

    For a C-contiguous image (the authors' layout) these are NumPy's float32 ``mean`` and ``var`` over
    axes ``(0, 1)`` bit for bit: sums in float32, one pixel after another, each divided by the pixel
    count in float64 and rounded to float32. Here each channel is summed as one contiguous run, about
    2.6 times faster than NumPy's reduction over the two outer axes (35 against 90 ms at 1600x1200);
    other layouts get the same sequential sums. A channel whose float32 deviations all come out zero
    gets std 1 instead of a division by zero.
    """
    count = image.shape[0] * image.shape[1]
    channels = image.shape[2]
    mean = np.empty((1, 1, channels), np.float32)
    std = np.empty((1, 1, channels), np.float32)
    for channel in range(channels):
        values = image[..., channel].astype(np.float32).ravel()
        # A running float32 sum, as NumPy's reduction over outer axes; np.sum of a contiguous run would
        # sum pairwise and round differently.
        mean[..., channel] = np.float64(np.add.accumulate(values)[-1]) / count
        np.subtract(values, mean[0, 0, channel], out=values)
        np.multiply(values, values, out=values)
        std[..., channel] = np.sqrt(np.float32(np.float64(np.add.accumulate(values)[-1]) / count))
    std[std == 0] = 1.0
    return mean, std


def standardize_image(image: np.ndarray) -> np.ndarray:
    """Per-channel ``(x - mean) / std`` over the whole image (population std), float32 ``(H, W, 3)``."""
    mean, std = channel_statistics(image)
    return (np.asarray(image, dtype=np.float32) - mean) / std


def _resize_chw(array: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear resize of ``(C, H, W)`` to ``size = (width, height)`` on pixel centres."""
    if (array.shape[-1], array.shape[-2]) == size:
        return array
    resized = F.interpolate(array[None], size=(size[1], size[0]), mode="bilinear", align_corners=False, antialias=False)
    return resized[0]


def _crop_or_pad(array: torch.Tensor, geometry: InputGeometry) -> torch.Tensor:
    """Applies the geometry's crop (positive offset) or zero padding (negative offset) to ``(C, H, W)``."""
    width, height = geometry.size
    left, top = geometry.offset
    if left >= 0 and top >= 0:
        return array[:, top : top + height, left : left + width]
    pad_left, pad_top = -left, -top
    pad_right = width - geometry.resized_size[0] - pad_left
    pad_bottom = height - geometry.resized_size[1] - pad_top
    return F.pad(array, (pad_left, pad_right, pad_top, pad_bottom))


def prepare_image(image: np.ndarray, geometry: InputGeometry) -> torch.Tensor:
    """The network input ``(3, H, W)`` float32 from an RGB image ``(h, w, 3)`` of any integer type.

    The statistics are the full-resolution image's; the image is resized first and standardised
    after, which equals standardising first (bilinear weights sum to one) within float32 rounding
    and touches only the small image."""
    mean, std = (torch.from_numpy(stat.reshape(-1, 1, 1)) for stat in channel_statistics(image))
    pixels = torch.from_numpy(np.asarray(image, dtype=np.float32)).permute(2, 0, 1)
    standardized = (_resize_chw(pixels, geometry.resized_size) - mean) / std
    return _crop_or_pad(standardized, geometry).contiguous()


def preview_image(image: np.ndarray, geometry: InputGeometry) -> np.ndarray:
    """The RGB uint8 image ``(H, W, 3)`` at the network resolution (for colours in fusion and previews)."""
    pixels = torch.from_numpy(np.asarray(image, dtype=np.float32)).permute(2, 0, 1)
    if image.dtype == np.uint16:
        pixels = pixels / 257.0
    fitted = _crop_or_pad(_resize_chw(pixels, geometry.resized_size), geometry)
    return fitted.round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()


def prepare_camera(camera: Camera, geometry: InputGeometry, convention: ResizeConvention) -> Camera:
    """The camera of the network input (the image resized, then cropped or padded)."""
    if geometry.scale == 1.0:
        resized = camera
    elif convention == "mvsnet":
        # The authors scale fx, fy, cx, cy by the scale itself, not by the rounded size ratio.
        scaled = camera.scaled(geometry.scale, "mvsnet")
        resized = Camera(scaled.K, scaled.R, scaled.t, *geometry.resized_size)
    else:
        resized = camera.resized(*geometry.resized_size, convention="exact")
    left, top = geometry.offset
    if left >= 0 and top >= 0:
        return resized.cropped(left, top, *geometry.size)
    width, height = geometry.size
    pad_right = width - geometry.resized_size[0] + left
    pad_bottom = height - geometry.resized_size[1] + top
    return resized.padded(-left, -top, pad_right, pad_bottom)


@dataclass
class PreparedView:
    """One view ready for the network: its input image, its camera and its preview colours."""

    view_id: int
    image: torch.Tensor  # (3, H, W) float32, standardised
    camera: Camera  # at the input resolution
    colors: np.ndarray  # (H, W, 3) uint8, the RGB image at the input resolution


def prepare_view(scene, view_id: int, options: PrepareOptions) -> PreparedView:
    """Reads, standardises and fits one view of an :class:`aarmvs.io.scene.Scene`."""
    view = scene.views.get(view_id)
    if view is None:
        raise AarmvsError(f"{scene.root}: view {view_id} is not in the scene")
    image = scene.load_image(view_id)
    height, width = image.shape[:2]
    if (width, height) != (view.camera.width, view.camera.height):
        raise AarmvsError(
            f"{view.image_path}: image is {width}x{height} but its camera was read for "
            f"{view.camera.width}x{view.camera.height}"
        )
    geometry = plan_geometry(width, height, options)
    return PreparedView(
        view_id=view_id,
        image=prepare_image(image, geometry),
        camera=prepare_camera(view.camera, geometry, options.resize_convention),
        colors=preview_image(image, geometry),
    )


# Background preparation --------------------------------------------------------------------------------
#: Seconds between checks for a signal while waiting for a prepared view.
POLL_SECONDS = 0.2


class ViewLoader:
    """Prepares views in a background thread and keeps the ``keep`` most recently used ones.

    ``prefetch(ids)`` queues views that will be needed soon; ``get(id)`` returns a prepared view,
    waiting for (or starting) its preparation. Errors raised while preparing surface in ``get``.
    """

    def __init__(self, scene, options: PrepareOptions, keep: int = 16) -> None:
        self._scene = scene
        self._options = options
        self._keep = max(1, keep)
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="aarmvs-prepare")
        self._futures: OrderedDict[int, Future] = OrderedDict()
        self._lock = threading.Lock()

    def _submit(self, view_id: int) -> Future:
        with self._lock:
            future = self._futures.get(view_id)
            if future is None:
                future = self._executor.submit(prepare_view, self._scene, view_id, self._options)
                self._futures[view_id] = future
            self._futures.move_to_end(view_id)
            while len(self._futures) > self._keep:
                oldest_id, oldest = next(iter(self._futures.items()))
                if not oldest.done():
                    break
                del self._futures[oldest_id]
            return future

    def prefetch(self, view_ids: Iterable[int]) -> None:
        """Starts preparing these views in the background (a no-op for views already queued)."""
        for view_id in view_ids:
            self._submit(view_id)

    def get(self, view_id: int) -> PreparedView:
        """The prepared view (blocks until it is ready; a Ctrl-C meanwhile is raised at once)."""
        future = self._submit(view_id)
        while True:
            try:  # short waits: a signal that another thread receives is then handled here within one
                return future.result(timeout=POLL_SECONDS)
            except FutureTimeout:
                continue

    def close(self, wait: bool = True) -> None:
        """Stops the background thread (pending preparations are cancelled); ``wait``: for the one in progress."""
        self._executor.shutdown(wait=wait, cancel_futures=True)

    def __enter__(self) -> "ViewLoader":
        return self

    def __exit__(self, kind, *exc_info) -> None:
        self.close(wait=kind is None)  # after an error or a Ctrl-C the view in progress is not waited for
