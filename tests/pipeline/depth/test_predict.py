"""Depth maps: the authors' reference outputs on DTU scan 24, the feature cache, resuming, bad view sets."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.io.previews import colorize
from aarmvs.model.inference import InferenceSettings
from aarmvs.pipeline.depth.predict import DepthOptions, run_depth
from aarmvs.pipeline.depth.predictor import DepthPredictor, FeatureCache
from aarmvs.pipeline.depth.prepare import PreparedView
from tests.support import SHARED

DTU = SHARED / "data" / "dtu_scan24_mvsnet"
TINY = SHARED / "reference" / "scan24_tiny.npz"
WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"

#: One worker runs this module, so that the depth maps its tests share (``tiny_run``) are computed once.
pytestmark = pytest.mark.xdist_group("depth-predict")

# The authors' settings (winner-take-all, fp32) reproduce their reference outputs.
TINY_OPTIONS = dict(weights=str(WEIGHTS), num_views=3, num_depths=64, interval_scale=3.0, max_size=(160, 120),
                    ref_views=[0, 24], device="cpu", refine="none", dtype="fp32")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    if not (DTU.exists() and TINY.exists() and WEIGHTS.exists()):
        pytest.skip("needs ../shared/data/dtu_scan24_mvsnet, reference/scan24_tiny.npz and weights/model_dtu_v2.ckpt")
    torch.set_num_threads(2)
    out = tmp_path_factory.mktemp("depth")
    run = run_depth(DTU, out, DepthOptions.from_values(TINY_OPTIONS), show_progress=False)
    return out, run, _maps(out, "00000000")


def _maps(out, key: str) -> list[np.ndarray]:
    """The depth and confidence maps of view ``key`` in the output folder ``out``."""
    from aarmvs.io.pfm import read_pfm

    return [read_pfm(out / kind / f"{key}.pfm") for kind in ("depth", "confidence")]


@pytest.mark.slow
@pytest.mark.weights
@pytest.mark.parametrize("view_id", [0, 24])
def test_depth_matches_the_authors_within_one_hypothesis(tiny_run, view_id: int) -> None:
    from aarmvs.io.pfm import read_pfm

    out, run, _ = tiny_run
    reference = np.load(TINY)
    key = f"{view_id:08d}"
    depth = read_pfm(out / "depth" / f"{key}.pfm")
    confidence = read_pfm(out / "confidence" / f"{key}.pfm")
    assert depth.shape == reference[f"depth_{key}"].shape == (120, 160)
    within = np.abs(depth - reference[f"depth_{key}"]) <= 7.5 + 1e-3
    assert within.mean() >= 0.99
    np.testing.assert_allclose(confidence[within], reference[f"confidence_{key}"][within], atol=0.02)


@pytest.mark.slow
@pytest.mark.weights
def test_outputs_form_a_scene_at_network_resolution(tiny_run) -> None:
    from aarmvs.io.cams import read_cam
    from aarmvs.io.images import read_image

    out, run, _ = tiny_run
    assert run.computed == 2
    reference = np.load(TINY)
    cam = read_cam(out / "cams" / "00000000_cam.txt")
    projection = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, 160, 120).projection
    np.testing.assert_allclose(projection, reference["proj_00000000"][0], rtol=1e-5, atol=1e-2)
    assert cam.depth_min == 425.0 and cam.num_depth == 64 and cam.depth_max == pytest.approx(425 + 63 * 7.5)
    assert read_image(out / "images" / "00000000.png").shape == (120, 160, 3)
    assert read_image(out / "depth_png" / "00000024.png").shape == (120 + 26, 160, 3)  # the map and its colour bar
    assert (out / "pair.txt").is_file()
    assert json.loads((out / "settings.json").read_text())["depth"]["num_depths"] == 64


@pytest.mark.slow
@pytest.mark.weights
def test_rerun_resumes_and_changed_settings_recompute(tiny_run) -> None:
    out, _, _ = tiny_run
    before = (out / "depth" / "00000000.pfm").stat().st_mtime_ns
    again = run_depth(DTU, out, DepthOptions.from_values(TINY_OPTIONS), show_progress=False)
    assert again.computed == 0 and again.skipped == 2
    assert (out / "depth" / "00000000.pfm").stat().st_mtime_ns == before
    changed = DepthOptions.from_values({**TINY_OPTIONS, "num_depths": 8, "ref_views": [24]})
    redone = run_depth(DTU, out, changed, show_progress=False)
    assert redone.computed == 1
    # Maps made with the old settings are gone, not mistaken for finished ones.
    assert not (out / "depth" / "00000000.pfm").exists()


def _views(rng: np.random.Generator, count: int, size=(40, 32)) -> list[PreparedView]:
    width, height = size
    K = np.array([[40.0, 0, 19.5], [0, 40.0, 15.5], [0, 0, 1]])
    views = []
    for index in range(count):
        camera = Camera(K, np.eye(3), np.array([-0.1 * index, 0.0, 0.0]), width, height)
        image = torch.from_numpy(rng.standard_normal((3, height, width)).astype(np.float32))
        views.append(PreparedView(index, image, camera, np.zeros((height, width, 3), np.uint8)))
    return views


@pytest.mark.slow
def test_cached_features_give_the_plain_forward() -> None:
    from aarmvs.model.network_config import NetworkConfig
    from aarmvs.model.network import AARMVSNet

    torch.manual_seed(0)
    model = AARMVSNet(NetworkConfig()).eval()
    views = _views(np.random.default_rng(0), 3)
    hypotheses = np.linspace(2.0, 6.0, 6, dtype=np.float32)
    predictor = DepthPredictor(model, torch.device("cpu"), InferenceSettings(dtype=torch.float32), feature_cache_mb=64)
    first = predictor.predict(views, hypotheses)
    second = predictor.predict([views[1], views[0], views[2]], hypotheses)
    assert predictor.cache.misses == 3 and predictor.cache.hits == 3
    with torch.no_grad():
        images = torch.stack([v.image for v in views])[None]
        projections = torch.from_numpy(np.stack([v.camera.projection for v in views]).astype(np.float32))[None]
        plain = model(images, projections, torch.from_numpy(hypotheses)[None])
    np.testing.assert_allclose(first[0], plain["depth"][0].numpy())
    np.testing.assert_allclose(first[1], plain["confidence"][0].numpy(), atol=1e-6)
    assert second[0].shape == (32, 40)


def test_feature_cache_respects_its_budget() -> None:
    cache = FeatureCache(budget_bytes=2 * 4 * 100)
    for view_id in range(3):
        cache.put(view_id, torch.zeros(100))
    assert cache.get(0) is None and cache.get(1) is not None and cache.get(2) is not None
    cache.put(9, torch.zeros(1000))  # larger than the whole budget: not kept
    assert cache.get(9) is None


def test_colorize_spans_the_range_and_blacks_out_invalid() -> None:
    values = np.array([[1.0, 2.0, np.nan]])
    rgb = colorize(values, 1.0, 2.0, "viridis")
    assert rgb.dtype == np.uint8 and rgb.shape == (1, 3, 3)
    assert not np.array_equal(rgb[0, 0], rgb[0, 1]) and np.all(rgb[0, 2] == 0)


def test_options_validate() -> None:
    for bad in (dict(num_views=1), dict(num_depths=1), dict(interval_scale=0.0), dict(dtype="fp16"),
                dict(max_size=(4, 4)), dict(refine="cubic")):
        with pytest.raises(AarmvsError):
            DepthOptions.from_values(bad).validate()


@pytest.mark.slow
@pytest.mark.weights
def test_eager_kernels_give_the_same_depth_maps(tiny_run, tmp_path) -> None:
    # The compiled kernels' maps: tiny_run's view 0 (kernels "auto"), read when it was made.
    depth, confidence = tiny_run[2]
    options = DepthOptions.from_values({**TINY_OPTIONS, "ref_views": [0], "kernels": "eager"})
    assert run_depth(DTU, tmp_path, options, show_progress=False).computed == 1
    eager_depth, eager_confidence = _maps(tmp_path, "00000000")
    assert (depth == eager_depth).mean() >= 0.9999
    np.testing.assert_allclose(confidence, eager_confidence, atol=1e-4)
