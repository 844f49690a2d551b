"""Evaluation figures: error maps coloured to the view's own errors, histograms that say what overflowed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aarmvs.evaluation.plots import ERROR_PERCENTILE, error_colour_top, plot_depth_view, plot_histograms
from aarmvs.io.images import read_image


def test_the_error_colour_range_follows_the_errors_not_a_fixed_clip() -> None:
    errors = np.concatenate([np.linspace(0.0, 100.0, 1001), [np.nan]])
    assert error_colour_top(errors, threshold=8.0) == np.percentile(errors[:-1], ERROR_PERCENTILE)
    assert error_colour_top(np.full(4, np.nan), threshold=8.0) == 8.0


def test_figures_are_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    gt = 500.0 + rng.random((30, 40)) * 100
    pred = gt + rng.normal(0, 20, gt.shape)
    depth = plot_depth_view(tmp_path / "d.png", pred, gt, np.abs(pred - gt), "view", 8.0)
    histogram = plot_histograms(tmp_path / "h.png", {"|e|": np.abs(pred - gt).ravel()}, 16.0, "error", 8.0)
    for path in (depth, histogram):
        image = read_image(path)
        assert image.shape[0] > 200 and len(np.unique(image.reshape(-1, 3), axis=0)) > 50
