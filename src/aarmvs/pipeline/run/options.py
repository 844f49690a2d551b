"""The options of ``aarmvs reconstruct``: the depth and fusion stages' options and the evaluation.

Kept apart from the stages' code (and from torch) so that the command line can build its flags
without loading it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from aarmvs.errors import AarmvsError, file_error
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.fusion.options import FusionOptions
from aarmvs.sfm.options import SfmOptions


#: ``--roi`` values that are not files.
ROI_CHOICES = ("auto", "none")


def check_roi_choice(choice: str | Path | None) -> None:
    """Fails on a ``--roi`` that is neither a choice nor an existing file (before any work)."""
    if choice is None or str(choice) in ROI_CHOICES:
        return
    if not Path(choice).is_file():
        raise file_error(Path(choice), "--roi: no such file (give auto, none, a roi.json or a PLY of points)")


@dataclass
class EvaluationOptions:
    """How a reconstruction is compared with ground truth."""

    gt: Path | None = None
    """Ground truth: a folder with depth/, mask/, points.ply (as a synthetic scene's gt/) or a PLY of
    points; unset: SCENE/gt if present."""
    distance_fraction: float = 0.01
    """Precision/recall distance as a fraction of the median ground-truth depth."""
    distance: float | None = None
    """An absolute precision/recall distance (scene units) instead of the fraction."""
    plots: bool = True
    """Also write the report's plots and error-coloured PLYs (not only the numbers)."""

    def validate(self) -> EvaluationOptions:
        """These options, checked; raises :class:`AarmvsError` naming the first bad one."""
        if not (math.isfinite(self.distance_fraction) and self.distance_fraction > 0):
            raise AarmvsError(f"--eval-fraction must be positive, got {self.distance_fraction}")
        if self.distance is not None and not (math.isfinite(self.distance) and self.distance > 0):
            raise AarmvsError(f"--eval-distance must be positive, got {self.distance}")
        if self.gt is not None and not Path(self.gt).exists():
            raise AarmvsError(f"{self.gt}: ground truth not found (give a gt/ folder or a PLY of points)")
        return self


@dataclass
class ReconstructOptions:
    """All settings of one reconstruction (saved as ``settings.json``)."""

    preset: str = "dtu"
    """The preset depth and fusion came from; ``auto`` picks one when the scene is known
    (``aarmvs.pipeline.run.presets``) and applies ``given`` on top of it."""
    depth: DepthOptions = field(default_factory=DepthOptions)
    fusion: FusionOptions = field(default_factory=FusionOptions)
    evaluation: EvaluationOptions = field(default_factory=EvaluationOptions)
    given: dict = field(default_factory=dict)
    """The settings the user gave, ``{"depth": {...}, "fusion": {...}}`` (what ``auto`` keeps)."""
    masks: Path | None = None
    """One mask per view, named like the image (``aarmvs.io.masks.find_mask``; nonzero = keep), applied to
    the depth maps before fusion and, for photos, to SfM features; unset: the scene's masks/ folder."""
    sfm: SfmOptions = field(default_factory=SfmOptions)
    """Structure from motion, for a folder of photos."""
    roi: str = "auto"
    """Region of interest: fusion keeps the points inside this box. auto: the scene's roi.json, else the box
    of its SfM points seen by 3 or more photos (a calibrated scene without either: none); none; or a roi.json
    (as OUT/roi.json) or a PLY of points (aarmvs.pipeline.fusion.roi)"""
    overwrite: bool = False
    show_progress: bool = True
    verbose: bool = False
    """Also COLMAP's own log."""

    def validate(self) -> ReconstructOptions:
        """These options, checked (every stage's, so that a bad one fails before the network runs)."""
        self.depth.validate()
        self.fusion.validate()
        self.evaluation.validate()
        self.sfm.validate()
        check_roi_choice(self.roi)
        if self.masks is not None and not Path(self.masks).is_dir():
            raise AarmvsError(f"{self.masks}: mask folder does not exist")
        return self

    def to_dict(self) -> dict:
        """JSON-ready effective settings."""
        fusion = dataclasses.asdict(self.fusion)
        fusion["levels"] = list(fusion["levels"])
        evaluation = dataclasses.asdict(self.evaluation)
        evaluation["gt"] = str(self.evaluation.gt) if self.evaluation.gt else None
        return {"preset": self.preset, "given": self.given, "depth": self.depth.fingerprint(),
                "masks": str(self.masks) if self.masks else None, "sfm": self.sfm.to_dict(),
                "depth_run": {"ref_views": self.depth.ref_views, "device": self.depth.device,
                              "feature_cache_mb": self.depth.feature_cache_mb, "workers": self.depth.workers},
                "fusion": fusion, "roi": str(self.roi), "evaluation": evaluation}
