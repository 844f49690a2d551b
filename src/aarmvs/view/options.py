"""The settings of ``aarmvs view`` (light to import: ``--help`` reads their defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from aarmvs.errors import AarmvsError


@dataclass
class ViewOptions:
    """Settings of ``aarmvs view``."""

    host: str = "127.0.0.1"
    """Address to bind; 127.0.0.1 keeps the viewer on this machine (0.0.0.0 shares it on the network)."""
    port: int = 8080
    """Port to listen on (the next free one is taken when it is in use)."""
    max_points: int = 2_000_000
    """Points shown at first (a uniform random subset; the panel's slider shows more or fewer)."""
    point_size: float = 0.002
    """Initial point size as a share of the scene's extent."""
    texture_size: int = 256
    """Longest side of the frustum textures and map previews, in pixels."""
    frustum_share: float = 0.03
    """Frustum depth as a share of the scene's extent (at most half the spacing of neighbouring cameras, so
    that frustums do not overlap)."""
    first_points: int = 100_000
    """Points a page gets at once (a uniform subset, drawn larger); the rest follow in chunks, so that a large
    cloud shows within seconds also in a software-rendered (SwiftShader) browser."""
    refine_points: int = 200_000
    """Points each later chunk adds to a page, one chunk a second, up to the shown count."""

    def validate(self) -> "ViewOptions":
        """These options, checked; raises :class:`AarmvsError` naming the first bad option."""
        if not 0 < self.port < 65536:
            raise AarmvsError(f"--port must be between 1 and 65535, got {self.port}")
        if self.max_points < 1:
            raise AarmvsError(f"--max-points must be at least 1, got {self.max_points}")
        if not (math.isfinite(self.point_size) and self.point_size > 0):
            raise AarmvsError(f"--point-size must be positive, got {self.point_size}")
        if self.texture_size < 16:
            raise AarmvsError(f"--texture-size must be at least 16, got {self.texture_size}")
        if not (math.isfinite(self.frustum_share) and self.frustum_share > 0):
            raise AarmvsError(f"--frustum-share must be positive, got {self.frustum_share}")
        if self.first_points < 1:
            raise AarmvsError(f"--first-points must be at least 1, got {self.first_points}")
        if self.refine_points < 1:
            raise AarmvsError(f"--refine-points must be at least 1, got {self.refine_points}")
        return self
