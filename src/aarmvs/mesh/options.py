"""The settings of ``aarmvs mesh`` (light to import: ``--help`` reads their defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from aarmvs.errors import AarmvsError

MESH_SUFFIXES = (".ply", ".obj")


@dataclass
class MeshOptions:
    """Screened Poisson reconstruction of a fused cloud with normals, then trimming."""

    depth: int = 9
    """Octree depth of the Poisson solve (2^depth cells along the longest side); 9 resolves about 1/512 of
    the scene, more costs memory and time roughly fourfold per step."""
    trim: float = 0.05
    """Share of vertices with the lowest Poisson density removed (0 keeps them all); Poisson closes the
    surface far from the samples, where the density is low."""
    max_spacing: float = 6.0
    """Also remove faces farther than this many median point spacings from every point (0 disables it)."""
    scale: float = 1.1
    """Poisson's bounding-box scale (1.1: the solve's cube is 10% larger than the points)."""
    point_weight: float = 4.0
    """The screening weight (Kazhdan and Hoppe's alpha; 4 is their default)."""
    min_island: float = 0.02
    """Remove connected pieces with fewer faces than this share of the largest piece's (0 keeps every piece)."""
    smooth: int = 0
    """Rounds of Taubin smoothing after trimming (0: none); flattens the noise of flat areas."""
    texture: bool = False
    """Texture the faces from the views' images (an OBJ with its MTL and PNGs) instead of vertex colours only."""

    def validate(self) -> "MeshOptions":
        """These options, checked; raises :class:`AarmvsError` naming the first bad option."""
        if not 4 <= self.depth <= 14:
            raise AarmvsError(f"--depth must be between 4 and 14, got {self.depth}")
        if not (math.isfinite(self.trim) and 0.0 <= self.trim < 1.0):
            raise AarmvsError(f"--trim must be in [0, 1), got {self.trim}")
        if not (math.isfinite(self.max_spacing) and self.max_spacing >= 0):
            raise AarmvsError(f"--max-spacing must be non-negative, got {self.max_spacing}")
        if not (math.isfinite(self.scale) and self.scale >= 1.0):
            raise AarmvsError(f"--scale must be at least 1, got {self.scale}")
        if not (math.isfinite(self.point_weight) and self.point_weight >= 0):
            raise AarmvsError(f"--point-weight must be non-negative, got {self.point_weight}")
        if not (math.isfinite(self.min_island) and 0.0 <= self.min_island <= 1.0):
            raise AarmvsError(f"--min-island must be in [0, 1], got {self.min_island}")
        if not (isinstance(self.smooth, int) and 0 <= self.smooth <= 1000):
            raise AarmvsError(f"--smooth must be a number of rounds from 0 to 1000, got {self.smooth}")
        return self
