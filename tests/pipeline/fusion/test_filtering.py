"""Photometric and dynamic geometric filtering on analytic scenes with exact depth maps.

The scenes are a tilted plane or a sphere seen by cameras on an arc; depth maps come from exact
ray intersection, so every expected outcome is known. The helpers here are shared with
``tests/pipeline/fusion/test_fuse.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.pipeline.fusion.filtering import (
    REFINED_SPACING,
    DepthResolution,
    FilterOptions,
    consistency_from_errors,
    depth_samples,
    fixed_thresholds,
    measured_thresholds,
    geometric_consistency,
    image_contrast,
    photometric_mask,
    reproject,
    resolution_thresholds,
    stack_sources,
    Thresholds,
)
from aarmvs.pipeline.fusion.options import AUTHORS_LEVELS
from tests.analytic_scenes import (
    FOCAL, HEIGHT, PLANE_NORMAL, WIDTH, arc_cameras, as_tensor, look_at, perturb_world_region, plane_depth,
    plane_depths, seen_count, sphere_depth, world_x,
)


pytestmark = pytest.mark.usefixtures("single_thread")


# Options ------------------------------------------------------------------------------------------
def test_defaults_follow_the_paper_and_d2hc_plus_unopposed_levels_one_and_zero():
    options = FilterOptions()
    assert options.confidence_threshold == 0.3
    assert AUTHORS_LEVELS == tuple(range(2, 11))
    assert options.levels == (0, 1, *AUTHORS_LEVELS) and options.level_one == "unopposed"
    assert options.level_one_factor == 1.0 and options.level_zero_confidence == 0.5
    assert options.level_zero_contrast == 1.0
    # Unset factors are the paper's 1/4 px and 1/1300 (scaled only when the depth resolution is known).
    assert options.pixel_factor is None and options.depth_factor is None
    assert fixed_thresholds(options) == (0.25, 1 / 1300)
    assert options.max_sources == 10
    assert FilterOptions(levels=range(2, 5)).levels == (2, 3, 4)
    options.validate()


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"confidence_threshold": 1.5}, r"--confidence \(threshold\) must be in \[0, 1\]"),
        ({"levels": ()}, "levels"),
        ({"levels": (3, 2)}, "increasing"),
        ({"levels": (0,)}, "one >= 1"),
        ({"levels": (-1, 1)}, "levels"),
        ({"level_one_factor": 0.0}, "level one factor"),
        ({"level_zero_confidence": 1.5}, "level zero confidence"),
        ({"level_zero_contrast": -1.0}, r"level zero contrast must be a grey-level deviation in \[0, 127.5\]"),
        ({"level_zero_contrast": math.nan}, "level zero contrast"),
        ({"level_zero_contrast": 128.0}, "level zero contrast"),
        ({"pixel_factor": 0.0}, "pixel factor"),
        ({"depth_factor": -1.0}, "depth factor"),
        ({"depth_factor": 0.2}, "below 1"),
        ({"max_sources": 0}, "max sources"),
        ({"average_level": "middle"}, "average level"),
        ({"level_one": "sometimes"}, "level one must be 'unopposed' or 'always'"),
        ({"thresholds": "guessed"}, "thresholds must be 'resolution' or 'measured'"),
        ({"error_multiple": 0.0}, "error multiple"),
    ],
)
def test_bad_options_are_named(overrides, words):
    with pytest.raises(AarmvsError, match=words):
        FilterOptions(**overrides).validate()


def test_photometric_mask_keeps_confidence_at_or_above_threshold():
    confidence = torch.tensor([0.1, 0.3, 0.35, 0.9, math.nan])
    assert photometric_mask(confidence, 0.3).tolist() == [False, True, True, True, False]
    assert photometric_mask(confidence, 0.35).tolist() == [False, False, True, True, False]


# Round trip ---------------------------------------------------------------------------------------
def test_round_trip_of_exact_depths_is_exact():
    cameras = arc_cameras(5)
    depths = plane_depths(cameras)
    sources = stack_sources([depth_samples(d) for d in depths[1:]], cameras[1:])
    result = reproject(depths[0], cameras[0], sources)
    expected_valid = seen_count(cameras[0], depths[0].double().numpy(), cameras[1:], 0.01) > 0
    assert result.valid.any(0)[torch.from_numpy(expected_valid)].all()
    assert result.pixel_error[result.valid].max() < 1e-3
    assert result.relative_depth_error[result.valid].max() < 1e-5
    assert result.source_gap[result.valid].abs().max() < 1e-5  # each source sees the point itself
    assert torch.allclose(result.depth[result.valid], depths[0].expand(4, -1, -1)[result.valid], rtol=1e-5)


def test_round_trip_in_blocks_of_rows_equals_one_block():
    """The round trip computed a few rows at a time (the default for large maps) gives what one block over
    the whole image gives: the same arithmetic per pixel, NaN and invalid depths included."""
    from aarmvs.pipeline.fusion.filtering import _round_trip

    cameras = arc_cameras(5)
    depths = plane_depths(cameras)
    reference = depths[0].clone()
    reference[5:9, 3:40] = 0.0
    reference[20, :] = math.nan
    sources = stack_sources([depth_samples(d) for d in depths[1:]], cameras[1:])
    whole = _round_trip(reference, cameras[0], sources, block_pixels=reference.numel())
    for block in (1, 7 * WIDTH, 10 * WIDTH + 3):  # one row, 7 rows, a block that does not divide the height
        blocks = _round_trip(reference, cameras[0], sources, block_pixels=block)
        for name, one, many in zip(whole._fields, whole, blocks):
            assert one.shape == many.shape == (4, reference.numel()), name
            assert torch.allclose(one, many, rtol=1e-6, atol=1e-6, equal_nan=True), (name, block)
            assert torch.equal(torch.isnan(one), torch.isnan(many)), (name, block)


def test_agreement_counts_are_cumulative_per_level():
    """Row k counts the sources with required < k + 1 and sums their depths (NaN / inf never agree)."""
    from aarmvs.pipeline.fusion.filtering import agreement_counts

    generator = torch.Generator().manual_seed(0)
    required = torch.rand(6, 50, 40, generator=generator) * 12
    required[0, :5] = math.nan
    required[1, :3] = math.inf
    depths = torch.rand(6, 50, 40, generator=generator) + 1
    counts, sums = agreement_counts(required, depths, 10)
    assert counts.shape == sums.shape == (10, 50, 40)
    for level in range(1, 11):
        agree = required < level  # False for NaN and inf
        assert torch.equal(counts[level - 1], agree.sum(0).float())
        assert torch.allclose(sums[level - 1], (depths * agree).sum(0), rtol=1e-6)


def test_interior_plane_pixels_pass_and_keep_their_depth():
    cameras = arc_cameras(5)
    depths = plane_depths(cameras)
    for ref in (0, 2):
        sources = [i for i in range(5) if i != ref]
        result = geometric_consistency(depths[ref], cameras[ref], [depths[i] for i in sources],
                                       [cameras[i] for i in sources], FilterOptions(levels=AUTHORS_LEVELS))
        exact = depths[ref].double().numpy()
        surely_seen = seen_count(cameras[ref], exact, [cameras[i] for i in sources], 0.01)
        maybe_seen = seen_count(cameras[ref], exact, [cameras[i] for i in sources], -0.01)
        mask = result.mask.numpy()
        assert (surely_seen >= 2).sum() > 0.7 * mask.size
        assert mask[surely_seen >= 2].all()  # every pixel that 2 sources see passes ...
        assert not mask[maybe_seen < 2].any()  # ... and no other
        n = result.n_agreeing.numpy()
        assert (n[mask] >= surely_seen[mask]).all() and (n[mask] <= maybe_seen[mask]).all()
        relative = np.abs(result.fused_depth.numpy()[mask] - exact[mask]) / exact[mask]
        assert relative.max() < 1e-5


# The level rule -----------------------------------------------------------------------------------
def _rule(pixel_errors, relative_errors=None, depths=None, ref_depth=100.0, gaps=None, confidence=None,
          contrast=None, **options):
    """Runs the level rule on per-source errors (and source gaps, and the reference's confidence and
    image contrast per pixel) given as rows ``(S, pixels)``; the authors' levels unless ``levels`` is
    given."""
    options.setdefault("levels", AUTHORS_LEVELS)
    pixel_error = torch.tensor(pixel_errors, dtype=torch.float32).unsqueeze(1)  # (S, 1, P)
    relative = torch.zeros_like(pixel_error) if relative_errors is None else torch.tensor(
        relative_errors, dtype=torch.float32).unsqueeze(1)
    reprojected = torch.full_like(pixel_error, ref_depth) if depths is None else torch.tensor(
        depths, dtype=torch.float32).unsqueeze(1)
    ref = torch.full(pixel_error.shape[1:], ref_depth)
    gap = None if gaps is None else torch.tensor(gaps, dtype=torch.float32).unsqueeze(1)
    confidence, contrast = (None if m is None else torch.tensor([m], dtype=torch.float32) for m in (confidence, contrast))
    return consistency_from_errors(ref, reprojected, pixel_error, relative, FilterOptions(**options),
                                   source_gap=gap, confidence=confidence, contrast=contrast)


def test_level_rule_with_more_than_ten_sources():
    nan = math.nan
    # Pixel 0: 11 of 12 sources within 2.6 px -> level 11 (11 >= 11) passes.
    # Pixel 1: only 10 such sources -> no level passes.
    columns = [[2.6] * 11 + [nan], [2.6] * 10 + [nan, nan]]
    result = _rule(np.array(columns).T.tolist(), levels=tuple(range(2, 13)))
    assert result.mask[0].tolist() == [True, False]
    assert result.n_agreeing[0].tolist() == [11, 0]


def test_levels_beyond_the_number_of_sources_never_pass():
    result = _rule([[0.0], [0.0], [0.0]], levels=(4, 5))
    assert not result.mask.any()
    assert _rule([[0.0], [0.0], [0.0]], levels=(3, 4)).mask.all()


def test_thresholds_are_strict_and_both_criteria_count():
    # Two sources exactly at 0.5 px do not agree at level 2 (strict <) and two cannot pass level 3.
    assert not _rule([[0.5], [0.5]]).mask.any()
    assert _rule([[0.499], [0.499]]).mask.all()
    # The depth criterion: 2/1300 fails level 2, just below passes.
    assert not _rule([[0.0], [0.0]], relative_errors=[[2 / 1300 + 1e-7], [2 / 1300 + 1e-7]]).mask.any()
    assert _rule([[0.0], [0.0]], relative_errors=[[1.99 / 1300], [1.99 / 1300]]).mask.all()
    # A source failing either criterion does not count.
    assert not _rule([[0.1], [0.1]], relative_errors=[[0.0], [0.01]]).mask.any()


def test_average_over_the_loosest_or_the_strictest_passing_level():
    # 3 sources agree from level 2 (0.4 px), 2 more from level 3 (0.6 px), 7 never (5 px).
    errors = [[0.4]] * 3 + [[0.6]] * 2 + [[5.0]] * 7
    depths = [[101.0], [102.0], [103.0], [104.0], [105.0]] + [[500.0]] * 7
    loosest = _rule(errors, depths=depths, levels=tuple(range(2, 13)))
    assert loosest.n_agreeing.item() == 5  # level 5 passes (5 >= 5), level 6 does not
    assert loosest.fused_depth.item() == pytest.approx((100 + 101 + 102 + 103 + 104 + 105) / 6)
    strictest = _rule(errors, depths=depths, levels=tuple(range(2, 13)), average_level="strictest")
    assert strictest.n_agreeing.item() == 3
    assert strictest.fused_depth.item() == pytest.approx((100 + 101 + 102 + 103) / 4)


def test_level_one_passes_unless_a_source_sees_past_the_point():
    nan, tolerance = math.nan, 10 / 1300  # the loosest level's depth tolerance
    # Source 1 agrees within the tightest factors (0.2 px < 0.25 px) at pixels 0-4, not at pixel 5;
    # source 2 disagrees everywhere and sees: nothing, an occluder in front, a surface just within the
    # tolerance beyond, one beyond it (opposes), one far beyond (opposes), nothing.
    errors = [[0.2, 0.2, 0.2, 0.2, 0.2, 0.3], [5.0] * 6]
    gaps = [[0.0] * 6, [nan, -0.05, 0.99 * tolerance, 1.01 * tolerance, 0.05, nan]]
    depths = [[102.0] * 6, [500.0] * 6]
    levels = tuple(range(1, 11))
    unopposed = _rule(errors, depths=depths, gaps=gaps, levels=levels, level_one_factor=1.0)
    assert unopposed.mask[0].tolist() == [True, True, True, False, False, False]
    assert unopposed.n_agreeing[0].tolist() == [1, 1, 1, 0, 0, 0]
    assert unopposed.fused_depth[0, 0].item() == pytest.approx(101.0)  # the pixel's own and the source's
    always = _rule(errors, depths=depths, gaps=gaps, levels=levels, level_one="always", level_one_factor=1.0)
    assert always.mask[0].tolist() == [True] * 5 + [False]
    assert not _rule(errors, depths=depths, gaps=gaps).mask.any()  # the authors' levels: two sources or more


def test_level_one_accepts_its_source_within_level_one_factor_times_the_factors():
    # One source at 0.5 px (2x the 1/4 px factor), 0.74 px (2.96x), 0.76 px (3.04x); the other far off.
    errors = [[0.5, 0.74, 0.76], [5.0] * 3]
    depths = [[103.0] * 3, [500.0] * 3]
    levels = tuple(range(1, 11))
    within_3x = _rule(errors, depths=depths, levels=levels, level_one_factor=3.0)
    assert within_3x.mask[0].tolist() == [True, True, False]
    assert not _rule(errors, depths=depths, levels=levels).mask.any()  # the default: within 1x
    assert _rule(errors, depths=depths, levels=levels, level_one_factor=2.5).mask[0].tolist() == [True, False, False]
    # The depth is averaged with the one source within reach; levels 2 and up keep their own factors.
    assert within_3x.fused_depth[0, 0].item() == pytest.approx(101.5)
    assert not _rule([[0.6], [0.6]], levels=AUTHORS_LEVELS).mask.any()  # level 2: within 0.5 px


def test_level_zero_keeps_a_confident_pixel_that_no_source_opposes():
    nan, tolerance = math.nan, 10 / 1300
    # No source agrees anywhere. Pixels 0-2: sources see nothing, an occluder in front, a surface just
    # within the loosest tolerance beyond; pixel 3: a source sees through the point; pixel 4: not
    # confident enough; pixel 5: no depth; pixel 6: an untextured image there.
    errors = [[5.0] * 7, [nan] * 7]
    gaps = [[nan, -0.05, 0.99 * tolerance, 1.01 * tolerance, nan, nan, nan], [nan] * 7]
    confidence = [0.9, 0.8, 0.5, 0.9, 0.49, 0.9, 0.9]
    contrast = [1.0, 30.0, 5.0, 5.0, 5.0, 5.0, 0.99]
    given = dict(gaps=gaps, confidence=confidence, contrast=contrast, levels=tuple(range(0, 11)))
    result = _rule(errors, ref_depth=100.0, **given)
    assert result.mask[0].tolist() == [True, True, True, False, False, True, False]
    assert result.n_agreeing[0].tolist() == [0] * 7 and result.fused_depth[0, 0].item() == 100.0
    assert not _rule(errors, **given, ref_depth=0.0).mask.any()
    assert not _rule(errors, **{**given, "confidence": None}).mask.any()  # no confidence map
    assert not _rule(errors, **{**given, "contrast": None}).mask.any()  # no image, and the texture test on
    no_texture_test = _rule(errors, **{**given, "contrast": None}, level_zero_contrast=0.0)
    assert no_texture_test.mask[0].tolist() == [True, True, True, False, False, True, True]
    assert not _rule(errors, **{**given, "levels": tuple(range(1, 11))}).mask.any()
    assert not _rule(errors, **{**given, "levels": AUTHORS_LEVELS}).mask.any()
    stricter = _rule(errors, **given, level_zero_confidence=0.85, level_zero_contrast=2.0)
    assert stricter.mask[0].tolist() == [False, False, False, False, False, True, False]


def test_image_contrast_is_the_grey_deviation_over_five_by_five_pixels():
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (23, 31, 3), dtype=np.uint8)
    grey = np.pad(image.astype(np.float64).mean(-1), 2, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(grey, (5, 5))
    expected = windows.std(axis=(-1, -2))
    contrast = image_contrast(image, torch.zeros(1, dtype=torch.float32))
    assert contrast.dtype == torch.float32 and contrast.shape == (23, 31)
    assert np.abs(contrast.numpy() - expected).max() < 1e-3
    assert torch.equal(image_contrast(torch.from_numpy(image), torch.zeros(1)), contrast)  # a tensor too
    assert np.abs(image_contrast(image.mean(-1), torch.zeros(1)).numpy() - expected).max() < 1e-3  # grey
    with_alpha = np.concatenate([image, np.full((23, 31, 1), 255, dtype=np.uint8)], -1)
    assert torch.equal(image_contrast(with_alpha, torch.zeros(1)), contrast)  # the alpha channel is not grey
    uniform = np.full((8, 9, 3), 250, dtype=np.uint8)
    assert image_contrast(uniform, torch.zeros(1)).abs().max() == 0
    # Alternating columns of 10 and 0: inside, 3 of one and 2 of the other (10 sqrt(0.24)); at the left
    # border the replicated column makes it 4 and 1 (10 sqrt(0.16)).
    stripes = np.zeros((6, 8, 3), dtype=np.uint8)
    stripes[:, ::2] = 10
    contrast = image_contrast(stripes, torch.zeros(1, dtype=torch.float64))
    assert contrast.dtype == torch.float64
    assert np.allclose(contrast[:, 2:6].numpy(), 10 * np.sqrt(0.24), atol=1e-4)
    assert np.allclose(contrast[:, 0].numpy(), 4.0, atol=1e-4)


def test_level_zero_keeps_surface_no_source_sees_and_drops_depth_a_source_sees_through():
    cameras = arc_cameras(5)
    exact = plane_depths(cameras)
    wrong = exact[2].clone()
    box = (slice(40, 70), slice(60, 100))
    wrong[box] *= 0.9  # 10% in front of the plane: the point floats in free space the sources see through
    sources = [0, 4]
    confidence, contrast = torch.ones_like(wrong), torch.full_like(wrong, 10.0)  # confident, textured
    arguments = (wrong, cameras[2], [exact[i] for i in sources], [cameras[i] for i in sources])
    kept = geometric_consistency(*arguments, confidence=confidence, contrast=contrast).mask.numpy()
    levels_only = geometric_consistency(*arguments, FilterOptions(levels=tuple(range(1, 11))),
                                        confidence=confidence, contrast=contrast).mask.numpy()
    outside = np.ones(wrong.shape, dtype=bool)
    outside[box] = False
    seen = seen_count(cameras[2], exact[2].numpy(), [cameras[i] for i in sources], 0.01)
    # Outside the box the plane is right: level 0 keeps it all, also where no source sees it.
    assert kept[outside].all() and (~levels_only[outside & (seen == 0)]).all() and (outside & (seen == 0)).any()
    # Inside it the sources that see the plane there see past the wrong depth: dropped.
    seen_wrong = seen_count(cameras[2], wrong.numpy(), [cameras[i] for i in sources], -0.01)
    assert not kept[box][seen_wrong[box] >= 1].any() and (seen_wrong[box] >= 1).mean() > 0.5


def test_surface_that_one_source_sees_passes_by_default_but_not_by_the_authors_rule():
    cameras = arc_cameras(5)
    exact = [plane_depth(c) for c in cameras]
    # View 1 against view 0 and the arc's far end, view 4: much of what view 1 sees is outside view 4.
    surely = seen_count(cameras[1], exact[1], [cameras[i] for i in (0, 4)], 0.01)
    maybe = seen_count(cameras[1], exact[1], [cameras[i] for i in (0, 4)], -0.01)
    result = _consistency(exact, cameras, 1, sources=[0, 4]).mask.numpy()
    authors = _consistency(exact, cameras, 1, FilterOptions(levels=AUTHORS_LEVELS), sources=[0, 4]).mask.numpy()
    one = (surely == 1) & (maybe == 1)
    assert one.sum() > 0.1 * one.size
    assert result[surely >= 1].all() and not result[maybe == 0].any()
    assert not authors[maybe < 2].any() and authors[surely == 2].all()


def _ghost_plane(camera: Camera, shift: float, towards: Camera) -> np.ndarray:
    """Depth of the plane parallel to the analytic one, moved ``shift`` of the way towards ``towards``'s
    centre (seen from ``towards``: its depths times ``1 - shift``)."""
    return plane_depth(camera, offset=shift * float(PLANE_NORMAL @ towards.center))


def test_a_ghost_that_one_source_confirms_is_rejected_where_another_source_sees_through_it():
    cameras = arc_cameras(5)
    ghost = [_ghost_plane(c, 0.05, cameras[0]) for c in cameras]  # 5% in front of the true plane
    truth = [plane_depth(c) for c in cameras]
    seen = seen_count(cameras[0], ghost[0], [cameras[1], cameras[2]], 2.0) == 2
    assert seen.sum() > 0.5 * seen.size
    # View 0 and source 1 hold the ghost (consistently); source 2 sees the true plane behind it.
    depths = [ghost[0], ghost[1], truth[2]]
    opposed = _consistency(depths, cameras, 0, sources=[1, 2]).mask.numpy()
    assert not opposed[seen].any()
    assert _consistency(depths, cameras, 0, FilterOptions(level_one="always"), sources=[1, 2]).mask.numpy()[seen].all()
    # Source 2 seeing something in front instead (an occluder 10% nearer) does not oppose the true plane.
    occluder = _ghost_plane(cameras[2], 0.10, cameras[2])
    seen = seen_count(cameras[0], truth[0], [cameras[1], cameras[2]], 2.0) == 2
    occluded = _consistency([truth[0], truth[1], occluder], cameras, 0, sources=[1, 2])
    assert occluded.mask.numpy()[seen].all() and (occluded.n_agreeing.numpy()[seen] == 1).all()


# Perturbations on the analytic plane --------------------------------------------------------------
def _consistency(depths, cameras, ref, options=None, sources=None):
    sources = sources if sources is not None else [i for i in range(len(cameras)) if i != ref]
    return geometric_consistency(
        as_tensor(depths[ref]), cameras[ref], [as_tensor(depths[i]) for i in sources],
        [cameras[i] for i in sources], options,
    )


def test_a_perturbed_region_fails_in_its_own_view_only():
    cameras = arc_cameras(5)
    exact = [plane_depth(c) for c in cameras]
    perturbed = list(exact)
    box = (slice(30, 80), slice(50, 110))
    perturbed[2] = exact[2].copy()
    perturbed[2][box] *= 1.05

    before = _consistency(exact, cameras, 2).mask.numpy()
    after = _consistency(perturbed, cameras, 2).mask.numpy()
    assert before[box].all() and not after[box].any()
    outside = np.ones_like(after)
    outside[box] = False
    assert (after[outside] == before[outside]).all()

    # Seen from view 0, view 2 now disagrees where it shows the box: one source fewer, still >= 2.
    reference = _consistency(exact, cameras, 0)
    changed = _consistency(perturbed, cameras, 0)
    points = cameras[0].backproject(exact[0])
    uv, _ = cameras[2].project(points)
    in_box = (uv[..., 1] > 31) & (uv[..., 1] < 78) & (uv[..., 0] > 51) & (uv[..., 0] < 108)
    in_box &= reference.mask.numpy() & (reference.n_agreeing.numpy() == 4)
    assert in_box.sum() > 500
    assert (changed.n_agreeing.numpy()[in_box] == 3).all() and changed.mask.numpy()[in_box].all()


def test_a_region_fails_when_fewer_sources_agree_than_any_level_needs():
    cameras = arc_cameras(5)
    exact = [plane_depth(c) for c in cameras]
    region = world_x(cameras[0], exact[0]) > 45.0  # away from the perturbation edge
    interior = seen_count(cameras[0], exact[0], cameras[1:], 2.0) == 4

    # Views 1, 2, 3 disagree (each differently) inside the region: only view 4 agrees -> fail.
    three = list(exact)
    for view, factor in zip((1, 2, 3), (1.05, 0.95, 1.08)):
        three[view] = perturb_world_region(exact[view], cameras[view], factor)
    result = _consistency(three, cameras, 0)
    assert (region & interior).sum() > 1000
    assert not result.mask.numpy()[region & interior].any()
    assert result.mask.numpy()[~region & (world_x(cameras[0], exact[0]) < 35) & interior].all()

    # Views 1 and 2 disagree: views 3 and 4 still agree -> level 2 passes with 2 sources.
    two = list(exact)
    for view, factor in zip((1, 2), (1.05, 0.95)):
        two[view] = perturb_world_region(exact[view], cameras[view], factor)
    result = _consistency(two, cameras, 0)
    assert result.mask.numpy()[region & interior].all()
    assert (result.n_agreeing.numpy()[region & interior] == 2).all()


def test_more_than_ten_sources_on_a_scene():
    cameras = arc_cameras(13, spread=0.5)
    exact = [plane_depth(c) for c in cameras]
    options = FilterOptions(levels=(11,), max_sources=12)
    interior = seen_count(cameras[6], exact[6], cameras[:6] + cameras[7:], 2.0) == 12
    region = (world_x(cameras[6], exact[6]) > 45.0) & interior
    assert region.sum() > 500

    result = _consistency(exact, cameras, 6, options)
    assert result.mask.numpy()[interior].all() and (result.n_agreeing.numpy()[interior] == 12).all()

    one = list(exact)
    one[0] = perturb_world_region(exact[0], cameras[0], 1.05)
    result = _consistency(one, cameras, 6, options)  # 11 agree: level 11 passes
    assert result.mask.numpy()[region].all() and (result.n_agreeing.numpy()[region] == 11).all()

    two = list(one)
    two[12] = perturb_world_region(exact[12], cameras[12], 0.95)
    result = _consistency(two, cameras, 6, options)  # 10 agree: nothing passes
    assert not result.mask.numpy()[region].any()
    assert _consistency(two, cameras, 6, FilterOptions(max_sources=12)).mask.numpy()[region].all()


# Missing depth ------------------------------------------------------------------------------------
def test_zero_and_nan_depths_never_pass_and_never_crash():
    cameras = arc_cameras(5)
    depths = [plane_depth(c) for c in cameras]
    depths[0] = depths[0].copy()
    depths[0][:, :20] = 0.0
    depths[0][:20, :] = np.nan
    depths[0][60, 60] = -5.0
    depths[0][61, 61] = np.inf
    for view in (1, 2, 3):
        depths[view] = np.full_like(depths[view], np.nan if view != 2 else 0.0)
    result = _consistency(depths, cameras, 0, FilterOptions(levels=AUTHORS_LEVELS))
    mask = result.mask.numpy()
    assert not mask[:, :20].any() and not mask[:20, :].any() and not mask[60, 60] and not mask[61, 61]
    assert not mask.any()  # only view 4 has depths: one source can never pass level 2
    assert torch.isfinite(result.fused_depth[20:, 20:]).sum() > 0

    holes = [plane_depth(c) for c in cameras]
    holes[3] = holes[3].copy()
    holes[3][40:80, 40:120] = np.nan
    full = _consistency([plane_depth(c) for c in cameras], cameras, 0)
    with_holes = _consistency(holes, cameras, 0)
    lost = full.n_agreeing - with_holes.n_agreeing
    assert set(lost.unique().tolist()) <= {0, 1}
    assert (lost == 1).sum() > 1000


def test_no_sources_keeps_nothing():
    camera = arc_cameras(1)[0]
    result = geometric_consistency(as_tensor(plane_depth(camera)), camera, [], [])
    assert not result.mask.any() and (result.n_agreeing == 0).all()


def test_depth_and_camera_sizes_must_match():
    cameras = arc_cameras(3)
    depths = plane_depths(cameras)
    with pytest.raises(AarmvsError, match="source 1: depth map is 80x120 but its camera is 160x120"):
        geometric_consistency(depths[0], cameras[0], [depths[1], depths[2][:, :80]], cameras[1:])


def test_sources_of_other_sizes_are_padded_without_moving_pixels():
    cameras = arc_cameras(5)
    small = [c.resized(120, 90) for c in cameras]
    sizes = [cameras[0], small[1], cameras[2], small[3], cameras[4]]
    depths = [as_tensor(plane_depth(c)) for c in sizes]
    mixed = geometric_consistency(depths[0], sizes[0], depths[1:], sizes[1:])
    seen = seen_count(sizes[0], plane_depth(sizes[0]), sizes[1:], 0.01)
    assert mixed.mask.numpy()[seen >= 2].all()
    assert (mixed.n_agreeing.numpy()[seen == 4] == 4).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    cameras = arc_cameras(5)
    depths = plane_depths(cameras)
    depths[1][30:60, 30:60] *= 1.05
    cpu = geometric_consistency(depths[0], cameras[0], depths[1:], cameras[1:])
    cuda = geometric_consistency(depths[0].cuda(), cameras[0], [d.cuda() for d in depths[1:]], cameras[1:])
    assert cuda.mask.is_cuda
    assert (cuda.mask.cpu() != cpu.mask).sum() <= 0.001 * cpu.mask.numel()  # threshold ties only
    same = cuda.mask.cpu() & cpu.mask
    assert torch.allclose(cuda.fused_depth.cpu()[same], cpu.fused_depth[same], rtol=1e-5)


# Thresholds that follow the depth resolution ------------------------------------------------------
def _linear_resolution(first, step, count, refine="none"):
    return DepthResolution(first, first + step * (count - 1), count, False, refine)


def test_the_paper_sweep_keeps_the_paper_factors_exactly():
    # DTU at D=512 x 0.4: 1 mm steps from 425 mm; every depth the sweep (and refinement) can give.
    depth = torch.linspace(425.0, 936.0, 2000).view(40, 50)
    for refine in ("none", "parabola", "window"):
        thresholds = resolution_thresholds(FilterOptions(), _linear_resolution(425.0, 1.0, 512, refine), depth)
        assert torch.all(thresholds.pixel == 0.25) and torch.all(thresholds.depth == torch.tensor(1 / 1300))


def test_coarser_sweeps_loosen_in_proportion_per_pixel():
    depth = torch.tensor([[425.0, 850.0, 0.0]])
    coarse = _linear_resolution(425.0, 3.75, 128)  # 3.75x the paper's step
    thresholds = resolution_thresholds(FilterOptions(), coarse, depth)
    torch.testing.assert_close(thresholds.pixel[0, :2], torch.tensor([0.25 * 3.75, 0.25 * 3.75 / 2]))
    torch.testing.assert_close(thresholds.depth[0, :2], torch.tensor([3.75, 3.75 / 2]) / 1300)
    assert thresholds.pixel[0, 2] == 0.25  # no depth: the paper's (it never passes anyway)
    refined = resolution_thresholds(FilterOptions(), _linear_resolution(425.0, 3.75, 128, "parabola"), depth)
    factor = REFINED_SPACING["parabola"]
    torch.testing.assert_close(refined.depth[0, 0], torch.tensor(max(1.0, 3.75 * factor) / 1300))
    # A factor given in the options is used as it is; the other one still follows the resolution.
    fixed = resolution_thresholds(FilterOptions(pixel_factor=0.4), coarse, depth)
    assert fixed.pixel == 0.4 and fixed.depth[0, 0] == thresholds.depth[0, 0]
    assert resolution_thresholds(FilterOptions(pixel_factor=0.4, depth_factor=0.01), coarse, depth) == (0.4, 0.01)
    assert resolution_thresholds(FilterOptions(), None, depth) == (0.25, 1 / 1300)
    # Very coarse sweeps stop where the largest level would allow a 50% depth difference.
    huge = resolution_thresholds(FilterOptions(), _linear_resolution(10.0, 400.0, 4), torch.tensor([[10.0]]))
    assert huge.depth.item() == pytest.approx(1 / 20)


def test_inverse_sweeps_are_recognised_from_the_cam_file(tmp_path):
    from aarmvs.io.cams import read_cam, write_cam

    inverse = 1.0 / np.linspace(1 / 500.0, 1 / 5000.0, 64)
    linear = 425.0 + 3.75 * np.arange(128)
    for name, values in (("inverse", inverse), ("linear", linear)):
        write_cam(tmp_path / name, np.eye(4), np.eye(3), float(values[0]), float(values[1] - values[0]),
                  num_depth=len(values), depth_max=float(values[-1]))
    linear_resolution = DepthResolution.from_cam(read_cam(tmp_path / "linear"), "window")
    assert linear_resolution == DepthResolution(425.0, 425.0 + 3.75 * 127, 128, False, "window")
    inverse_resolution = DepthResolution.from_cam(read_cam(tmp_path / "inverse"))
    assert inverse_resolution.inverse and inverse_resolution.count == 64
    # Inverse depth: the spacing at depth d is d^2 times the inverse step, relative d times it.
    depth = torch.tensor([1000.0, 4000.0], dtype=torch.float64)
    step = (1 / 500.0 - 1 / 5000.0) / 63
    torch.testing.assert_close(inverse_resolution.relative_spacing(depth), depth * step)
    write_cam(tmp_path / "short", np.eye(4), np.eye(3), 425.0, 2.5)  # no count, no last hypothesis
    with pytest.raises(AarmvsError, match="short: the depth line needs"):
        DepthResolution.from_cam(read_cam(tmp_path / "short"), path=str(tmp_path / "short"))


def test_quantised_depths_pass_when_the_thresholds_follow_the_sweep():
    # Exact plane depths rounded to a coarse linear sweep, as winner-take-all gives them.
    cameras = arc_cameras(5)
    step, first = 6.0, 400.0
    quantised = [first + torch.round((d - first) / step) * step for d in plane_depths(cameras)]
    resolution = _linear_resolution(first, step, 64)
    sources = [1, 2, 3, 4]
    arguments = (quantised[0], cameras[0], [quantised[i] for i in sources], [cameras[i] for i in sources])
    paper = geometric_consistency(*arguments, FilterOptions(levels=AUTHORS_LEVELS)).mask.float().mean()
    following = geometric_consistency(*arguments, resolution=resolution).mask.float().mean()
    exact = geometric_consistency(plane_depths(cameras)[0], *arguments[1:2], [plane_depths(cameras)[i] for i in sources],
                                  arguments[3]).mask.float().mean()
    assert paper < 0.6 * exact  # the paper's 1/1300 rejects most of a correctly quantised surface
    assert following > 0.95 * exact


# Thresholds from the measured error ---------------------------------------------------------------
def _noisy_plane(cameras, relative_noise: float, seed: int = 0):
    """Exact plane depths with multiplicative Gaussian noise (a depth map's measured error)."""
    generator = torch.Generator().manual_seed(seed)
    return [d * (1 + relative_noise * torch.randn(d.shape, generator=generator)) for d in plane_depths(cameras)]


def test_measured_thresholds_scale_to_the_sources_disagreement():
    cameras = arc_cameras(5)
    sources = [1, 2, 3, 4]
    scales = {}
    for noise in (0.002, 0.004):
        depths = _noisy_plane(cameras, noise)
        stack = stack_sources([depth_samples(depths[i]) for i in sources], [cameras[i] for i in sources])
        trip = reproject(depths[0], cameras[0], stack)
        base = fixed_thresholds(FilterOptions())
        measured = measured_thresholds(base, trip.pixel_error, trip.relative_depth_error, FilterOptions())
        scales[noise] = measured.depth / base.depth
        assert measured.depth > base.depth and measured.pixel >= base.pixel
    # Twice the noise, about twice the factor.
    assert 1.6 < scales[0.004] / scales[0.002] < 2.4
    # Factors set in the options stay; never below the paper's; no matched pixel: unchanged.
    options = FilterOptions(depth_factor=0.002)
    fixed = measured_thresholds(Thresholds(0.25, 0.002), trip.pixel_error, trip.relative_depth_error, options)
    assert fixed.depth == 0.002 and fixed.pixel >= 0.25
    exact = plane_depths(cameras)
    stack = stack_sources([depth_samples(exact[i]) for i in sources], [cameras[i] for i in sources])
    trip = reproject(exact[0], cameras[0], stack)
    assert measured_thresholds(base, trip.pixel_error, trip.relative_depth_error, FilterOptions()) == base
    nothing = torch.full_like(trip.pixel_error, math.nan)
    assert measured_thresholds(base, nothing, nothing, FilterOptions()) == base


def test_measured_thresholds_keep_noisy_surface_that_the_resolution_rule_drops():
    cameras = arc_cameras(5)
    depths = _noisy_plane(cameras, 0.004)
    sources = [1, 2, 3, 4]
    arguments = (depths[0], cameras[0], [depths[i] for i in sources], [cameras[i] for i in sources])
    resolution = _linear_resolution(400.0, 1.0, 512)  # a fine sweep: the rule gives the paper's factors
    rule = dict(levels=tuple(range(1, 11)), level_one_factor=1.0)  # the factors alone decide
    following = geometric_consistency(*arguments, FilterOptions(**rule), resolution).mask.float().mean()
    measured = geometric_consistency(*arguments, FilterOptions(thresholds="measured", **rule), resolution).mask.float().mean()
    exact = plane_depths(cameras)
    seen = float((seen_count(cameras[0], exact[0].numpy(), [cameras[i] for i in sources], 1.0) >= 2).mean())
    assert following < 0.8 * seen and measured > 0.9 * seen


@pytest.mark.parametrize("overrides", [{}, {"thresholds": "measured"}, {"levels": AUTHORS_LEVELS},
                                       {"average_level": "strictest"}])
def test_the_rule_in_blocks_of_rows_equals_one_block(overrides):
    """consistency_for_sources applies the rule a few rows at a time: the same masks, counts and fused
    depths as over the whole image at once, with per-pixel thresholds and with measured ones."""
    from aarmvs.pipeline.fusion.filtering import consistency_for_sources

    cameras = arc_cameras(5)
    depths = _noisy_plane(cameras, 2e-4)
    depths[0][10:14, :] = 0.0
    options = FilterOptions(**overrides).validate()
    thresholds = resolution_thresholds(options, _linear_resolution(40.0, 0.5, 64), depths[0])
    assert isinstance(thresholds.pixel, torch.Tensor)
    sources = stack_sources([depth_samples(d) for d in depths[1:]], cameras[1:])
    # Level 0's inputs: confident everywhere, textured in bands of 7 rows (rows of another block would show).
    confidence = torch.ones_like(depths[0])
    textured = (torch.arange(depths[0].shape[0]) // 7 % 2 == 0).view(-1, 1).expand_as(depths[0])
    contrast = torch.where(textured, 10.0, 0.0)
    level_zero = dict(confidence=confidence, contrast=contrast)
    without = consistency_for_sources(depths[0], cameras[0], sources, options, thresholds, block_pixels=depths[0].numel())
    whole = consistency_for_sources(depths[0], cameras[0], sources, options, thresholds, **level_zero,
                                    block_pixels=depths[0].numel())
    assert 0.2 < whole.mask.float().mean() < 1
    if 0 in options.levels:  # level 0 adds pixels in the textured bands only
        assert (whole.mask & ~without.mask & textured).any() and torch.equal(whole.mask[~textured], without.mask[~textured])
    for block in (WIDTH, 9 * WIDTH + 5):
        rows = consistency_for_sources(depths[0], cameras[0], sources, options, thresholds, **level_zero,
                                       block_pixels=block)
        assert torch.equal(rows.mask, whole.mask) and torch.equal(rows.n_agreeing, whole.n_agreeing)
        assert torch.allclose(rows.fused_depth, whole.fused_depth, rtol=1e-6)
        for ours, theirs in zip(rows.thresholds, whole.thresholds):
            assert torch.equal(torch.as_tensor(ours), torch.as_tensor(theirs))
