"""Preprocessing: the authors' DTU test inputs (images, projections, hypotheses) and the geometry rules."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.pipeline.depth.options import PrepareOptions
from aarmvs.pipeline.depth.prepare import (
    ViewLoader,
    channel_statistics,
    plan_geometry,
    prepare_camera,
    prepare_image,
    standardize_image,
)
from aarmvs.pipeline.depth.sweep import SweepSettings, sweep_hypotheses
from tests.support import SHARED

DTU = SHARED / "data" / "dtu_scan24_mvsnet"
TINY = SHARED / "reference" / "scan24_tiny.npz"


def test_standardize_gives_zero_mean_unit_population_std() -> None:
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, size=(37, 53, 3), dtype=np.uint8)
    out = standardize_image(image)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out.mean(axis=(0, 1)), 0.0, atol=1e-5)
    np.testing.assert_allclose(out.std(axis=(0, 1)), 1.0, atol=1e-5)
    assert np.all(np.isfinite(standardize_image(np.full((4, 4, 3), 7, np.uint8))))


@pytest.mark.parametrize("shape,dtype", [((37, 53, 3), np.uint8), ((1200, 1600, 3), np.uint8), ((61, 45, 3), np.uint16),
                                         ((1, 2**24 + 3, 3), np.uint8)])  # a count float32 cannot hold
def test_channel_statistics_equal_numpy_float32_bit_for_bit(shape, dtype) -> None:
    """The authors' statistics are NumPy's float32 mean and var over axes (0, 1), rounding included."""
    image = np.random.default_rng(3).integers(0, np.iinfo(dtype).max + 1, size=shape, dtype=dtype)
    pixels = image.astype(np.float32)
    mean, std = channel_statistics(image)
    assert mean.dtype == std.dtype == np.float32
    np.testing.assert_array_equal(mean, pixels.mean(axis=(0, 1), keepdims=True))
    np.testing.assert_array_equal(std, np.sqrt(pixels.var(axis=(0, 1), keepdims=True)))


def test_resizing_before_standardising_equals_the_other_order() -> None:
    image = np.random.default_rng(4).integers(0, 256, size=(300, 400, 3), dtype=np.uint8)
    geometry = plan_geometry(400, 300, PrepareOptions(max_size=(160, 120)))
    standardized = torch.from_numpy(standardize_image(image)).permute(2, 0, 1)[None]
    resized = torch.nn.functional.interpolate(standardized, size=(120, 160), mode="bilinear", align_corners=False)[0]
    top, left = geometry.offset[1], geometry.offset[0]
    expected = resized[:, top : top + geometry.size[1], left : left + geometry.size[0]]
    torch.testing.assert_close(prepare_image(image, geometry), expected, atol=2e-6, rtol=0)


def test_crop_geometry_fits_and_rounds_to_multiple_of_eight() -> None:
    geometry = plan_geometry(1600, 1200, PrepareOptions(max_size=(400, 300)))
    assert geometry.scale == 0.25 and geometry.resized_size == (400, 300)
    assert geometry.size == (400, 296) and geometry.offset == (0, 2)
    tall = plan_geometry(1000, 2000, PrepareOptions(max_size=(800, 600)))  # height limits
    assert tall.resized_size == (300, 600) and tall.size == (296, 600)


def test_pad_geometry_reaches_the_target_and_camera_follows() -> None:
    options = PrepareOptions(max_size=(1024, 544), fit="pad", resize_convention="exact")
    geometry = plan_geometry(1920, 1080, options)
    assert geometry.size == (1024, 544) and geometry.resized_size[1] == 544
    image = np.random.default_rng(0).integers(0, 256, size=(1080, 1920, 3), dtype=np.uint8)
    prepared = prepare_image(image, geometry)
    assert tuple(prepared.shape) == (3, 544, 1024)
    left = -geometry.offset[0]
    assert left > 0 and torch.all(prepared[:, :, :left] == 0)
    camera = Camera(np.array([[1000.0, 0, 959.5], [0, 1000.0, 539.5], [0, 0, 1]]), np.eye(3), np.zeros(3), 1920, 1080)
    fitted = prepare_camera(camera, geometry, "exact")
    assert fitted.size == (1024, 544)
    # The principal point (the image centre) stays at the padded image's centre of content.
    assert fitted.K[0, 2] == pytest.approx(left + (geometry.resized_size[0] - 1) / 2, abs=0.51)


def test_no_upscaling_by_default() -> None:
    assert plan_geometry(640, 512, PrepareOptions(max_size=(800, 600))).scale == 1.0
    assert plan_geometry(640, 512, PrepareOptions(max_size=(800, 600), upscale=True)).scale > 1.0


def test_options_validate() -> None:
    with pytest.raises(AarmvsError):
        PrepareOptions(max_size=(1000, 540), fit="pad").validate()
    with pytest.raises(AarmvsError):
        PrepareOptions(resize_convention="opencv").validate()


def _reference() -> np.lib.npyio.NpzFile:
    if not TINY.exists() or not DTU.exists():
        pytest.skip("needs ../shared/reference/scan24_tiny.npz and ../shared/data/dtu_scan24_mvsnet")
    return np.load(TINY)


@pytest.mark.parametrize("ref_id", [0, 24])
def test_inputs_equal_the_authors(ref_id: int) -> None:
    """Images, projections and hypotheses of the authors' DTU test path (160x120, N=3, D=64, x3.0)."""
    from aarmvs.io.cams import read_cam
    from aarmvs.io.images import read_image

    reference = _reference()
    key = f"{ref_id:08d}"
    options = PrepareOptions(max_size=(160, 120))
    for index, view_id in enumerate(reference[f"views_{key}"]):
        image = read_image(DTU / "images" / f"{view_id:08d}.jpg")
        cam = read_cam(DTU / "cams" / f"{view_id:08d}_cam.txt")
        geometry = plan_geometry(image.shape[1], image.shape[0], options)
        prepared = prepare_image(image, geometry).numpy()
        np.testing.assert_allclose(prepared, reference[f"imgs_{key}"][index], atol=1e-4)
        camera = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, image.shape[1], image.shape[0])
        projection = prepare_camera(camera, geometry, "mvsnet").projection
        np.testing.assert_allclose(projection, reference[f"proj_{key}"][index], rtol=1e-5, atol=1e-2)
        if index == 0:
            view = SimpleNamespace(id=view_id, depth_min=cam.depth_min, depth_interval=cam.depth_interval,
                                   num_depth=cam.num_depth, depth_max=cam.depth_max)
            values = sweep_hypotheses(view, SweepSettings(64, interval_scale=3.0, inverse_depth=False))
            np.testing.assert_allclose(values, reference[f"depth_values_{key}"], atol=1e-4)


def test_view_loader_prepares_in_background_and_reports_errors(tmp_path: Path) -> None:
    from aarmvs.io.scene import read_scene
    from aarmvs.synthetic.scene import generate_scene

    root = generate_scene(tmp_path / "scene", views=3, size=(64, 48), seed=2)
    scene = read_scene(root)
    (root / "images" / "00000002.png").write_bytes(b"broken after the scene was read")
    with ViewLoader(scene, PrepareOptions(max_size=(32, 24)), keep=2) as loader:
        loader.prefetch([0, 1, 2])
        prepared = loader.get(1)
        assert tuple(prepared.image.shape) == (3, 24, 32) and prepared.colors.shape == (24, 32, 3)
        assert prepared.camera.K[0, 0] == pytest.approx(scene.views[1].camera.K[0, 0] / 2)
        with pytest.raises(AarmvsError, match="00000002.png"):
            loader.get(2)


@pytest.mark.skipif(not DTU.exists(), reason="needs ../shared/data/dtu_scan24_mvsnet")
def test_prepare_view_of_a_scene_matches_the_reference() -> None:
    from aarmvs.io.scene import read_scene
    from aarmvs.pipeline.depth.prepare import prepare_view

    reference = _reference()
    view = prepare_view(read_scene(DTU), 24, PrepareOptions(max_size=(160, 120)))
    np.testing.assert_allclose(view.image.numpy(), reference["imgs_00000024"][0], atol=1e-4)
    np.testing.assert_allclose(view.camera.projection, reference["proj_00000024"][0], rtol=1e-5, atol=1e-2)
    assert view.colors.shape == (120, 160, 3) and view.colors.dtype == np.uint8
