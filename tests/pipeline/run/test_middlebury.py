"""Middlebury templeSparseRing: imported from its *_par.txt and reconstructed end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tests.support import SHARED

TEMPLE = SHARED / "data" / "middlebury_templeSR"
WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
# The tight bounding box of the temple model, from the dataset's README.
BOX_MIN = np.array([-0.073568, 0.021728, -0.012445])
BOX_MAX = np.array([0.028855, 0.181892, 0.062736])


@pytest.mark.slow
def test_temple_imports_and_reconstructs_inside_its_bounding_box(tmp_path: Path) -> None:
    if not TEMPLE.is_dir() or not WEIGHTS.is_file():
        pytest.skip("needs ../shared/data/middlebury_templeSR and ../shared/weights/model_dtu_v2.ckpt")
    from aarmvs.io.importers.convert import import_scene
    from aarmvs.io.ply import read_ply
    from aarmvs.pipeline.run.presets import preset_depth_options, preset_fusion_options, with_overrides
    from aarmvs.pipeline.run.reconstruct import ReconstructOptions, reconstruct

    scene = import_scene(TEMPLE, tmp_path / "scene")
    assert len(scene.views) == 16
    # Three reference views: the imported cameras are the subject, and three views' fused points test them
    # as four did (measured: 3378 points, 93.5 % in the box; four views: 3977, 92.1 %; 19 CPU s instead of 31).
    depth = with_overrides(preset_depth_options("fast"), dict(
        weights=str(WEIGHTS), max_size=(160, 120), ref_views=[0, 1, 2], num_views=3, device="cpu"))
    options = ReconstructOptions(preset="fast", depth=depth, fusion=preset_fusion_options("fast"), show_progress=False)
    summary = reconstruct(tmp_path / "scene", tmp_path / "out", options)

    points = read_ply(summary.ply).points
    assert summary.points == len(points) > 500
    margin = 0.1 * (BOX_MAX - BOX_MIN)
    inside = np.all((points >= BOX_MIN - margin) & (points <= BOX_MAX + margin), axis=1)
    assert inside.mean() > 0.9, f"only {inside.mean():.1%} of the fused points lie in the temple's box"
