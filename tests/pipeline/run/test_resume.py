"""A rerun resumes a view only when what made it is unchanged (:mod:`aarmvs.pipeline.depth.fingerprint`):
edited cameras, another scene, other weights at the same path and damaged maps are all recomputed, the
summary says why, and a rerun on some views never deletes the others' results. Real runs of the CLI on a
generated 3-view scene, in this process."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.cli.bad_inputs import snapshot
from tests.support import SHARED, run_aarmvs_here

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
TINY = ["--max-size", "64x48", "--num-views", "3", "--num-depths", "8", "--interval-scale", "28", "--device", "cpu",
        "--quiet", "--workers", "1", "--no-eval-plots"]  # the evaluation's plots are not what these tests check

#: One worker runs this module, so that the finished reconstruction its tests copy (``base``) is made once.
pytestmark = [pytest.mark.weights, pytest.mark.usefixtures("single_thread"), pytest.mark.xdist_group("resume"),
              pytest.mark.skipif(not WEIGHTS.exists(), reason="needs ../shared/weights")]


def run(*args: str) -> tuple[int, str, str]:
    """``aarmvs ARGS`` in this process: exit code, stdout, stderr."""
    result = run_aarmvs_here(*args)
    return result.returncode, result.stdout, result.stderr


def reconstruct(scene: Path, output: Path, *extra: str, weights: Path = WEIGHTS) -> str:
    """A reconstruction that must succeed; returns its ``views:`` line."""
    code, out, err = run("reconstruct", str(scene), "-o", str(output), *TINY, "--weights", str(weights), *extra)
    assert code == 0, err[-3000:]
    return next(line for line in out.splitlines() if line.startswith("views:"))


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> tuple[Path, Path]:
    from aarmvs.synthetic.scene import generate_scene

    root = tmp_path_factory.mktemp("resume")
    scene = generate_scene(root / "scene", views=3, size=(64, 48), seed=5)
    reconstruct(scene, root / "finished")
    return scene, root / "finished"


@pytest.fixture
def copies(base, tmp_path: Path) -> tuple[Path, Path]:
    scene, output = tmp_path / "scene", tmp_path / "out"
    shutil.copytree(base[0], scene)
    shutil.copytree(base[1], output)
    return scene, output


def test_an_unchanged_rerun_resumes_every_view(copies) -> None:
    scene, output = copies
    depth = snapshot(output / "depth")
    assert reconstruct(scene, output) == "views: 3 (0 computed, 3 resumed)"
    assert snapshot(output / "depth") == depth


def test_edited_cameras_are_recomputed(copies) -> None:
    scene, output = copies
    cam = scene / "cams" / "00000002_cam.txt"
    lines = cam.read_text().splitlines()
    depth_min, *rest = lines[-1].split()
    lines[-1] = " ".join([str(float(depth_min) + 1.0), *rest])  # view 2 is a source of every view
    cam.write_text("\n".join(lines) + "\n")
    assert reconstruct(scene, output) == "views: 3 (3 computed, 0 resumed); recomputed because cameras changed: 3"
    assert float((output / "cams" / "00000002_cam.txt").read_text().splitlines()[-1].split()[0]) == \
        pytest.approx(float(depth_min) + 1.0)


def test_another_scene_into_the_same_output_is_recomputed(copies, tmp_path: Path) -> None:
    from aarmvs.synthetic.scene import generate_scene

    _, output = copies
    other = generate_scene(tmp_path / "other", views=3, size=(64, 48), seed=9)
    old = (output / "depth" / "00000000.pfm").read_bytes()
    assert reconstruct(other, output) == "views: 3 (3 computed, 0 resumed); recomputed because images changed: 3"
    assert (output / "depth" / "00000000.pfm").read_bytes() != old
    summary = json.loads((output / "summary.json").read_text())
    assert summary["recomputed"] == {"images changed": 3}


def test_other_weights_at_the_same_path_are_recomputed(copies, tmp_path: Path) -> None:
    import torch

    scene, output = copies
    weights = tmp_path / "best.ckpt"
    shutil.copy(WEIGHTS, weights)
    reconstruct(scene, output, weights=weights)  # another path: other settings, set aside in previous/
    state = torch.load(weights, map_location="cpu", weights_only=True)
    for value in state["model"].values():
        if value.is_floating_point():
            value.mul_(1.01)  # "after more training"
    torch.save(state, weights)
    assert reconstruct(scene, output, weights=weights) == \
        "views: 3 (3 computed, 0 resumed); recomputed because weights changed: 3"


def test_damaged_finished_maps_are_recomputed(copies) -> None:
    from aarmvs.io.pfm import read_pfm, write_pfm

    scene, output = copies
    depth = output / "depth"
    write_pfm(depth / "00000001.pfm", np.full_like(read_pfm(depth / "00000001.pfm"), np.nan))
    data = (depth / "00000000.pfm").read_bytes()
    (depth / "00000000.pfm").write_bytes(data.replace(b"\n-1", b"\n1", 1))  # little-endian bytes, read as big
    data = (output / "confidence" / "00000002.pfm").read_bytes()
    (output / "confidence" / "00000002.pfm").write_bytes(data[: len(data) // 2])
    line = reconstruct(scene, output)
    assert line.startswith("views: 3 (3 computed, 0 resumed); recomputed because ")
    assert "map holds NaN or infinite values: " in line and "unreadable map (truncated PFM data" in line
    for view_id in range(3):
        values = read_pfm(depth / f"{view_id:08d}.pfm")
        assert np.isfinite(values).all() and (values > 0).all()


def test_a_rerun_on_some_views_keeps_the_other_views_results(copies) -> None:
    scene, output = copies
    before = snapshot(output)
    assert reconstruct(scene, output, "--ref-views", "0,1", "--num-depths", "16") == "views: 2 (2 computed, 0 resumed)"
    kept = list((output / "previous").iterdir())
    assert len(kept) == 1
    after = snapshot(kept[0])
    for name in ("depth/00000002.pfm", "confidence/00000002.pfm", "fused.ply", "fingerprints/00000002.json"):
        assert after[name] == before[name], name  # view 2 and the old cloud, moved aside intact
    # All views with the new settings: view 2 is computed, and only then the old results go.
    assert reconstruct(scene, output, "--num-depths", "16") == "views: 3 (1 computed, 2 resumed)"
    assert not (output / "previous").exists()
