"""``reconstruct`` on generated scenes: outputs, resuming, evaluation, mask coverage, photos through SfM."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aarmvs.geometry.camera import Camera
from aarmvs.pipeline.run.presets import preset_depth_options, preset_fusion_options, with_overrides
from aarmvs.pipeline.run.options import EvaluationOptions
from aarmvs.pipeline.run.reconstruct import ReconstructOptions, mask_coverage, reconstruct
from tests.support import SHARED

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory) -> Path:
    from aarmvs.synthetic.scene import generate_scene

    return generate_scene(tmp_path_factory.mktemp("rec") / "scene", views=4, size=(128, 96), seed=1)


def tiny_options(plots: bool = False, **depth_changes) -> ReconstructOptions:
    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    depth = with_overrides(preset_depth_options("fast"), dict(weights=str(WEIGHTS), max_size=(64, 48), num_views=3,
                                                              num_depths=16, interval_scale=12.0, device="cpu"))
    depth = with_overrides(depth, depth_changes)
    fusion = with_overrides(preset_fusion_options("fast"), dict(confidence_threshold=0.05))
    return ReconstructOptions(preset="fast", depth=depth, fusion=fusion, evaluation=EvaluationOptions(plots=plots),
                              show_progress=False)


@pytest.mark.slow
@pytest.mark.weights
def test_outputs_resume_and_evaluation(small_scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary = reconstruct(small_scene, out, tiny_options(plots=True))
    assert summary.views == 4 and summary.computed == 4 and summary.points > 0
    for name in ("fused.ply", "settings.json", "summary.json", "evaluation/report.json", "pair.txt"):
        assert (out / name).is_file(), name
    assert len(list((out / "masks").glob("*.png"))) == 4 and len(list((out / "depth_png").glob("*.png"))) == 4
    settings = json.loads((out / "settings.json").read_text())
    assert settings["preset"] == "fast" and settings["depth"]["num_depths"] == 16
    assert settings["fusion"]["confidence_threshold"] == 0.05
    evaluation = json.loads((out / "evaluation" / "report.json").read_text())
    assert 0.0 <= evaluation["point_cloud"]["metrics"]["precision"] <= 1.0
    assert evaluation["depth"]["scene"]["evaluated_pixels"] > 0  # 128x96 -> 64x48: no crop, the maps align
    assert list((out / "evaluation").glob("**/*.png"))  # the report's plots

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
def test_photos_to_scene_recovers_poses_up_to_similarity(tmp_path: Path) -> None:
    """SfM, undistortion and import on a generated scene's images: cameras and depth ranges fit the truth."""
    pytest.importorskip("pycolmap")
    import shutil

    from aarmvs.io.scene import read_scene
    from aarmvs.sfm.colmap import SFM_FILE, SfmOptions, photos_to_scene
    from aarmvs.synthetic.scene import generate_scene

    # 320x256 photos: the largest camera-centre error is 0.14 % of the cameras' spread (0.04 % at 480x384),
    # focal lengths within 0.02 %, for 8 CPU s instead of 19 (rendering and SfM; AMD EPYC Zen 1).
    truth_scene = generate_scene(tmp_path / "scene", views=7, size=(320, 256), seed=0)
    photos = tmp_path / "photos"
    photos.mkdir()
    for image in sorted((truth_scene / "images").iterdir()):
        shutil.copy(image, photos / image.name)
    scene_dir = tmp_path / "out" / "sfm_scene"
    photos_to_scene(photos, scene_dir, SfmOptions(max_image_size=320, max_features=4096), show_progress=False)
    recovered, truth = read_scene(scene_dir), read_scene(truth_scene)
    assert len(recovered.views) >= 6, f"only {len(recovered.views)} of 7 photos registered"
    names = {view.image_path.stem: view for view in truth.views.values()}
    # The scene renumbers the registered photos; sfm.json names each view's photo.
    photo_of = {row[0]: Path(row[1]).stem for row in json.loads((scene_dir / SFM_FILE).read_text())["views"]}
    matched = [(view, names[photo_of[view.id]]) for view in recovered.views.values()]
    estimated = np.array([view.camera.center for view, _ in matched])
    expected = np.array([gt.camera.center for _, gt in matched])
    scale, rotation, translation = _similarity(estimated, expected)
    aligned = scale * estimated @ rotation.T + translation
    spread = np.linalg.norm(expected - expected.mean(0), axis=1).mean()
    assert np.linalg.norm(aligned - expected, axis=1).max() < 0.01 * spread
    for view, gt in matched:  # focal lengths agree; the depth range (scaled) brackets the true one
        assert view.camera.K[0, 0] == pytest.approx(gt.camera.K[0, 0], rel=0.02)
        depth = read_pfm_depth(truth_scene, gt.id)
        assert scale * view.depth_min <= np.percentile(depth, 2)
        far = view.depth_max if view.depth_max else view.depth_min + view.depth_interval * (view.num_depth or 192)
        assert scale * far >= np.percentile(depth, 98)


def read_pfm_depth(scene: Path, view_id: int) -> np.ndarray:
    from aarmvs.io.pfm import read_pfm

    depth = read_pfm(scene / "gt" / "depth" / f"{view_id:08d}.pfm")
    return depth[depth > 0]


@pytest.mark.weights
def test_masks_folder_limits_the_cloud_and_the_run_logs_its_plan(small_scene: Path, tmp_path: Path) -> None:
    import shutil

    from aarmvs.io.images import read_image, write_image
    from aarmvs.io.ply import read_ply

    scene = tmp_path / "scene"
    shutil.copytree(small_scene, scene)
    for view_id in range(4):  # keep the left half of every view
        keep = np.zeros((96, 128), dtype=np.uint8)
        keep[:, :64] = 255
        write_image(scene / "masks" / f"{view_id:08d}.png", keep)
    out = tmp_path / "out"
    summary = reconstruct(scene, out, tiny_options())
    assert summary.points > 0
    cloud = read_ply(out / "fused.ply")
    cameras = {v: Camera.from_extrinsic(*_cam(out, v), 64, 48) for v in range(4)}
    left = {v: np.pad(np.ones((48, 32), bool), ((0, 0), (0, 32))) for v in range(4)}
    right = {v: ~left[v] for v in range(4)}
    # No view keeps a pixel outside its mask; the right halves it covers are other views' points.
    for view_id in range(4):
        kept = read_image(out / "masks" / f"{view_id:08d}.png") > 0
        assert kept[:, :32].any() and not kept[:, 32:].any()
    assert max(mask_coverage(np.asarray(cloud.points), cameras, right).values()) < 0.15
    assert min(mask_coverage(np.asarray(cloud.points), cameras, left).values()) > 0.15
    log = (out / "log.txt").read_text()
    assert "settings: {" in log and "plan: 4 views, input 64x48" in log and "points: " in log


def _cam(out: Path, view_id: int):
    from aarmvs.io.cams import read_cam

    cam = read_cam(out / "cams" / f"{view_id:08d}_cam.txt")
    return cam.intrinsic, cam.extrinsic


@pytest.mark.weights
def test_a_narrow_sweep_is_said_before_and_after(capsys, small_scene: Path, tmp_path: Path) -> None:
    from aarmvs.cli import main

    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    code = main(["reconstruct", str(small_scene), "-o", str(tmp_path / "out"), "--weights", str(WEIGHTS),
                 "--max-size", "64x48", "--num-views", "3", "--num-depths", "16", "--depth-max", "500",
                 "--device", "cpu", "--quiet", "--confidence", "0.0", "--no-eval-plots"])
    err = capsys.readouterr().err
    assert code == 0
    assert "warning: the depth hypotheses cover" in err and "--depth-max" in err  # 425-500 of about 425-900
    assert "lies at the first or last hypothesis (425-500)" in err


@pytest.mark.slow
@pytest.mark.weights
def test_dtu_preset_at_512_hypotheses_keeps_the_paper_thresholds(tmp_path: Path) -> None:
    import torch

    from aarmvs.io.cams import read_cam
    from aarmvs.io.pfm import read_pfm
    from aarmvs.pipeline.depth.predict import run_depth
    from aarmvs.pipeline.fusion.filtering import DepthResolution, resolution_thresholds

    scene = SHARED / "data" / "dtu_scan24_mvsnet"
    if not (scene.is_dir() and WEIGHTS.exists()):
        pytest.skip("needs ../shared/data/dtu_scan24_mvsnet and weights/model_dtu_v2.ckpt")
    # One reference view with one source view at 40x24 (40x30 cropped to /8): the sweep and its thresholds are
    # the same for every DTU view and image size, and its refined depths are the network's own. The 512-step
    # GRU sweep costs about 4 CPU s at this size (11.5 at 80x56; AMD EPYC Zen 1, 2 cores).
    depth = with_overrides(preset_depth_options("dtu"), dict(weights=str(WEIGHTS), max_size=(40, 30), num_views=2,
                                                             ref_views=[0], device="cpu"))
    assert (depth.num_depths, depth.refine) == (512, "parabola")  # the range of the authors' D=512 x 0.4 sweep
    run_depth(scene, tmp_path / "out", depth, show_progress=False)
    fusion = preset_fusion_options("dtu")
    for view_id in depth.ref_views:
        cam = read_cam(tmp_path / "out" / "cams" / f"{view_id:08d}_cam.txt")
        resolution = DepthResolution.from_cam(cam, depth.refine)
        assert not resolution.inverse and (resolution.first, resolution.last, resolution.count) == (425.0, 936.0, 512)
        refined = torch.from_numpy(read_pfm(tmp_path / "out" / "depth" / f"{view_id:08d}.pfm").copy())
        assert (refined != refined.round()).float().mean() > 0.5  # sub-hypothesis depths, between the 1 mm steps
        # The paper's sweep (1 mm steps from 425 mm) gets the paper's factors exactly, at every pixel.
        thresholds = resolution_thresholds(fusion, resolution, refined)
        assert torch.all(thresholds.pixel == 0.25) and torch.all(thresholds.depth == torch.tensor(1 / 1300))
