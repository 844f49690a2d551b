"""``reconstruct`` on generated scenes: outputs, resuming, evaluation, mask coverage, photos through SfM."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aarmvs.geometry.camera import Camera
from aarmvs.pipeline.presets import preset_depth_options, preset_fusion_options, with_overrides
from aarmvs.pipeline.reconstruct import ReconstructOptions, mask_coverage, reconstruct

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory) -> Path:
    from aarmvs.synthetic.scene import generate_scene

    return generate_scene(tmp_path_factory.mktemp("rec") / "scene", views=4, size=(128, 96), seed=1)


def tiny_options(**depth_changes) -> ReconstructOptions:
    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    depth = with_overrides(preset_depth_options("fast"), dict(weights=str(WEIGHTS), max_size=(64, 48), num_views=3,
                                                              num_depths=16, interval_scale=12.0, device="cpu"))
    depth = with_overrides(depth, depth_changes)
    fusion = with_overrides(preset_fusion_options("fast"), dict(confidence_threshold=0.05))
    return ReconstructOptions(preset="fast", depth=depth, fusion=fusion, show_progress=False)


@pytest.mark.slow
@pytest.mark.weights
def test_outputs_resume_and_evaluation(small_scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary = reconstruct(small_scene, out, tiny_options())
    assert summary.views == 4 and summary.computed == 4 and summary.points > 0
    for name in ("fused.ply", "settings.json", "summary.json", "evaluation.json", "pair.txt"):
        assert (out / name).is_file(), name
    assert len(list((out / "masks").glob("*.png"))) == 4 and len(list((out / "depth_png").glob("*.png"))) == 4
    settings = json.loads((out / "settings.json").read_text())
    assert settings["preset"] == "fast" and settings["depth"]["num_depths"] == 16
    assert settings["fusion"]["confidence_threshold"] == 0.05
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert 0.0 <= evaluation["point_cloud"]["precision"] <= 1.0 and "scene" in evaluation["depth_maps"]

    stamp = (out / "depth" / "00000002.pfm").stat().st_mtime_ns
    again = reconstruct(small_scene, out, tiny_options())
    assert again.computed == 0 and again.resumed == 4 and again.points == summary.points
    assert (out / "depth" / "00000002.pfm").stat().st_mtime_ns == stamp

    forced = tiny_options()
    forced.overwrite = True
    assert reconstruct(small_scene, out, forced).computed == 4
    changed = reconstruct(small_scene, out, tiny_options(num_depths=12))
    assert changed.computed == 4
    assert json.loads((out / "settings.json").read_text())["depth"]["num_depths"] == 12


def test_mask_coverage_counts_projected_pixels() -> None:
    camera = Camera(np.array([[10.0, 0, 3.5], [0, 10.0, 2.5], [0, 0, 1]]), np.eye(3), np.zeros(3), 8, 6)
    depth = np.full((6, 8), 2.0)
    points = camera.backproject(depth)  # one point per pixel centre
    mask = np.zeros((6, 8), bool)
    mask[:, :4] = True
    assert mask_coverage(points.reshape(-1, 3), {0: camera}, {0: mask}) == {0: 1.0}
    left_half = points[:, :2].reshape(-1, 3)
    assert mask_coverage(left_half, {0: camera}, {0: mask})[0] == pytest.approx(0.5)
    behind = -points.reshape(-1, 3)  # behind the camera: never counted
    assert mask_coverage(behind, {0: camera}, {0: mask})[0] == 0.0


def _similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares scale, rotation, translation mapping source points onto target (Umeyama)."""
    mu_s, mu_t = source.mean(0), target.mean(0)
    a, b = source - mu_s, target - mu_t
    u, sigma, vt = np.linalg.svd(b.T @ a / len(source))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ d @ vt
    scale = np.trace(np.diag(sigma) @ d) / a.var(0).sum()
    return scale, rotation, mu_t - scale * rotation @ mu_s


@pytest.mark.slow
def test_photos_sfm_recovers_poses_up_to_similarity(tmp_path: Path) -> None:
    pytest.importorskip("pycolmap")
    import shutil

    from aarmvs.io.cams import read_cam
    from aarmvs.pipeline.photos import PhotoOptions, run_sfm
    from aarmvs.synthetic.scene import generate_scene

    scene = generate_scene(tmp_path / "scene", views=7, size=(480, 384), seed=0)
    photos = tmp_path / "photos"
    photos.mkdir()
    for image in sorted((scene / "images").iterdir()):
        shutil.copy(image, photos / image.name)
    sparse = run_sfm(photos, tmp_path / "work", PhotoOptions(max_image_size=480, max_features=4096))

    import pycolmap

    model = pycolmap.Reconstruction(str(sparse))
    estimated, truth = [], []
    for image in model.images.values():
        view_id = int(Path(image.name).stem)
        cam = read_cam(scene / "cams" / f"{view_id:08d}_cam.txt")
        truth.append(-cam.extrinsic[:3, :3].T @ cam.extrinsic[:3, 3])
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        estimated.append(pose.inverse().translation)
    assert len(estimated) >= 6, f"only {len(estimated)} of 7 photos registered"
    estimated, truth = np.array(estimated), np.array(truth)
    scale, rotation, translation = _similarity(estimated, truth)
    aligned = scale * estimated @ rotation.T + translation
    spread = np.linalg.norm(truth - truth.mean(0), axis=1).mean()
    assert np.linalg.norm(aligned - truth, axis=1).max() < 0.01 * spread
