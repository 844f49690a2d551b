"""The options of ``aarmvs import`` (apart from the importers, so that ``--help`` loads none of them)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from aarmvs.errors import AarmvsError

ImportFormat = Literal["auto", "idr", "middlebury", "colmap"]


@dataclass(frozen=True)
class ImportOptions:
    """Options of ``aarmvs import``; ``None`` means "derive from the source"."""

    format: ImportFormat = "auto"
    """Source format; auto detects it."""
    pairs: Path | None = None
    """pair.txt to use instead of computed view selection."""
    depth_min: float | None = None
    """Nearest depth for every view."""
    depth_interval: float | None = None
    """Depth step (with --depth-min)."""
    depth_max: float | None = None
    """Farthest depth (with --depth-min)."""
    num_depth: int | None = None
    """Depth planes to write; written when given (computed ranges: 192)."""
    depth_margin: float | None = None
    """Widening of computed ranges (unset: 0.05 for volumes, 0.2 for sparse points)."""
    num_sources: int = 10
    """Source views per view in computed pairs."""
    images: Path | None = None
    """Image folder, if not where the format expects it."""
    overwrite: bool = False
    """Replace a non-empty output folder (its old contents go only once the new scene is complete)."""

    def validate(self) -> ImportOptions:
        """These options, checked; raises :class:`AarmvsError` for inconsistent options."""
        if self.format not in ("auto", "idr", "middlebury", "colmap"):
            raise AarmvsError(f"unknown import format {self.format!r} (choose auto, idr, middlebury or colmap)")
        for name in ("depth_min", "depth_interval", "depth_max", "depth_margin"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise AarmvsError(f"--{name.replace('_', '-')} must be a finite non-negative number, got {value}")
        for name in ("depth_min", "depth_interval", "depth_max"):
            if getattr(self, name) == 0:
                raise AarmvsError(f"--{name.replace('_', '-')} must be positive")
        if self.depth_margin is not None and self.depth_margin >= 1:
            raise AarmvsError(f"--depth-margin must be below 1, got {self.depth_margin}")
        if self.num_depth is not None and self.num_depth < 2:
            raise AarmvsError(f"--num-depth must be at least 2, got {self.num_depth}")
        if self.num_sources < 1:
            raise AarmvsError(f"--num-sources must be at least 1, got {self.num_sources}")
        given = (self.depth_min is not None, self.depth_interval is not None, self.depth_max is not None)
        if any(given):
            if self.depth_min is None or (self.depth_interval is None) == (self.depth_max is None):
                raise AarmvsError("give --depth-min with exactly one of --depth-interval or --depth-max")
            if self.depth_max is not None and self.depth_max <= self.depth_min:
                raise AarmvsError(f"--depth-max {self.depth_max} must exceed --depth-min {self.depth_min}")
        if self.pairs is not None and not Path(self.pairs).is_file():
            raise AarmvsError(f"{self.pairs}: pair file does not exist")
        return self

    @property
    def has_depth_range(self) -> bool:
        """Whether the user fixed the depth range."""
        return self.depth_min is not None
