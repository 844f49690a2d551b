"""Preview pictures of depth and confidence maps: a colormap and a colour bar with range and units."""

from __future__ import annotations

import numpy as np

#: Height of the colour bar strip below a preview, as a share of the image height (at least 26 px).
BAR_SHARE = 0.16
MIN_BAR_HEIGHT = 26


def colorize(values: np.ndarray, low: float, high: float, colormap: str) -> np.ndarray:
    """``(H, W)`` values to RGB uint8 through a matplotlib colormap over ``[low, high]``; non-finite black."""
    import matplotlib

    finite = np.isfinite(values)
    scaled = np.clip((np.where(finite, values, low) - low) / max(high - low, 1e-12), 0.0, 1.0)
    rgb = (matplotlib.colormaps[colormap](scaled)[..., :3] * 255).round().astype(np.uint8)
    rgb[~finite] = 0
    return rgb


def format_value(value: float) -> str:
    """A short label for a colour bar end."""
    return f"{value:.4g}"


def with_colour_bar(rgb: np.ndarray, low: float, high: float, label: str, colormap: str) -> np.ndarray:
    """``rgb`` with a strip below it: the colormap from ``low`` to ``high``, both values and ``label``."""
    from PIL import Image, ImageDraw, ImageFont

    height, width = rgb.shape[:2]
    bar_height = max(MIN_BAR_HEIGHT, int(round(BAR_SHARE * height)))
    gradient = colorize(np.linspace(0.0, 1.0, width)[None, :], 0.0, 1.0, colormap)
    strip = np.full((bar_height, width, 3), 255, np.uint8)
    strip[: bar_height // 2] = gradient
    canvas = Image.fromarray(np.concatenate([rgb, strip], axis=0))
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default(size=max(9, bar_height // 2 - 3))
    top = height + bar_height // 2
    low_text, high_text = format_value(low), format_value(high)
    draw.text((1, top), low_text, fill=(0, 0, 0), font=font)
    draw.text((width - 1, top), high_text, fill=(0, 0, 0), font=font, anchor="ra")
    draw.text((width // 2, top), label, fill=(0, 0, 0), font=font, anchor="ma")
    return np.asarray(canvas)


def depth_preview(depth: np.ndarray, low: float, high: float, colormap: str, units: str = "scene units") -> np.ndarray:
    """A depth map in ``colormap`` over ``[low, high]`` with its colour bar."""
    return with_colour_bar(colorize(depth, low, high, colormap), low, high, f"depth ({units})", colormap)


def confidence_preview(confidence: np.ndarray) -> np.ndarray:
    """A confidence map in magma over ``[0, 1]`` with its colour bar."""
    return with_colour_bar(colorize(confidence, 0.0, 1.0, "magma"), 0.0, 1.0, "confidence", "magma")


def value_range(values: np.ndarray, percentiles: tuple[float, float] = (1.0, 99.0)) -> tuple[float, float]:
    """The ``percentiles`` of the finite positive values (``(0, 1)`` when there are none)."""
    valid = values[np.isfinite(values) & (values > 0)]
    if valid.size == 0:
        return 0.0, 1.0
    low, high = (float(v) for v in np.percentile(valid, percentiles))
    return (low, high) if high > low else (low, low + 1.0)
