"""Figures of an evaluation (matplotlib, Agg backend, written atomically as PNG) and error colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aarmvs.io.atomic import atomic_path

#: Colour of points/pixels whose error was not used (outside masks, beyond the cut-off).
UNUSED_COLOR = (160, 160, 160)
#: Percentile of a view's errors at which its error map's colour range ends.
ERROR_PERCENTILE = 99.0


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display), imported when first drawn."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


#: Resolution of the written figures (dots per inch) and the margin around their drawn content (inches).
DPI, PAD_INCHES = 110, 0.1


def save_figure(figure, path: str | Path) -> Path:
    """Writes ``figure`` as a PNG cropped to its drawn content plus :data:`PAD_INCHES`, atomically, and
    closes it. The figure is drawn once and the picture cropped (matplotlib's ``bbox_inches="tight"``,
    :func:`save_figure_tight`, lays the figure out twice: on a Zen 1 core 0.63-0.69 s against 0.51-0.68 s
    for a depth-view figure, 0.29 s against 0.22-0.26 s for a histogram). Where
    only the margin reaches beyond the figure's edges, the missing margin is added in the figure's
    background colour; where drawn content does, matplotlib draws the figure again on a canvas that
    holds it (once: the box is the one already measured)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    path = Path(path)
    figure.set_dpi(DPI)
    canvas = figure.canvas if isinstance(figure.canvas, FigureCanvasAgg) else FigureCanvasAgg(figure)
    canvas.draw()
    content = figure.get_tightbbox(canvas.get_renderer())
    rgba = np.asarray(canvas.buffer_rgba())
    with atomic_path(path) as temporary:
        if _inside(_pixel_box(content, rgba.shape[0]), rgba.shape):
            background = [round(255 * channel) for channel in figure.get_facecolor()]
            picture = _crop(rgba, _pixel_box(content.padded(PAD_INCHES), rgba.shape[0]), background)
            # RGB at zlib level 1 when opaque: smaller, and on a Zen 1 core 0.035 s to encode a 1401x429 figure
            # against 0.096 s for RGBA at the default level 6.
            opaque = bool((picture[..., 3] == 255).all())
            Image.fromarray(picture[..., :3] if opaque else picture).save(temporary, format="png", compress_level=1)
        else:
            figure.savefig(temporary, format="png", dpi=DPI, bbox_inches=content.padded(PAD_INCHES))
    pyplot().close(figure)
    return path


def _pixel_box(box, height: int) -> tuple[int, int, int, int]:
    """A box in inches (origin at the bottom) as pixel bounds left, top, right, bottom (rows from the top)."""
    import math

    return (math.floor(box.x0 * DPI), height - math.ceil(box.y1 * DPI),
            math.ceil(box.x1 * DPI), height - math.floor(box.y0 * DPI))


def _inside(bounds: tuple[int, int, int, int], shape: tuple[int, ...]) -> bool:
    left, top, right, bottom = bounds
    return left >= 0 and top >= 0 and right <= shape[1] and bottom <= shape[0]


def _crop(rgba: np.ndarray, bounds: tuple[int, int, int, int], background: list[int]) -> np.ndarray:
    """``rgba[top:bottom, left:right]``, the part of the bounds beyond the picture filled with ``background``."""
    left, top, right, bottom = bounds
    height, width = rgba.shape[:2]
    inner = rgba[max(top, 0):min(bottom, height), max(left, 0):min(right, width)]
    margins = ((max(-top, 0), max(bottom - height, 0)), (max(-left, 0), max(right - width, 0)))
    return np.stack([np.pad(inner[..., c], margins, constant_values=background[c]) for c in range(4)], axis=-1)


def save_figure_tight(figure, path: str | Path) -> Path:
    """:func:`save_figure` through matplotlib's ``bbox_inches="tight"`` (the plain route)."""
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=DPI, bbox_inches="tight", pad_inches=PAD_INCHES)
    pyplot().close(figure)
    return path


def plot_histograms(
    path: str | Path,
    series: dict[str, np.ndarray],
    max_value: float,
    xlabel: str,
    threshold: float | None = None,
    title: str = "",
) -> Path:
    """Histograms (as shares of each series' used values) of several error series on ``[0, max_value]``."""
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(7, 4))
    bins = np.linspace(0.0, max_value, 81)
    for label, values in series.items():
        values = np.asarray(values, dtype=np.float64)
        values = values[np.isfinite(values)]
        if len(values) == 0:
            continue
        weights = np.full(len(values), 1.0 / len(values))
        beyond = float(np.mean(values > max_value))
        axes.hist(np.minimum(values, max_value), bins=bins, weights=weights, histtype="step", linewidth=1.5,
                  label=f"{label} (n={len(values)}, mean={values.mean():.4g}, {100 * beyond:.1f}% > {max_value:g})")
    if threshold is not None:
        axes.axvline(threshold, color="k", linestyle="--", linewidth=1, label=f"threshold {threshold:g}")
    axes.set_xlabel(f"{xlabel} (the last bin also counts everything > {max_value:g})")
    axes.set_ylabel("share of used values")
    axes.set_title(title or "error histogram (last bin includes larger values)")
    axes.legend(fontsize=8)
    axes.grid(alpha=0.3)
    return save_figure(figure, path)


def plot_cumulative(
    path: str | Path,
    distances: np.ndarray,
    curves: dict[str, np.ndarray],
    xlabel: str,
    threshold: float | None = None,
    title: str = "",
) -> Path:
    """Cumulative curves (share below a distance, in %) such as precision and recall."""
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(7, 4))
    for label, values in curves.items():
        axes.plot(distances, 100.0 * np.asarray(values), linewidth=2, label=label)
    if threshold is not None:
        axes.axvline(threshold, color="k", linestyle="--", linewidth=1, label=f"tau = {threshold:g}")
    axes.set_xlim(0, float(np.max(distances)) if len(distances) else 1.0)
    axes.set_ylim(0, 100)
    axes.set_xlabel(xlabel)
    axes.set_ylabel("share below distance (%)")
    axes.set_title(title or "cumulative precision and recall")
    axes.legend(fontsize=8, loc="lower right")
    axes.grid(alpha=0.3)
    return save_figure(figure, path)


def error_colour_top(error: np.ndarray, threshold: float, percentile: float = ERROR_PERCENTILE) -> float:
    """The top of an error map's colour range: the ``percentile`` of its finite errors (the threshold if none)."""
    finite = error[np.isfinite(error)]
    top = float(np.percentile(finite, percentile)) if finite.size else threshold
    return top if top > 0 else max(threshold, 1e-12)


def plot_depth_view(
    path: str | Path,
    pred: np.ndarray,
    gt: np.ndarray,
    error: np.ndarray,
    title: str,
    error_max: float,
) -> Path:
    """Three panels: predicted depth, ground-truth depth (same colour range) and absolute error.

    The error's colours are linear up to ``error_max`` (the evaluation's largest threshold, marked on
    the colour bar) and logarithmic beyond, up to the view's 99th-percentile error: neither the small
    errors nor the large ones are saturated by a fixed clip.
    """
    from matplotlib.colors import Normalize, SymLogNorm

    plt = pyplot()
    with np.errstate(invalid="ignore"):
        gt_valid = gt[np.isfinite(gt) & (gt > 0)]
        pred_shown = np.where(np.isfinite(pred) & (pred > 0), pred, np.nan)
        gt_shown = np.where(np.isfinite(gt) & (gt > 0), gt, np.nan)
    low, high = (np.percentile(gt_valid, [1, 99]) if len(gt_valid) else (0.0, 1.0))
    if not high > low:
        high = low + 1.0
    error_top = error_colour_top(error, error_max)
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    error_norm = (SymLogNorm(linthresh=error_max, vmin=0.0, vmax=error_top, base=10) if 0 < error_max < error_top
                  else Normalize(0.0, error_top))
    panels = [
        (pred_shown, "prediction (depth)", "viridis", Normalize(low, high)),
        (gt_shown, "ground truth (depth)", "viridis", Normalize(low, high)),
        (error, f"|error| (log above {error_max:g}, to p{ERROR_PERCENTILE:g} = {error_top:.3g})", "magma", error_norm),
    ]
    for axes_, (image, label, cmap, norm) in zip(axes, panels):
        colormap = plt.get_cmap(cmap).with_extremes(bad=np.array(UNUSED_COLOR) / 255.0)
        shown = axes_.imshow(np.ma.masked_invalid(image), cmap=colormap, norm=norm, interpolation="nearest")
        axes_.set_title(label)
        axes_.axis("off")
        bar = figure.colorbar(shown, ax=axes_, fraction=0.046, pad=0.04)
        if image is error and 0 < error_max < error_top:
            bar.ax.axhline(error_max, color="c", linewidth=2)
            bar.ax.text(1.6, error_max, f"threshold {error_max:g}", transform=bar.ax.get_yaxis_transform(),
                        va="center", fontsize=8, color="c")
    figure.suptitle(title)
    return save_figure(figure, path)


def error_colors(distances: np.ndarray, max_value: float, colormap: str = "jet") -> np.ndarray:
    """uint8 RGB per distance: the colormap over ``[0, max_value]`` (clipped), grey where not finite."""
    plt = pyplot()
    distances = np.asarray(distances, dtype=np.float64)
    finite = np.isfinite(distances)
    scaled = np.clip(np.where(finite, distances, 0.0) / max(max_value, 1e-12), 0.0, 1.0)
    colors = (plt.get_cmap(colormap)(scaled)[:, :3] * 255.0 + 0.5).astype(np.uint8)
    colors[~finite] = UNUSED_COLOR
    return colors
