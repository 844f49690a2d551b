"""Masks of views or photos: one image per view, nonzero = keep.

A mask belongs to an image named ``NAME`` when it is ``NAME.png`` (COLMAP's ``mask_path``
convention), ``NAME`` itself, ``STEM.png``, or, for numbered names, any file with the same number
(DTU's IDR layout pairs ``mask/010.png`` with ``image/000010.png``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.io.images import read_image


def find_mask(mask_dir: str | Path, image_name: str) -> Path | None:
    """The mask of ``image_name`` in ``mask_dir`` (see the module notes), or None."""
    mask_dir = Path(mask_dir)
    stem = Path(image_name).stem
    for candidate in (f"{image_name}.png", image_name, f"{stem}.png"):
        if (mask_dir / candidate).is_file():
            return mask_dir / candidate
    if stem.isdigit():
        numbered = [p for p in sorted(mask_dir.iterdir()) if p.is_file() and p.stem.isdigit() and int(p.stem) == int(stem)]
        return numbered[0] if numbered else None
    return None


def require_mask(mask_dir: str | Path, image_name: str) -> Path:
    """:func:`find_mask`, or an error naming the folder and the image."""
    mask = find_mask(mask_dir, image_name)
    if mask is None:
        raise file_error(mask_dir, f"no mask for {image_name} (expected {image_name}.png, {Path(image_name).stem}.png "
                                   "or the same number)")
    return mask


def read_mask(path: str | Path, size: tuple[int, int] | None = None, threshold: int = 0) -> np.ndarray:
    """A mask file as bool ``(H, W)``: any channel above ``threshold`` keeps; checked against ``size`` (W, H)."""
    values = channel_max(np.asarray(read_image(path)))
    if size is not None and values.shape != (size[1], size[0]):
        raise file_error(path, f"mask is {values.shape[1]}x{values.shape[0]}, its image {size[0]}x{size[1]}")
    return values > threshold


def channel_max(image: np.ndarray) -> np.ndarray:
    """The largest channel of each pixel of an ``(H, W, C)`` image as ``(H, W)`` (an ``(H, W)`` image as it is).

    Equal to ``image.max(axis=2)``, as elementwise maxima of the channel planes: numpy's reduction over a
    short last axis is about ten times slower (a quarter of ``aarmvs import``'s CPU time on DTU's masks).
    """
    if image.ndim != 3:
        return image
    largest = image[..., 0].copy()
    for channel in range(1, image.shape[2]):
        np.maximum(largest, image[..., channel], out=largest)
    return largest


def mask_image(keep: np.ndarray) -> np.ndarray:
    """A bool mask as the uint8 0/255 image that is written."""
    return np.where(keep, 255, 0).astype(np.uint8)
