"""The options of a synthetic scene (apart from the renderer, so that ``aarmvs synth --help`` loads
nothing heavy)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from aarmvs.errors import AarmvsError

#: Views per row of the camera arc; more views add rows at higher elevation.
MAX_VIEWS_PER_ROW = 8
#: Most views: five rows of the camera rig (the fifth at ~80 degrees elevation).
MAX_VIEWS = 5 * MAX_VIEWS_PER_ROW


@dataclass(frozen=True)
class RigOptions:
    """Camera arc: distance to the target, azimuth spacing, first-row elevation, focal in image widths."""

    distance: float = 600.0
    azimuth_step_deg: float = 12.0
    elevation_deg: float = 33.0
    row_step_deg: float = 12.0
    focal_widths: float = 1.4
    jitter_deg: float = 1.0


@dataclass(frozen=True)
class SynthOptions:
    """Options of ``generate_scene`` (all lengths in mm)."""

    views: int = 7
    """Number of views (cameras on arcs, ~12 degrees apart)."""
    size: tuple[int, int] = (640, 512)
    """Image size WIDTHxHEIGHT."""
    seed: int = 0
    """Random seed (layout, textures, cameras)."""
    supersample: int = 2
    """Colour samples per pixel along each axis."""
    num_depth: int = 192
    """Depth planes written in the cam files."""
    max_sources: int = 10
    """Source views per view in pair.txt."""
    point_voxel: float = 0.5
    """Ground-truth point deduplication voxel, in median pixel footprints."""
    point_min_views: int = 2
    """Ground-truth points are those seen by at least this many views."""
    rig: RigOptions = dataclasses.field(default_factory=RigOptions)

    def validate(self) -> SynthOptions:
        """These options, checked; raises :class:`AarmvsError` for an unusable option."""
        width, height = self.size
        checks = [
            (2 <= self.views <= MAX_VIEWS, f"--views must be 2 to {MAX_VIEWS}, got {self.views}"),
            (width >= 16 and height >= 16, f"--size must be at least 16x16, got {width}x{height}"),
            (width * height <= 4096 * 4096, f"--size {width}x{height} is too large (at most 16 Mpixel)"),
            (1 <= self.supersample <= 4, f"supersample must be 1 to 4, got {self.supersample}"),
            (self.num_depth >= 2, f"num_depth must be at least 2, got {self.num_depth}"),
            (self.max_sources >= 1, f"max_sources must be at least 1, got {self.max_sources}"),
            (self.point_voxel > 0, f"point_voxel must be positive, got {self.point_voxel}"),
            (1 <= self.point_min_views <= self.views,
             f"point_min_views must be 1 to the number of views, got {self.point_min_views}"),
            (self.rig.distance > 300, f"camera distance must exceed 300 mm, got {self.rig.distance}"),
        ]
        rows = -(-self.views // MAX_VIEWS_PER_ROW)
        top = self.rig.elevation_deg + (rows - 1) * self.rig.row_step_deg + 2.0 + self.rig.jitter_deg
        checks.append((0 < self.rig.elevation_deg and top < 89.0, f"camera rows reach {top:.0f} degrees elevation (< 89)"))
        for ok, message in checks:
            if not ok:
                raise AarmvsError(message)
        return self
