"""The settings of ``aarmvs export`` (light to import: ``--help`` reads their defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from aarmvs.errors import AarmvsError


@dataclass
class ColmapExportOptions:
    """Settings of the COLMAP export (:mod:`aarmvs.export.colmap`)."""

    filtered: bool = True
    """Zero the depth-map pixels that filtering rejected (OUT/masks); --no-filtered exports them all."""
    visibility_tolerance: float = 0.01
    """Relative depth difference within which an image sees a point."""
    sparse_points: int = 20_000
    """Fused points (a uniform random subset) stored as the sparse model's points3D."""

    def validate(self) -> "ColmapExportOptions":
        """These options, checked; raises :class:`AarmvsError` naming the first bad option."""
        if not (math.isfinite(self.visibility_tolerance) and 0 < self.visibility_tolerance < 1):
            raise AarmvsError(f"--visibility-tolerance must be in (0, 1), got {self.visibility_tolerance}")
        if self.sparse_points < 0:
            raise AarmvsError(f"--sparse-points must be non-negative, got {self.sparse_points}")
        return self
