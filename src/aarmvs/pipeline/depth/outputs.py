"""Writing one reference view's files (the same code in-line and in every worker).

Paths come from :class:`aarmvs.io.layout.OutputLayout`; every writer is atomic and the two PFMs are
written last, then the view's fingerprint (:mod:`aarmvs.pipeline.depth.fingerprint`), so a view whose
PFMs and fingerprint exist is whole.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from aarmvs.io.cams import write_cam
from aarmvs.io.images import write_image
from aarmvs.io.layout import OutputLayout
from aarmvs.io.pairs import write_pairs
from aarmvs.io.pfm import write_pfm
from aarmvs.io.previews import confidence_preview, depth_preview
from aarmvs.io.scene import Scene
from aarmvs.pipeline.depth.fingerprint import write_fingerprint
from aarmvs.pipeline.depth.predictor import DepthPredictor
from aarmvs.pipeline.depth.prepare import PreparedView


def write_view_outputs(outputs: OutputLayout, view: PreparedView, depth: np.ndarray, confidence: np.ndarray,
                       depth_values: np.ndarray, colormap: str) -> None:
    """Writes one reference view's files (each writer is atomic), the two PFMs last."""
    view_id = view.view_id
    write_image(outputs.image(view_id), view.colors)
    interval = float(depth_values[1] - depth_values[0])
    write_cam(outputs.cam(view_id), view.camera.extrinsic, view.camera.K, float(depth_values[0]), interval,
              num_depth=len(depth_values), depth_max=float(depth_values[-1]))
    write_image(outputs.depth_png(view_id), depth_preview(depth, float(depth_values[0]), float(depth_values[-1]),
                                                          colormap))
    write_image(outputs.confidence_png(view_id), confidence_preview(confidence))
    write_pfm(outputs.confidence(view_id), confidence.astype(np.float32))
    write_pfm(outputs.depth(view_id), depth.astype(np.float32))


def write_pairs_for(outputs: OutputLayout, scene: Scene) -> None:
    """Copies the scene's pair list beside the depth maps (so the output is a scene of its own)."""
    write_pairs(outputs.pairs, scene.pairs)


@dataclass(frozen=True)
class ViewComputer:
    """Computes one reference view and writes its files."""

    outputs: OutputLayout
    colormap: str
    fingerprints: dict[int, dict] = field(default_factory=dict)
    """Per view, what makes it (:mod:`aarmvs.pipeline.depth.fingerprint`), recorded after its maps."""

    def __call__(self, predictor: DepthPredictor, views: Sequence[PreparedView], depth_values: np.ndarray) -> None:
        depth, confidence = predictor.predict(views, depth_values)
        write_view_outputs(self.outputs, views[0], depth, confidence, depth_values, self.colormap)
        write_fingerprint(self.outputs, views[0].view_id, self.fingerprints[views[0].view_id])
