"""Figures of an evaluation (matplotlib, Agg backend, written atomically as PNG) and error colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from aarmvs.io.atomic import atomic_path

#: Colour of points/pixels whose error was not used (outside masks, beyond the cut-off).
UNUSED_COLOR = (160, 160, 160)


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only, no display), imported when first drawn."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(figure, path: str | Path) -> Path:
    """Writes ``figure`` as a PNG, atomically, and closes it."""
    path = Path(path)
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=110, bbox_inches="tight")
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
        axes.hist(np.minimum(values, max_value), bins=bins, weights=weights, histtype="step", linewidth=1.5,
                  label=f"{label} (n={len(values)}, mean={values.mean():.4g})")
    if threshold is not None:
        axes.axvline(threshold, color="k", linestyle="--", linewidth=1, label=f"threshold {threshold:g}")
    axes.set_xlabel(xlabel)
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


def plot_depth_view(
    path: str | Path,
    pred: np.ndarray,
    gt: np.ndarray,
    error: np.ndarray,
    title: str,
    error_max: float,
) -> Path:
    """Three panels: predicted depth, ground-truth depth (same colour range) and absolute error."""
    plt = pyplot()
    with np.errstate(invalid="ignore"):
        gt_valid = gt[np.isfinite(gt) & (gt > 0)]
        pred_shown = np.where(np.isfinite(pred) & (pred > 0), pred, np.nan)
        gt_shown = np.where(np.isfinite(gt) & (gt > 0), gt, np.nan)
    low, high = (np.percentile(gt_valid, [1, 99]) if len(gt_valid) else (0.0, 1.0))
    if not high > low:
        high = low + 1.0
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    panels = [
        (pred_shown, "prediction", "viridis", low, high),
        (gt_shown, "ground truth", "viridis", low, high),
        (error, f"|error| (clipped at {error_max:g})", "magma", 0.0, error_max),
    ]
    for axes_, (image, label, cmap, vmin, vmax) in zip(axes, panels):
        colormap = plt.get_cmap(cmap).with_extremes(bad=np.array(UNUSED_COLOR) / 255.0)
        shown = axes_.imshow(np.ma.masked_invalid(image), cmap=colormap, vmin=vmin, vmax=vmax, interpolation="nearest")
        axes_.set_title(label)
        axes_.axis("off")
        figure.colorbar(shown, ax=axes_, fraction=0.046, pad=0.04)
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
