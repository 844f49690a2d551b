"""Which depths a reference view's plane sweep tests: a range first, then D hypotheses over it.

The range a sweep covers, per reference view, in order of preference:

1. ``--depth-min`` / ``--depth-max`` (each replaces that end of the scene's range);
2. an explicit ``--interval-scale s``: ``depth_min + k * depth_interval * s`` for ``k < D`` (the MVSNet
   cam-file convention; the range then follows D, and the run says when it misses the scene);
3. the scene's own range (:func:`scene_depth_range`): the cam file's ``depth_max``; else, with a
   ``num_depth``, ``depth_min + depth_interval * (num_depth - 1)``; else (DTU's two-number line
   ``425.0 2.5``) ``depth_min + depth_interval * span_intervals``, where ``span_intervals = 0.4 * 511``
   is what the authors' D=512 sweep at interval x 0.4 covers (425-936 mm on DTU). D hypotheses are
   spread over this range whatever D is, so changing ``--num-depths`` changes the spacing, not the range.

Spacing: linear in depth, or uniform in inverse depth (``--inverse-depth``); left to the rule
(``inverse_depth=None``), a sweep is inverse when its far end is at least :data:`INVERSE_DEPTH_RATIO`
times its near end (deep outdoor scenes), linear otherwise (DTU's 936/425 = 2.2 stays linear).
Imported scenes and photos carry their range in the cam files: from the sparse points' 1st and 99th
depth percentile widened by 20 %, or a bounding volume widened by 5 % (``aarmvs.io.importers.common``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from aarmvs.errors import AarmvsError

if TYPE_CHECKING:
    import numpy as np

#: A sweep whose far end is at least this many times its near end is spaced in inverse depth.
INVERSE_DEPTH_RATIO = 3.0
#: Intervals the authors' DTU sweep spans (D=512 hypotheses at 0.4 x the cam file's interval).
DTU_SPAN_INTERVALS = 0.4 * 511
#: Below this share of the scene's depth range the run warns before it starts.
COVERAGE_WARNING = 0.95


@dataclass(frozen=True)
class SweepSettings:
    """The depth options that decide the hypotheses (a view of :class:`DepthOptions`)."""

    num_depths: int
    interval_scale: float | None = None
    inverse_depth: bool | None = None
    depth_min: float | None = None
    depth_max: float | None = None
    span_intervals: float = DTU_SPAN_INTERVALS

    @classmethod
    def of(cls, options) -> "SweepSettings":
        """The sweep part of a :class:`aarmvs.pipeline.depth.predict.DepthOptions`."""
        return cls(options.num_depths, options.interval_scale, options.inverse_depth, options.depth_min,
                   options.depth_max, options.span_intervals)

    def validate(self) -> None:
        """Raises :class:`AarmvsError` for impossible settings."""
        for name in ("interval_scale", "depth_min", "depth_max", "span_intervals"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise AarmvsError(f"--{name.replace('_', '-')} must be positive, got {value}")
        if self.depth_min is not None and self.depth_max is not None and self.depth_max <= self.depth_min:
            raise AarmvsError(f"--depth-max {self.depth_max} must exceed --depth-min {self.depth_min}")
        if self.interval_scale is not None and self.depth_max is not None:
            raise AarmvsError("give --interval-scale or --depth-max, not both (each decides the far end)")


def scene_depth_range(view, span_intervals: float = DTU_SPAN_INTERVALS) -> tuple[float, float]:
    """The depth range the scene's cam file gives this view (see the module notes)."""
    near = float(view.depth_min)
    if view.depth_max is not None:
        return near, float(view.depth_max)
    if view.num_depth:
        return near, near + float(view.depth_interval) * (int(view.num_depth) - 1)
    return near, near + float(view.depth_interval) * span_intervals


def sweep_range(view, settings: SweepSettings) -> tuple[float, float]:
    """The near and far end of this view's sweep."""
    near, far = scene_depth_range(view, settings.span_intervals)
    if settings.depth_min is not None:
        near = settings.depth_min
    if settings.interval_scale is not None:
        far = near + float(view.depth_interval) * settings.interval_scale * (settings.num_depths - 1)
    elif settings.depth_max is not None:
        far = settings.depth_max
    if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
        raise AarmvsError(
            f"view {view.id}: depth range {near:g} to {far:g} is not a positive, increasing range; "
            "fix the cam file or pass --depth-min and --depth-max"
        )
    return near, far


def uses_inverse_depth(near: float, far: float, settings: SweepSettings) -> bool:
    """The explicit choice, else the rule: inverse when ``far / near >= INVERSE_DEPTH_RATIO``."""
    if settings.inverse_depth is not None:
        return bool(settings.inverse_depth)
    return far / near >= INVERSE_DEPTH_RATIO


def sweep_hypotheses(view, settings: SweepSettings) -> np.ndarray:
    """The view's ``(D,)`` float32 hypotheses, ascending, from its near to its far end."""
    import numpy as np  # here: the options import this module, and they load no numpy

    from aarmvs.geometry import hypotheses

    near, far = sweep_range(view, settings)
    if uses_inverse_depth(near, far, settings):
        values = hypotheses.inverse_depth_hypotheses(near, far, settings.num_depths)
    else:
        values = hypotheses.linear_hypotheses_between(near, far, settings.num_depths)
    with np.errstate(over="ignore"):  # a range beyond float32 becomes inf, which the preflight names
        return np.asarray(values, dtype=np.float32)


def covered_share(sweep: tuple[float, float], scene: tuple[float, float]) -> float:
    """The share of the ``scene`` range ``(near, far)`` that the ``sweep`` range overlaps."""
    overlap = min(sweep[1], scene[1]) - max(sweep[0], scene[0])
    return max(overlap, 0.0) / (scene[1] - scene[0])


@dataclass(frozen=True)
class Coverage:
    """The view whose sweep covers the least of its scene depth range."""

    view_id: int
    share: float
    sweep: tuple[float, float]
    scene: tuple[float, float]

    def describe(self) -> str:
        """The warning line printed before the depth stage."""
        return (
            f"warning: the depth hypotheses cover {100 * self.share:.0f}% of the scene's depth range in view "
            f"{self.view_id} ({self.sweep[0]:.4g}-{self.sweep[1]:.4g} of {self.scene[0]:.4g}-{self.scene[1]:.4g} "
            "from the cam files); leave out --interval-scale/--depth-min/--depth-max to sweep all of it"
        )


def worst_coverage(scene, view_ids, settings: SweepSettings) -> Coverage | None:
    """The least-covered view among ``view_ids``; None when every view's sweep covers its whole range."""
    worst = None
    for view_id in view_ids:
        view = scene.views[view_id]
        sweep = sweep_range(view, settings)
        scene_range = scene_depth_range(view, settings.span_intervals)
        share = covered_share(sweep, scene_range)
        if worst is None or share < worst.share:
            worst = Coverage(view_id, share, sweep, scene_range)
    return worst


def coverage_warning(scene, view_ids, settings: SweepSettings) -> str | None:
    """The line to print when some view's sweep covers under 95 % of its scene range, else None."""
    worst = worst_coverage(scene, view_ids, settings)
    return worst.describe() if worst is not None and worst.share < COVERAGE_WARNING else None
