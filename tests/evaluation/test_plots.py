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


def _drawn_figure(text_x: float, align: str):
    """A 3x2 inch figure with one red label at ``text_x`` (figure fraction, ``align``: the label's end there),
    and a counter of its draws."""
    from matplotlib.figure import Figure

    class Counted(Figure):
        draws = 0

        def draw(self, renderer):
            Counted.draws += 1
            return super().draw(renderer)

    figure = plots.pyplot().figure(figsize=(3, 2), FigureClass=Counted)
    figure.add_subplot().plot([0, 1], [0, 1])
    figure.subplots_adjust(left=0.25, bottom=0.25)  # the tick labels well inside the canvas
    figure.text(text_x, 0.5, "label", color="red", fontsize=14, ha=align)
    return figure, Counted


def test_a_margin_beyond_the_canvas_is_added_without_a_second_draw(tmp_path: Path) -> None:
    figure, counted = _drawn_figure(1 - 0.03 / 3, "right")  # the label ends 0.03 inch from the right edge
    path = plots.save_figure(figure, tmp_path / "margin.png")
    image = read_image(path)
    assert counted.draws == 1
    red = (image[..., 0] > 180) & (image[..., 1] < 80) & (image[..., 2] < 80)
    margin = image.shape[1] - 1 - np.nonzero(red.any(axis=0))[0].max()
    assert margin >= plots.PAD_INCHES * plots.DPI - 2  # the whole padding after the label, though the canvas
    assert (image[:, -(margin - 3):] == 255).all()  # ended 0.03 inch after it: added in the background colour


def test_content_beyond_the_canvas_is_drawn_once_more_on_a_canvas_that_holds_it(tmp_path: Path) -> None:
    figure, counted = _drawn_figure(1.05, "left")  # the label starts beyond the right edge
    image = read_image(plots.save_figure(figure, tmp_path / "beyond.png"))
    assert counted.draws == 2
    assert image.shape[1] > 3.3 * plots.DPI  # wider than the canvas: the label is in the picture
    red = (image[..., 0] > 180) & (image[..., 1] < 80) & (image[..., 2] < 80)
    assert red[:, int(3 * plots.DPI):].any()
    assert (image[:, -3:] == 255).all()
