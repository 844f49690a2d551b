"""The options of the evaluation: depth-map metrics, the DTU and Tanks and Temples protocols, the
generic cloud comparison and the report.

Kept apart from the metrics (and from numpy and scipy) so that the command line can build its
flags without loading them. Each ``validate()`` returns the options checked and in normal form (a
copy where a value is normalised) and changes nothing.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Literal

from aarmvs.errors import AarmvsError, file_error
from aarmvs.limits import MAX_CURVE_SAMPLES

#: Thresholds (scene units, metres) of the scenes whose ground truth is public (training set).
SCENE_TAU: dict[str, float] = {
    "Barn": 0.01,
    "Caterpillar": 0.005,
    "Church": 0.025,
    "Courthouse": 0.025,
    "Ignatius": 0.003,
    "Meetingroom": 0.01,
    "Truck": 0.005,
}


def is_positive_number(value) -> bool:
    """A finite number above zero (not a bool)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value) and value > 0


@dataclass
class DepthMetricOptions:
    """Settings of the depth-map metrics (thresholds in scene units; relative ones as fractions)."""

    abs_thresholds: tuple[float, ...] = (2.0, 4.0, 8.0)
    """Absolute error thresholds."""
    rel_thresholds: tuple[float, ...] = (0.01, 0.02)
    """Relative error thresholds (fractions of the true depth)."""
    mask_threshold: int = 127
    """A mask pixel is set when its largest channel exceeds this."""

    def validate(self) -> DepthMetricOptions:
        """These options, checked, with the thresholds as tuples of floats."""
        values = {}
        for name in ("abs_thresholds", "rel_thresholds"):
            given = tuple(getattr(self, name))
            if not all(is_positive_number(v) for v in given):
                raise AarmvsError(f"depth option {name} must be positive numbers, got {given!r}")
            values[name] = tuple(float(v) for v in given)
        if not 0 <= int(self.mask_threshold) < 65535:
            raise AarmvsError(f"depth option mask_threshold must be in [0, 65535), got {self.mask_threshold!r}")
        return replace(self, **values)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@dataclass
class DtuOptions:
    """Settings of the DTU protocol (defaults: the official ones; lengths in mm)."""

    thin_distance: float = 0.2
    """Minimum spacing of kept predicted points (reducePts_haa), mm."""
    max_distance: float = 20.0
    """Distances at or above this are discarded (ComputeStat_web's outlier threshold), mm."""
    block_size: float = 60.0
    """MaxDistCP block size (PointCompareMain's MaxDist), mm."""
    seed: int = 0
    """Seed of the random thinning order."""

    def validate(self) -> DtuOptions:
        """These options, checked; raises :class:`AarmvsError` naming the first bad one."""
        for name in ("thin_distance", "max_distance", "block_size"):
            value = getattr(self, name)
            if not is_positive_number(value):
                raise AarmvsError(f"DTU option {name} must be a positive number, got {value!r}")
        if self.block_size < self.max_distance:
            raise AarmvsError(
                f"DTU option block_size ({self.block_size}) must be at least max_distance ({self.max_distance})"
            )
        return self

    def to_dict(self) -> dict:
        return asdict(self)


TANKS_BACKENDS = ("auto", "open3d", "numpy")


@dataclass
class TanksOptions:
    """Settings of the Tanks and Temples evaluation (defaults: the benchmark's)."""

    tau: float = 0.01
    """The scene's distance threshold (SCENE_TAU has the training scenes')."""
    voxel_factor: float = 0.5
    """Both clouds are voxel-downsampled at voxel_factor * tau (0 = none)."""
    curve_stretch: float = 5.0
    """Cumulative curves run up to curve_stretch * tau."""
    curve_steps_per_tau: int = 100
    """Curve resolution: tau / curve_steps_per_tau."""
    backend: str = "auto"
    """Cropping and downsampling: Open3D where installed ("auto", as the toolbox), "open3d" or "numpy"."""

    def validate(self) -> TanksOptions:
        """These options, checked; raises :class:`AarmvsError` naming the first bad one."""
        if not is_positive_number(self.tau):
            raise AarmvsError(f"Tanks option tau must be a positive number, got {self.tau!r}")
        if not (math.isfinite(self.voxel_factor) and self.voxel_factor >= 0):
            raise AarmvsError(f"Tanks option voxel_factor must be >= 0, got {self.voxel_factor!r}")
        if not (math.isfinite(self.curve_stretch) and self.curve_stretch >= 1):
            raise AarmvsError(f"Tanks option curve_stretch must be >= 1, got {self.curve_stretch!r}")
        if not (isinstance(self.curve_steps_per_tau, int) and self.curve_steps_per_tau >= 1):
            raise AarmvsError(
                f"Tanks option curve_steps_per_tau must be a positive integer, got {self.curve_steps_per_tau!r}"
            )
        if self.curve_stretch * self.curve_steps_per_tau > MAX_CURVE_SAMPLES:
            raise AarmvsError(f"Tanks curves of curve_stretch {self.curve_stretch:g} x curve_steps_per_tau "
                              f"{self.curve_steps_per_tau} samples exceed the {MAX_CURVE_SAMPLES} accepted")
        if self.backend not in TANKS_BACKENDS:
            raise AarmvsError(f"Tanks option backend must be one of {', '.join(TANKS_BACKENDS)}, got {self.backend!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class PointCloudOptions:
    """How to compare two clouds. The protocol follows from the files given:
    ``dtu_mask`` + ``dtu_plane`` -> DTU; ``tau`` (or ``tanks_scene``) -> Tanks and Temples; else generic."""

    dtu_mask: Path | None = None
    """DTU ObsMask<scan>_10.mat (DTU protocol)."""
    dtu_plane: Path | None = None
    """DTU Plane<scan>.mat (DTU protocol)."""
    dtu: DtuOptions = field(default_factory=DtuOptions)
    tau: float | None = None
    """Tanks and Temples: the scene's distance threshold (scene units)."""
    tanks_scene: str | None = None
    """Tanks and Temples training scene name (sets tau from SCENE_TAU)."""
    tanks_crop: Path | None = None
    """Tanks and Temples crop volume JSON."""
    tanks_align: Path | None = None
    """4x4 alignment (text) applied to the prediction."""
    tanks: TanksOptions = field(default_factory=TanksOptions)
    threshold: float | None = None
    """Generic: the F-score distance."""
    max_distance: float | None = None
    """Generic: discard distances at or above this."""
    bbox: tuple[float, float, float, float, float, float] | None = None
    """Generic: evaluate only points inside this box (xmin ymin zmin xmax ymax zmax)."""
    thin_distance: float | None = None
    """Generic: thin the prediction to this spacing first (DTU-style)."""
    seed: int = 0
    """Seed of the random thinning order."""
    error_color_max: float | None = None
    """Top of the PLY error colour scale (unset: DTU 10% of the cut-off, Tanks tau, generic the
    threshold or half the plotted range)."""
    area_weighting: Literal["voxel", "none"] = "voxel"
    """Generic, with a threshold: voxel thins both clouds on a grid of voxel_factor x threshold before
    every number (as Tanks and Temples, so that each area of surface counts once); none: the raw clouds."""
    voxel_factor: float = 0.5
    """Generic: the thinning voxel as a fraction of the threshold (Tanks and Temples: tau / 2)."""

    @property
    def protocol(self) -> str:
        if self.dtu_mask is not None or self.dtu_plane is not None:
            return "dtu"
        if self.tau is not None or self.tanks_scene or self.tanks_crop or self.tanks_align:
            return "tanks"
        return "generic"

    def validate(self) -> PointCloudOptions:
        """These options, checked and completed: paths as Paths, ``tau`` from the scene name, the
        Tanks options at that ``tau``. The DTU and Tanks options are checked by their protocols."""
        if (self.dtu_mask is None) != (self.dtu_plane is None):
            raise AarmvsError("the DTU protocol needs both the observation mask (ObsMask .mat) and the plane (.mat)")
        tanks_given = (self.tau, self.tanks_scene, self.tanks_crop, self.tanks_align)
        if self.protocol == "dtu" and any(x is not None for x in tanks_given):
            raise AarmvsError(
                "give either DTU options (mask, plane) or Tanks and Temples options (tau, crop, alignment), not both"
            )
        tau = self.tau
        if self.tanks_scene is not None:
            if self.tanks_scene not in SCENE_TAU:
                known = ", ".join(SCENE_TAU)
                raise AarmvsError(f"unknown Tanks and Temples scene {self.tanks_scene!r}; known: {known}")
            tau = SCENE_TAU[self.tanks_scene] if tau is None else tau
        if self.protocol == "tanks" and tau is None:
            raise AarmvsError("the Tanks and Temples protocol needs tau (the scene's threshold) or a scene name")
        paths = {}
        for name in ("dtu_mask", "dtu_plane", "tanks_crop", "tanks_align"):
            value = getattr(self, name)
            if value is not None:
                paths[name] = Path(value)
                if not paths[name].is_file():
                    raise file_error(value, "file not found")
        for name, value in (("tau", tau), *((n, getattr(self, n)) for n in
                                            ("threshold", "max_distance", "thin_distance", "error_color_max",
                                             "voxel_factor"))):
            if value is not None and not is_positive_number(value):
                raise AarmvsError(f"point-cloud option {name} must be positive, got {value!r}")
        if self.area_weighting not in ("voxel", "none"):
            raise AarmvsError(f"area weighting must be 'voxel' or 'none', got {self.area_weighting!r}")
        box = self.bbox
        if box is not None:
            box = tuple(float(v) for v in box)
            if len(box) != 6 or not all(low <= high for low, high in zip(box[:3], box[3:])):
                raise AarmvsError(f"bbox must be xmin ymin zmin xmax ymax zmax with min <= max, got {self.bbox!r}")
        tanks = self.tanks if tau is None else replace(self.tanks, tau=float(tau))
        return replace(self, tau=tau, bbox=box, tanks=tanks, **paths)


@dataclass
class ReportOptions:
    """What to write beside the numbers."""

    plots: bool = True
    """Write PNG figures."""
    error_ply: bool = True
    """Write error-coloured PLYs."""
    max_view_plots: int = 6
    """Per-view depth figures (the first views, in order)."""

    def validate(self) -> ReportOptions:
        """These options, checked."""
        if not (isinstance(self.max_view_plots, int) and self.max_view_plots >= 0):
            raise AarmvsError(f"max_view_plots must be a non-negative integer, got {self.max_view_plots!r}")
        return self
