"""Mask files: the channel maximum that decides what a mask keeps."""

from __future__ import annotations

import numpy as np

from aarmvs.io.images import write_image
from aarmvs.io.masks import channel_max, read_mask


def test_channel_max_equals_numpy_max_over_the_channels():
    rng = np.random.default_rng(0)
    for dtype, top in ((np.uint8, 256), (np.uint16, 65536)):
        image = rng.integers(0, top, size=(37, 53, 3)).astype(dtype)
        largest = channel_max(image)
        assert largest.dtype == dtype
        np.testing.assert_array_equal(largest, image.max(axis=2))
    grey = rng.integers(0, 256, size=(5, 7)).astype(np.uint8)
    assert channel_max(grey) is grey


def test_a_colour_mask_keeps_every_pixel_with_a_channel_above_the_threshold(tmp_path):
    image = np.zeros((4, 6, 3), dtype=np.uint8)
    image[0, 0] = (0, 0, 9)  # only the blue channel is set
    image[1, 2] = (3, 0, 0)
    write_image(tmp_path / "mask.png", image)
    keep = read_mask(tmp_path / "mask.png", size=(6, 4), threshold=4)
    assert keep.sum() == 1 and keep[0, 0]
