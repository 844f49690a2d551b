"""One generated scene reconstructed with ``--preset fast``, shared by the tests of what reads an output folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support import SHARED

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
#: Small enough for this machine (about 30 CPU s on a Zen 1 core), large enough for a mesh of thousands of faces.
#: D=32 instead of the preset's 64: no user of it measures depth quality (measured: 86,968 points, precision
#: 89.6%, recall 89.3% against 82,024, 95.9% and 88.4% at D=64; 30 instead of 48 CPU s).
VIEWS, SIZE, DEPTHS = 5, "160x128", 32


@dataclass(frozen=True)
class FastReconstruction:
    scene: Path
    output: Path


def reconstruct_fast_scene(root: Path) -> FastReconstruction:
    """``aarmvs synth`` then ``aarmvs reconstruct --preset fast --workers 1 --num-depths 32`` (with its evaluation)
    under ``root``."""
    from aarmvs.cli import main

    if not WEIGHTS.exists():
        pytest.skip("needs the released DTU weights (../shared/weights/model_dtu_v2.ckpt)")
    scene, output = root / "scene", root / "out"
    assert main(["synth", str(scene), "--views", str(VIEWS), "--size", SIZE]) == 0
    # One depth worker, in this process: every view set of 5 views holds all 5 images, so two workers would
    # each extract the features of all of them (measured: 60 instead of 67 CPU s); no user of it tests workers.
    assert main(["reconstruct", str(scene), "-o", str(output), "--preset", "fast", "--weights", str(WEIGHTS),
                 "--device", "cpu", "--quiet", "--workers", "1", "--num-depths", str(DEPTHS)]) == 0
    return FastReconstruction(scene, output)
