"""The options of filtering and fusion (see :mod:`.filtering` for the tests they set).

Kept apart from the tensor code (and from torch) so that the command line can build its flags
without loading it.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

from aarmvs.errors import AarmvsError
from aarmvs.geometry.conventions import DEFAULT_MAX_TILT_DEGREES

AverageLevel = Literal["strictest", "loosest"]
LevelOne = Literal["unopposed", "always"]
ThresholdRule = Literal["resolution", "measured"]
#: The authors' consistency levels (AA-RMVSNet's released fusion, after D2HC-RMVSNet): two sources or more.
AUTHORS_LEVELS: tuple[int, ...] = tuple(range(2, 11))
#: Ours: level 1 as well, where no source sees past the point (``level_one``), and level 0 for a
#: confident pixel that no source contradicts (``level_zero_confidence``).
DEFAULT_LEVELS: tuple[int, ...] = tuple(range(0, 11))


@dataclass
class FilterOptions:
    """Options of the photometric and dynamic geometric tests (defaults: the paper / D2HC, plus levels 1
    and 0 where no source opposes them; ``levels=AUTHORS_LEVELS`` is the authors' rule)."""

    confidence_threshold: float = 0.3
    """Keep pixels whose confidence is >= this (paper: 0.3; authors' DTU script: 0.35)."""
    levels: tuple[int, ...] = DEFAULT_LEVELS
    """Consistency levels i: at level i, i sources must agree within i*pixel_factor px, i*depth_factor
    (the authors': 2 3 4 5 6 7 8 9 10; level 1 as ``level_one`` and ``level_one_factor`` say; level 0,
    no agreeing source, as ``level_zero_confidence`` says)."""
    pixel_factor: float | None = None
    """Reprojection-error threshold per level, in pixels; unset: the paper's 1/4 px, scaled with the depth
    resolution of the hypotheses when it is known (:mod:`aarmvs.pipeline.fusion.filtering`)."""
    depth_factor: float | None = None
    """Relative-depth-difference threshold per level; unset: the paper's 1/1300, scaled with the depth
    resolution of the hypotheses when it is known."""
    max_sources: int = 10
    """Use the first this-many pair.txt sources (that have depth maps) of each reference view."""
    average_level: AverageLevel = "loosest"
    """Average the depths of the sources agreeing at the loosest or the strictest passing level."""
    level_one: LevelOne = "unopposed"
    """When ``levels`` holds 1: one agreeing source passes only where no source sees a surface beyond the
    point (``unopposed``), or wherever it agrees (``always``)."""

    level_one_factor: float = 1.0
    """Level 1's tolerance in multiples of the factors: its one source agrees within this many times
    pixel_factor and depth_factor (1: the tightest level's; 3 wins recall on generated scenes but keeps
    more off-object surface on DTU, docs/pipeline.md)."""
    level_zero_confidence: float = 0.5
    """When ``levels`` holds 0: a pixel no other level keeps passes with no agreeing source when its
    confidence is at least this and no source opposes it (surface the other views see wrongly or not
    at all); without a confidence map level 0 never passes."""
    level_zero_contrast: float = 1.0
    """Level 0 also needs texture in the reference image: the standard deviation of its grey levels
    (0-255) over the 5x5 pixels around the pixel at least this (0: no texture test). Where the image
    is uniform (a black backdrop, a saturated highlight) no source can confirm a depth and the
    network's is a guess; without the image level 0 never passes unless this is 0."""

    thresholds: ThresholdRule = "resolution"
    """Unset factors follow the hypotheses' resolution (``resolution``), or that scaled to the error
    measured between each view and its sources (``measured``; filtering.measured_thresholds)."""
    error_multiple: float = 4.0
    """``measured``: the factors are this many times the measured median error."""

    def __post_init__(self) -> None:
        if not isinstance(self.levels, str):
            try:
                self.levels = tuple(self.levels)
            except TypeError:
                pass  # validate() reports it

    def validate(self) -> FilterOptions:
        """These options, checked; raises :class:`AarmvsError` naming the first bad option."""
        if not (isinstance(self.confidence_threshold, numbers.Real) and 0.0 <= self.confidence_threshold <= 1.0):
            raise AarmvsError(f"--confidence (threshold) must be in [0, 1], got {self.confidence_threshold!r}")
        levels = self.levels
        if (
            not isinstance(levels, tuple)
            or not levels
            or not all(isinstance(i, numbers.Integral) and not isinstance(i, bool) and i >= 0 for i in levels)
            or max(levels) < 1
        ):
            raise AarmvsError(f"consistency levels must be a list of integers >= 0 with one >= 1, got {levels!r}")
        if list(levels) != sorted(set(levels)):
            raise AarmvsError(f"consistency levels must be strictly increasing, got {list(levels)}")
        for name in ("pixel_factor", "depth_factor"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise AarmvsError(f"{name.replace('_', ' ')} must be a positive number, got {value!r}")
        if self.depth_factor is not None and max(levels) * self.depth_factor >= 1.0:
            raise AarmvsError(
                f"depth factor {self.depth_factor:g} x largest level {max(levels)} must stay below 1 "
                "(a relative depth difference of 100%)"
            )
        if not (isinstance(self.max_sources, int) and self.max_sources >= 1):
            raise AarmvsError(f"max sources must be an integer >= 1, got {self.max_sources!r}")
        if self.average_level not in ("strictest", "loosest"):
            raise AarmvsError(f"average level must be 'strictest' or 'loosest', got {self.average_level!r}")
        if self.thresholds not in ("resolution", "measured"):
            raise AarmvsError(f"thresholds must be 'resolution' or 'measured', got {self.thresholds!r}")
        if not (isinstance(self.error_multiple, numbers.Real) and math.isfinite(self.error_multiple)
                and self.error_multiple > 0):
            raise AarmvsError(f"error multiple must be a positive number, got {self.error_multiple!r}")
        for name in ("level_one_factor", "level_zero_confidence"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise AarmvsError(f"{name.replace('_', ' ')} must be a positive number, got {value!r}")
        if not (isinstance(self.level_zero_contrast, numbers.Real) and 0 <= self.level_zero_contrast <= 127.5):
            raise AarmvsError(f"level zero contrast must be a grey-level deviation in [0, 127.5] (the most 0-255 "
                              f"values can deviate), got {self.level_zero_contrast!r}")
        if self.level_zero_confidence > 1:
            raise AarmvsError(f"level zero confidence must be in (0, 1], got {self.level_zero_confidence!r}")
        if self.level_one not in ("unopposed", "always"):
            raise AarmvsError(f"level one must be 'unopposed' or 'always', got {self.level_one!r}")
        return self


@dataclass
class FusionOptions(FilterOptions):
    """The filter options plus those of point generation."""

    normal_max_tilt: float = DEFAULT_MAX_TILT_DEGREES
    """Degrees: neighbour depth steps steeper than a surface this far from facing the camera are
    discontinuities, not used for normals."""

    def validate(self) -> FusionOptions:
        """These options, checked; raises :class:`AarmvsError` naming the first bad option."""
        super().validate()
        tilt = self.normal_max_tilt
        if not (isinstance(tilt, numbers.Real) and 0 < tilt < 90):
            raise AarmvsError(f"normal max tilt must be between 0 and 90 degrees, got {tilt!r}")
        return self
