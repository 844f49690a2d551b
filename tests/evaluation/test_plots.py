"""Evaluation figures: error maps coloured to the view's own errors, histograms that say what overflowed."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aarmvs.evaluation import plots
from aarmvs.evaluation.plots import ERROR_PERCENTILE, error_colour_top, plot_depth_view, plot_histograms
from aarmvs.io.images import read_image
from tests.support import colour_codes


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
        assert image.shape[0] > 200 and len(np.unique(colour_codes(image))) > 50


def test_the_figure_drawn_once_and_cropped_equals_matplotlibs_tight_figure(tmp_path: Path, monkeypatch) -> None:
    """:func:`plots.save_figure` (one draw, then a crop) against matplotlib's ``bbox_inches="tight"``
    (:func:`plots.save_figure_tight`): the same picture within a pixel or two of placement, nothing cut off."""
    rng = np.random.default_rng(0)
    gt = 500.0 + rng.random((30, 40)) * 100
    pred = gt + rng.normal(0, 20, gt.shape)
    written = {}
    for name, route in {"once": plots.save_figure, "tight": plots.save_figure_tight}.items():
        monkeypatch.setattr(plots, "save_figure", route)  # the route every figure of the module is written by
        depth = plot_depth_view(tmp_path / f"d_{name}.png", pred, gt, np.abs(pred - gt), "view", 8.0)
        histogram = plot_histograms(tmp_path / f"h_{name}.png", {"|e|": np.abs(pred - gt).ravel()}, 16.0, "error", 8.0)
        written[name] = (read_image(depth), read_image(histogram))
    for once, tight in zip(written["once"], written["tight"]):
        assert abs(once.shape[0] - tight.shape[0]) <= 12 and abs(once.shape[1] - tight.shape[1]) <= 12
        edges = np.concatenate([once[:3].reshape(-1, 3), once[-3:].reshape(-1, 3),
                                once[:, :3].reshape(-1, 3), once[:, -3:].reshape(-1, 3)])
        assert (edges == 255).all()  # a white margin on every side: nothing drawn was cut off
        colours = {tuple(c) for c in once.reshape(-1, 3)}
        shared = colours & {tuple(c) for c in tight.reshape(-1, 3)}
        assert len(shared) > 0.8 * len(colours)  # the same colour map, text and lines
