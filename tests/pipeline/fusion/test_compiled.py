"""The compiled CPU path of filtering and fusion against the eager tensor code it replaces, on generated
scenes with noisy depth (so that pixels sit on every side of the levels' limits).

Masks and agreeing counts are equal; depths, points and normals within float32 rounding: the kernels
sum the round trip's products and the agreeing depths in another order, and at a depth discontinuity
the bilinear sample's slope (hundreds of units per pixel) turns the grid coordinate's last bit into a
visible difference, so a few pixels there differ by more (a bound on how many is asserted).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aarmvs.pipeline.fusion import compiled
from aarmvs.pipeline.fusion.filtering import (
    DepthResolution,
    consistency_for_sources,
    depth_samples,
    image_contrast,
    resolution_thresholds,
    stack_sources,
    use_compiled,
)
from aarmvs.pipeline.fusion.fuse import FusionOptions, fuse_scene
from aarmvs.pipeline.fusion.roi import RegionOfInterest
from tests.analytic_scenes import arc_cameras, as_tensor, plane_depth, sphere_depth

VIEWS = 6


def noisy_scene(seed: int = 0, views: int = VIEWS):
    """A sphere in front of a plane seen by ``views`` cameras, depth with 1e-4 relative noise, a hole of
    zeros and a NaN, random confidences and textured images."""
    generator = torch.Generator().manual_seed(seed)
    cameras = dict(enumerate(arc_cameras(views)))
    depths = {}
    for view, camera in cameras.items():
        sphere = sphere_depth(camera, radius=100.0)
        depth = np.where(sphere > 0, sphere, plane_depth(camera))
        noisy = as_tensor(depth) * (1 + 1e-4 * torch.randn(depth.shape, generator=generator))
        noisy[10:14, 20:30] = 0.0
        noisy[50, 60] = float("nan")
        depths[view] = noisy
    confidences = {v: torch.rand(d.shape, generator=generator) for v, d in depths.items()}
    rng = np.random.default_rng(seed)
    images = {v: rng.integers(0, 256, (*d.shape, 3), dtype=np.uint8) for v, d in depths.items()}
    pairs = {v: [s for s in cameras if s != v] for v in cameras}
    return depths, confidences, cameras, images, pairs


def _both(ref: int, options: FusionOptions, resolution: DepthResolution | None = None, seed: int = 0):
    depths, confidences, cameras, images, pairs = noisy_scene(seed)
    sources = stack_sources([depth_samples(depths[s]) for s in pairs[ref]], [cameras[s] for s in pairs[ref]])
    thresholds = resolution_thresholds(options, resolution, depths[ref])
    contrast = image_contrast(images[ref], depths[ref])
    return [consistency_for_sources(depths[ref], cameras[ref], sources, options, thresholds, confidences[ref],
                                    contrast, engine=engine) for engine in ("compiled", "eager")]


OPTION_CASES = [
    {},
    {"levels": tuple(range(2, 11))},
    {"average_level": "strictest"},
    {"level_one": "always", "level_one_factor": 3.0},
    {"level_zero_contrast": 0.0, "levels": (0, 1, 2, 3)},
    {"pixel_factor": 0.5, "depth_factor": 1 / 800},
]


@pytest.mark.parametrize("overrides", OPTION_CASES)
def test_consistency_equals_the_eager_rule(overrides):
    options = FusionOptions(**overrides).validate()
    fast, plain = _both(2, options)
    assert int(plain.mask.sum()) > 0.3 * plain.mask.numel()
    assert torch.equal(fast.mask, plain.mask)
    assert torch.equal(fast.n_agreeing, plain.n_agreeing)
    kept = plain.mask & (plain.n_agreeing > 0)
    relative = ((fast.fused_depth - plain.fused_depth).abs() / plain.fused_depth)[kept]
    assert (relative > 1e-6).float().mean() < 2e-3 and float(relative.max()) < 1e-4
    # where nothing agreed both keep the input depth, bit for bit (NaN where it was NaN)
    assert torch.equal(fast.fused_depth[~kept].nan_to_num(-1), plain.fused_depth[~kept].nan_to_num(-1))


def test_consistency_with_per_pixel_thresholds_equals_the_eager_rule():
    resolution = DepthResolution(400.0, 800.0, 48, inverse=True)
    fast, plain = _both(3, FusionOptions().validate(), resolution, seed=1)
    assert torch.equal(fast.mask, plain.mask) and torch.equal(fast.n_agreeing, plain.n_agreeing)
    assert not isinstance(plain.thresholds.pixel, float)


@pytest.mark.parametrize("with_roi", [False, True])
def test_fused_cloud_equals_the_eager_one(with_roi):
    depths, confidences, cameras, images, pairs = noisy_scene()
    roi = RegionOfInterest(np.zeros(3), np.eye(3), np.array([100.0, 100.0, 400.0])) if with_roi else None
    fast, plain = (fuse_scene(depths, confidences, cameras, images, pairs, FusionOptions(), roi=roi, engine=engine)
                   for engine in ("compiled", "eager"))
    assert fast.point_count == plain.point_count > (0.05 if with_roi else 0.3) * VIEWS * 160 * 120
    for view in cameras:
        assert np.array_equal(fast.masks[view].final, plain.masks[view].final)
        assert fast.stats[view] == plain.stats[view]
    if with_roi:
        assert sum(s.outside_roi for s in plain.stats.values()) > 1000
    assert np.array_equal(fast.colors, plain.colors) and np.array_equal(fast.point_views, plain.point_views)
    point_error = np.abs(fast.points - plain.points).max(1)
    normal_error = np.abs(fast.normals - plain.normals).max(1)
    assert np.median(point_error) < 1e-4 and (point_error > 1e-3).mean() < 2e-3
    assert np.median(normal_error) < 1e-5 and (normal_error > 1e-3).mean() < 5e-3
    assert np.allclose(np.linalg.norm(fast.normals, axis=1), 1.0, atol=1e-5)


def test_exact_depth_gives_the_same_points_within_float32_rounding():
    cameras = dict(enumerate(arc_cameras(4)))
    depths = {v: as_tensor(plane_depth(c)) for v, c in cameras.items()}
    confidences = {v: torch.ones_like(d) for v, d in depths.items()}
    pairs = {v: [s for s in cameras if s != v] for v in cameras}
    fast, plain = (fuse_scene(depths, confidences, cameras, None, pairs, FusionOptions(level_zero_contrast=0),
                              engine=engine) for engine in ("compiled", "eager"))
    assert fast.colors is None and fast.point_count == plain.point_count
    scale = np.abs(plain.points).max()
    assert np.abs(fast.points - plain.points).max() < 4 * np.finfo(np.float32).eps * scale
    assert np.abs(fast.normals - plain.normals).max() < 1e-4


def test_two_threads_give_the_same_result_as_one():
    depths, confidences, cameras, images, pairs = noisy_scene()
    before = torch.get_num_threads()
    results = []
    try:
        for count in (1, 2):
            torch.set_num_threads(count)
            results.append(fuse_scene(depths, confidences, cameras, images, pairs, FusionOptions(), engine="compiled"))
    finally:
        torch.set_num_threads(before)
    one, two = results
    assert np.array_equal(one.points, two.points) and np.array_equal(one.normals, two.normals)


def test_image_contrast_equals_the_eager_one():
    rng = np.random.default_rng(3)
    v, u = np.mgrid[0:90, 0:130]
    smooth = np.stack([u * 2 % 256, v * 3 % 256, (u + v) % 256], -1)
    for image in (rng.integers(0, 256, (90, 130, 3)), smooth, np.full((90, 130, 4), 77)):
        image = image.astype(np.uint8)
        like = torch.zeros(90, 130)
        fast, plain = (image_contrast(image, like, engine) for engine in ("compiled", "eager"))
        assert fast.dtype == plain.dtype == torch.float32
        assert torch.allclose(fast, plain, atol=2e-3, rtol=1e-5)
    assert float(fast.abs().max()) == 0.0  # a uniform image: no texture anywhere, exactly


def test_engine_choice():
    cpu = torch.zeros(2)
    assert use_compiled("auto", cpu) and use_compiled("compiled", cpu) and not use_compiled("eager", cpu)
    with pytest.raises(ValueError, match="engine"):
        use_compiled("fast", cpu)
    assert compiled.threads() >= 1


def test_depths_that_overflow_the_round_trip_agree_nowhere_and_read_no_memory_outside_the_maps():
    """A crafted depth of 3e38 is finite and positive, so it is used; its products overflow to inf and NaN.
    The compiled path clamps such coordinates onto the NaN border (as grid_sample's border padding does)."""
    depths, confidences, cameras, images, pairs = noisy_scene(views=3)
    depths[0][20:24, 30:40] = 3e38
    sources = stack_sources([depth_samples(depths[s]) for s in pairs[0]], [cameras[s] for s in pairs[0]])
    options = FusionOptions()
    thresholds = resolution_thresholds(options, None, depths[0])
    fast, plain = (consistency_for_sources(depths[0], cameras[0], sources, options, thresholds, confidences[0],
                                           None, engine=engine) for engine in ("compiled", "eager"))
    assert not fast.mask[20:24, 30:40].any() and not plain.mask[20:24, 30:40].any()
    assert torch.equal(fast.mask, plain.mask)
