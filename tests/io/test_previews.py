"""Depth and confidence previews carry a colour bar with their range and units."""

from __future__ import annotations

import numpy as np

from aarmvs.io.previews import BAR_SHARE, MIN_BAR_HEIGHT, colorize, confidence_preview, depth_preview, value_range


def test_the_bar_spans_the_colormap_under_an_unchanged_map() -> None:
    depth = np.linspace(400.0, 900.0, 200 * 160).reshape(160, 200)
    depth[0, 0] = np.nan
    preview = depth_preview(depth, 400.0, 900.0, "viridis", units="mm")
    bar_height = max(MIN_BAR_HEIGHT, round(BAR_SHARE * 160))
    assert preview.shape == (160 + bar_height, 200, 3)
    assert np.array_equal(preview[:160], colorize(depth, 400.0, 900.0, "viridis"))
    ends = colorize(np.array([[0.0, 1.0]]), 0.0, 1.0, "viridis")[0]
    assert np.array_equal(preview[161, 0], ends[0]) and np.array_equal(preview[161, -1], ends[1])
    labels = preview[160 + bar_height // 2 :]
    assert (labels < 128).any(axis=2).sum() > 50  # the range and the units are written in black
    blank = depth_preview(depth, 400.0, 900.0, "viridis", units="")
    assert not np.array_equal(blank, preview)


def test_confidence_preview_and_value_range() -> None:
    assert confidence_preview(np.full((40, 60), 0.5)).shape == (40 + MIN_BAR_HEIGHT, 60, 3)
    assert value_range(np.array([np.nan, -1.0, 0.0])) == (0.0, 1.0)
    low, high = value_range(np.arange(1.0, 101.0))
    assert 1.0 < low < 3.0 and 98.0 < high < 100.0
