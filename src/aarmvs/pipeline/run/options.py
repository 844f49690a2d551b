"""The options of ``aarmvs reconstruct``: the depth and fusion stages' options and the evaluation.

Kept apart from the stages' code (and from torch) so that the command line can build its flags
without loading it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from aarmvs.errors import AarmvsError
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.fusion.options import FusionOptions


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
    depth: DepthOptions = field(default_factory=DepthOptions)
    fusion: FusionOptions = field(default_factory=FusionOptions)
    evaluation: EvaluationOptions = field(default_factory=EvaluationOptions)
    overwrite: bool = False
    show_progress: bool = True

    def validate(self) -> ReconstructOptions:
        """These options, checked (every stage's, so that a bad one fails before the network runs)."""
        self.depth.validate()
        self.fusion.validate()
        self.evaluation.validate()
        return self

    def to_dict(self) -> dict:
        """JSON-ready effective settings."""
        fusion = dataclasses.asdict(self.fusion)
        fusion["levels"] = list(fusion["levels"])
        evaluation = dataclasses.asdict(self.evaluation)
        evaluation["gt"] = str(self.evaluation.gt) if self.evaluation.gt else None
        return {"preset": self.preset, "depth": self.depth.fingerprint(),
                "depth_run": {"ref_views": self.depth.ref_views, "device": self.depth.device,
                              "feature_cache_mb": self.depth.feature_cache_mb, "workers": self.depth.workers},
                "fusion": fusion, "evaluation": evaluation}
