"""Scene fusion (points, colours, normals, masks, stats) on analytic scenes with exact depth maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.pipeline.fusion.filtering import DepthResolution, FilterOptions
from aarmvs.pipeline.fusion.fuse import FusionOptions, fuse_scene, source_ids
from aarmvs.pipeline.fusion.options import AUTHORS_LEVELS
from aarmvs.geometry.normals import depth_normals
from tests.analytic_scenes import (
    PLANE_NORMAL,
    arc_cameras,
    as_tensor,
    look_at,
    plane_depth,
    seen_count,
    sphere_depth,
)

VIEWS = 5


pytestmark = pytest.mark.usefixtures("single_thread")


def coded_image(camera, view: int) -> np.ndarray:
    """An image whose colour encodes the pixel (u, v) and the view."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width]
    return np.stack([u % 256, v % 256, np.full_like(u, 40 * view)], -1).astype(np.uint8)


def plane_scene(count: int = VIEWS):
    cameras = dict(enumerate(arc_cameras(count)))
    depths = {v: as_tensor(plane_depth(c)) for v, c in cameras.items()}
    confidences = {v: torch.ones_like(d) for v, d in depths.items()}
    images = {v: coded_image(c, v) for v, c in cameras.items()}
    pairs = {v: [(s, 1.0) for s in cameras if s != v] for v in cameras}
    return depths, confidences, cameras, images, pairs


def test_plane_points_lie_on_the_plane_with_their_colours_and_normals():
    depths, confidences, cameras, images, pairs = plane_scene()
    result = fuse_scene(depths, confidences, cameras, images, pairs, progress=False)
    assert result.points.dtype == np.float32 and result.normals.dtype == np.float32
    points = result.points.astype(np.float64)
    assert len(points) > 0.8 * VIEWS * 160 * 120

    for view, camera in cameras.items():
        mine = result.point_views == view
        assert mine.sum() == result.stats[view].final == result.masks[view].final.sum()
        depth = camera.world_to_camera(points[mine])[:, 2]
        assert (np.abs(points[mine] @ PLANE_NORMAL) / depth).max() < 1e-4  # on the plane
        uv, _ = camera.project(points[mine])
        pixel = np.rint(uv).astype(int)
        assert np.abs(uv - pixel).max() < 1e-2  # one point per pixel centre ...
        assert (result.colors[mine] == images[view][pixel[:, 1], pixel[:, 0]]).all()  # ... with its colour
        assert result.masks[view].final[pixel[:, 1], pixel[:, 0]].all()
        towards_camera = camera.center - points[mine]
        assert ((result.normals[mine] * towards_camera).sum(1) > 0).all()

    angles = np.degrees(np.arccos(np.clip(result.normals.astype(np.float64) @ PLANE_NORMAL, -1, 1)))
    assert angles.max() < 1.0  # PLANE_NORMAL faces the cameras
    assert np.allclose(np.linalg.norm(result.normals, axis=1), 1.0, atol=1e-5)


def test_masks_and_stats_follow_the_confidence_threshold():
    depths, confidences, cameras, images, pairs = plane_scene()
    ramp = torch.linspace(0.0, 1.0, 160).expand(120, 160).clone()
    ramp[:, 48] = 0.3  # exactly at the threshold: kept
    ramp[:, 100] = math.nan  # never kept
    confidences = {v: ramp for v in depths}
    result = fuse_scene(depths, confidences, cameras, images, pairs, progress=False)
    strict = fuse_scene(depths, confidences, cameras, images, pairs, FusionOptions(confidence_threshold=0.35),
                        progress=False)
    expected = (ramp >= 0.3).numpy()
    assert expected[:, 48].all() and not expected[:, 100].any()
    for view in depths:
        masks, stats = result.masks[view], result.stats[view]
        assert (masks.photometric == expected).all()
        assert (masks.final == (masks.photometric & masks.geometric)).all()
        assert stats.photometric == expected.sum() and stats.final == masks.final.sum()
        assert stats.pixels == 160 * 120 and stats.valid_depth == 160 * 120
        assert stats.sources == tuple(s for s in range(VIEWS) if s != view)
        assert (strict.masks[view].photometric == (ramp >= 0.35).numpy()).all()
        assert strict.stats[view].final < stats.final
        assert (strict.masks[view].geometric == masks.geometric).all()  # independent of confidence
    assert result.stats[0].as_dict()["final"] == result.stats[0].final


def test_nothing_surviving_is_a_clear_error():
    depths, confidences, cameras, images, pairs = plane_scene()
    low = {v: torch.full_like(d, 0.1) for v, d in depths.items()}
    with pytest.raises(AarmvsError, match=r"no points survived filtering for views 0, 1, 2, 3, 4; lower --confidence"):
        fuse_scene(depths, low, cameras, images, pairs, progress=False)
    lonely = {v: [] for v in depths}  # no sources: only level 0 can pass
    with pytest.raises(AarmvsError, match="no points survived filtering"):
        fuse_scene(depths, confidences, cameras, images, lonely, FusionOptions(levels=range(1, 11)), progress=False)
    # The coded images are smooth ramps (a 5x5 deviation of 0.67 grey levels): too little texture for level 0.
    with pytest.raises(AarmvsError, match="no points survived filtering"):
        fuse_scene(depths, confidences, cameras, images, lonely, progress=False)
    noise = {v: np.random.default_rng(v).integers(0, 256, image.shape, dtype=np.uint8) for v, image in images.items()}
    alone = fuse_scene(depths, confidences, cameras, noise, lonely, progress=False)
    assert all(alone.stats[v].final == alone.stats[v].valid_depth for v in depths)


def test_sphere_with_missing_depths_and_an_empty_view():
    centre, radius = np.array([0.0, 0.0, 0.0]), 150.0
    cameras = dict(enumerate(arc_cameras(6)))
    depths = {}
    for view, camera in cameras.items():
        depth = sphere_depth(camera, centre, radius)
        depths[view] = as_tensor(np.where(depth > 0, depth, np.nan if view % 2 else 0.0))
    depths[5] = torch.full_like(depths[5], math.nan)  # a view without any depth
    pairs = {v: [s for s in cameras if s != v] for v in cameras}
    result = fuse_scene(depths, None, cameras, None, pairs, progress=False)
    assert result.colors is None
    assert result.stats[5].valid_depth == 0 and result.stats[5].final == 0
    assert not (result.point_views == 5).any()

    distance = np.linalg.norm(result.points.astype(np.float64) - centre, axis=1)
    depth = np.zeros(len(distance))
    for view, camera in cameras.items():
        mine = result.point_views == view
        depth[mine] = camera.world_to_camera(result.points[mine].astype(np.float64))[:, 2]
    relative = np.abs(distance - radius) / depth
    # Bilinear sampling of a curved surface's depth biases the average slightly.
    assert np.median(relative) < 1e-4 and relative.max() < 1e-3
    outward = (result.points - centre) / distance[:, None]
    angles = np.degrees(np.arccos(np.clip((result.normals * outward).sum(1), -1, 1)))
    assert np.median(angles) < 0.5 and np.percentile(angles, 90) < 2.0


def test_sources_are_the_first_pair_entries_with_depth_maps():
    pairs = {3: [(5, 9.0), (3, 8.0), (7, 7.0), (1, 6.0), (2, 5.0), (4, 4.0)]}
    available = {1: None, 2: None, 3: None, 4: None, 5: None}
    assert source_ids(3, pairs, available, 3) == [5, 1, 2]  # itself and the missing 7 skipped
    assert source_ids(3, {3: [5, 1]}, available, 10) == [5, 1]
    assert source_ids(9, pairs, available, 10) == []


def test_max_sources_limits_the_check():
    depths, confidences, cameras, images, pairs = plane_scene()
    options = FusionOptions(max_sources=2, levels=AUTHORS_LEVELS)
    result = fuse_scene(depths, confidences, cameras, images, pairs, options, progress=False)
    assert all(len(stats.sources) == 2 for stats in result.stats.values())
    surely = seen_count(cameras[0], plane_depth(cameras[0]), [cameras[1], cameras[2]], 0.01)
    maybe = seen_count(cameras[0], plane_depth(cameras[0]), [cameras[1], cameras[2]], -0.01)
    assert result.masks[0].geometric[surely == 2].all() and not result.masks[0].geometric[maybe < 2].any()


def test_inputs_that_do_not_belong_together_are_named():
    depths, confidences, cameras, images, pairs = plane_scene()
    images[3] = images[3][:60]
    with pytest.raises(AarmvsError, match="view 3: image is 160x60 but the depth map is 160x120"):
        fuse_scene(depths, confidences, cameras, images, pairs, progress=False)
    depths, confidences, cameras, images, pairs = plane_scene()
    cameras[2] = cameras[2].resized(80, 60)
    with pytest.raises(AarmvsError, match="view 2: depth map is 160x120 but its camera is 80x60"):
        fuse_scene(depths, confidences, cameras, images, pairs, progress=False)
    del cameras[2]
    with pytest.raises(AarmvsError, match="view 2: no camera"):
        fuse_scene(depths, confidences, cameras, images, pairs, progress=False)
    with pytest.raises(AarmvsError, match="normal max tilt"):
        FusionOptions(normal_max_tilt=90).validate()


def test_plain_filter_options_are_accepted():
    depths, confidences, cameras, images, pairs = plane_scene()
    result = fuse_scene(depths, confidences, cameras, images, pairs, FilterOptions(), progress=False)
    assert len(result.points) > 0


def test_normals_do_not_bridge_a_depth_step():
    camera = look_at((0, 0, -600), (0, 0, 0))
    near_normal = np.array([0.0, 0.0, -1.0])
    tilted = np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0])
    near = plane_depth(camera, near_normal, 100.0)  # z = -100: 500 from the camera, fronto-parallel
    far = plane_depth(camera, tilted, tilted @ np.array([0.0, 0.0, 100.0]))  # about 700 away, tilted
    depth = np.where(camera.pixel_grid()[..., 0] < 80, near, far)
    R = camera.R
    points_camera = torch.tensor(camera.backproject(depth) @ R.T + camera.t, dtype=torch.float32).permute(2, 0, 1)
    mask = torch.ones(depth.shape, dtype=torch.bool)
    mask[0, 0] = False
    normals = depth_normals(points_camera, mask, (camera.K[0, 0], camera.K[1, 1])).numpy().astype(np.float64)
    world = np.moveaxis(normals, 0, -1) @ R  # camera to world
    expected = np.where(camera.pixel_grid()[..., :1] < 80, near_normal, tilted)
    angles = np.degrees(np.arccos(np.clip((world * expected).sum(-1), -1, 1)))
    assert angles[mask.numpy()].max() < 1.0  # including both columns beside the step
    assert np.isfinite(normals).all()


def test_isolated_pixels_face_the_camera():
    camera = look_at((0, 0, -600), (0, 0, 0))
    depth = plane_depth(camera, np.array([0.3, 0.0, -1.0]) / np.linalg.norm([0.3, 0.0, -1.0]), 0.0)
    points = torch.tensor(camera.backproject(depth) @ camera.R.T + camera.t, dtype=torch.float32).permute(2, 0, 1)
    mask = torch.zeros(depth.shape, dtype=torch.bool)
    mask[10, 10] = mask[50, 70] = True  # no usable neighbours
    normals = depth_normals(points, mask, (camera.K[0, 0], camera.K[1, 1]))
    for row, col in ((10, 10), (50, 70)):
        towards = -points[:, row, col] / points[:, row, col].norm()
        assert torch.allclose(normals[:, row, col], towards, atol=1e-6)


def test_the_fused_cloud_writes_one_binary_ply(tmp_path):
    from aarmvs.io.ply import read_ply

    depths, confidences, cameras, images, pairs = plane_scene()
    result = fuse_scene(depths, confidences, cameras, images, pairs, progress=False)
    path = tmp_path / "scene.ply"
    result.write_ply(path)
    assert b"binary_little_endian" in path.read_bytes()[:200]
    cloud = read_ply(path)
    assert np.array_equal(cloud.points, result.points)
    assert np.array_equal(cloud.colors, result.colors)
    assert np.allclose(cloud.normals, result.normals)
    assert len(result.point_cloud()) == len(result.points)


def test_quantised_depth_maps_fuse_with_factors_that_follow_their_sweep():
    depths, confidences, cameras, images, pairs = plane_scene()
    step, first = 6.0, 400.0
    quantised = {v: first + torch.round((d - first) / step) * step for v, d in depths.items()}
    resolutions = {v: DepthResolution(first, first + 63 * step, 64) for v in depths}
    rule = FusionOptions(levels=range(1, 11), level_one_factor=1.0)  # the factors alone decide
    paper = fuse_scene(quantised, confidences, cameras, images, pairs, rule, progress=False)
    following = fuse_scene(quantised, confidences, cameras, images, pairs, rule, progress=False, resolutions=resolutions)
    exact = fuse_scene(depths, confidences, cameras, images, pairs, rule, progress=False)
    assert len(paper.points) < 0.6 * len(exact.points) and len(following.points) > 0.95 * len(exact.points)
    stats = following.stats[0]
    depth = quantised[0]
    # 6 mm steps: 6 / d * 425 times the paper's factors at each depth d of the map.
    low, high = 6 * 425 / float(depth.max()), 6 * 425 / float(depth.min())
    assert stats.pixel_factor == pytest.approx((0.25 * low, 0.25 * high), rel=1e-5)
    assert stats.depth_factor == pytest.approx((low / 1300, high / 1300), rel=1e-5)
    assert paper.stats[0].pixel_factor == (0.25, 0.25)


def test_on_a_generated_scene_level_one_adds_the_surface_only_two_views_see(tmp_path):
    from aarmvs.io.pfm import read_pfm
    from aarmvs.io.scene import read_scene
    from aarmvs.synthetic.scene import SynthOptions, generate_scene, views_seeing

    root = generate_scene(tmp_path / "scene", options=SynthOptions(views=9, size=(160, 128), seed=1))
    scene = read_scene(root)
    ids = sorted(scene.views)
    cameras = {v: scene.views[v].camera for v in ids}
    truth = {v: np.asarray(read_pfm(root / "gt" / "depth" / f"{v:08d}.pfm"), dtype=np.float32) for v in ids}
    depths = {v: torch.from_numpy(np.ascontiguousarray(truth[v])) for v in ids}
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    fused = {name: fuse_scene(depths, None, cameras, None, pairs, options, progress=False) for name, options in (
        ("default", FusionOptions()), ("authors", FusionOptions(levels=AUTHORS_LEVELS)),
        ("always", FusionOptions(level_one="always")))}
    default, authors, always = (fused[name] for name in ("default", "authors", "always"))
    assert len(default.points) > 1.04 * len(authors.points)
    extra_seen = []
    for view in ids:
        kept, kept_by_authors = default.masks[view].final, authors.masks[view].final
        assert not (kept_by_authors & ~kept).any()  # level 1 only adds
        assert not (kept & ~always.masks[view].final).any()
        extra = kept & ~kept_by_authors
        points = cameras[view].unproject(cameras[view].pixel_grid()[extra], truth[view][extra])
        extra_seen.append(views_seeing(points, [cameras[v] for v in ids], [truth[v] for v in ids]))
    seen = np.concatenate(extra_seen)
    # The ground truth's own visibility: most added points are seen by the reference and one other view.
    assert np.mean(seen == 2) > 0.75 and np.all(seen >= 1)
    # On exact depth maps a source rarely opposes (only where its bilinear sample straddles a depth edge).
    assert len(always.points) - len(default.points) < 0.01 * len(default.points)


# Views read as needed, points written as made ------------------------------------------------------
def test_lazy_views_and_a_streamed_cloud_give_the_same_points(tmp_path):
    """Inputs behind LazyViews (each view loaded a bounded number of times) and the points written to a
    PLY as each view makes them: the same cloud, point for point, as dicts and a cloud held in memory."""
    from aarmvs.io.ply import read_ply
    from aarmvs.pipeline.fusion import fuse as fuse_module
    from aarmvs.pipeline.fusion.views import LazyViews

    depths, confidences, cameras, images, pairs = plane_scene(7)
    held = fuse_scene(depths, confidences, cameras, images, pairs, progress=False)
    ids = list(depths)
    lazy = {name: LazyViews(ids, values.__getitem__) for name, values in
            (("depths", depths), ("confidences", confidences), ("images", images))}
    path = tmp_path / "fused.ply"
    small_cache = 3  # fewer than the 6 sources per view: sources are prepared again, nothing changes
    original, fuse_module.SOURCE_CACHE_VIEWS = fuse_module.SOURCE_CACHE_VIEWS, small_cache
    try:
        streamed = fuse_scene(lazy["depths"], lazy["confidences"], cameras, lazy["images"], pairs, progress=False,
                              output=path)
    finally:
        fuse_module.SOURCE_CACHE_VIEWS = original
    assert streamed.points is None and streamed.path == path and streamed.point_count == held.point_count == len(held.points)
    cloud = read_ply(path)
    assert np.array_equal(cloud.points, held.points) and np.array_equal(cloud.normals, held.normals)
    assert np.array_equal(cloud.colors, held.colors) and held.point_views.dtype == np.int32
    assert streamed.stats == held.stats
    assert all(np.array_equal(streamed.masks[v].final, held.masks[v].final) for v in ids)
    # Each depth map: once for the checks, once as a reference, and as a source whenever the cache had let it go.
    assert 2 * len(ids) <= lazy["depths"].loads <= 2 * len(ids) + 6 * len(ids)
    assert lazy["images"].loads == len(ids) and lazy["confidences"].loads == 2 * len(ids)


def test_a_streamed_fusion_that_fails_leaves_no_file(tmp_path):
    depths, confidences, cameras, images, pairs = plane_scene()
    low = {v: torch.full_like(d, 0.1) for v, d in depths.items()}
    with pytest.raises(AarmvsError, match="no points survived"):
        fuse_scene(depths, low, cameras, images, pairs, progress=False, output=tmp_path / "fused.ply")
    assert list(tmp_path.iterdir()) == []


def test_on_a_generated_scene_level_zero_keeps_what_one_other_view_sees_wrongly(tmp_path):
    """The largest class the recall analysis found: surface two views see, one of them with a wrong
    (and unconfident) depth there. Level 0 keeps the right view's pixels; the wrong ones stay out."""
    from aarmvs.io.images import read_image
    from aarmvs.io.pfm import read_pfm
    from aarmvs.io.scene import read_scene
    from aarmvs.synthetic.scene import SynthOptions, generate_scene, views_seeing

    root = generate_scene(tmp_path / "scene", options=SynthOptions(views=9, size=(160, 128), seed=1))
    scene = read_scene(root)
    ids = sorted(scene.views)
    cameras = {v: scene.views[v].camera for v in ids}
    truth = {v: np.asarray(read_pfm(root / "gt" / "depth" / f"{v:08d}.pfm"), dtype=np.float32) for v in ids}
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    broken = 4
    depths = {v: torch.from_numpy(np.ascontiguousarray(truth[v])) for v in ids}
    depths[broken] = depths[broken] * 0.8  # wrong everywhere, 20% too near: an occluder to the others
    confidences = {v: torch.ones_like(d) for v, d in depths.items()}
    confidences[broken] = torch.full_like(depths[broken], 0.35)  # passes the 0.3 test, not level 0's 0.5
    images = {v: read_image(scene.views[v].image_path) for v in ids}  # textured: level 0's texture test passes
    before = FusionOptions(levels=range(1, 11), level_one_factor=1.0)
    default, old = (fuse_scene(depths, confidences, cameras, images, pairs, options, progress=False)
                    for options in (FusionOptions(), before))
    # The broken view's points float where chance puts them on other surface, seldom.
    assert default.masks[broken].final.mean() < 0.01 and old.masks[broken].final.mean() < 0.01
    only, kept, kept_before = 0, 0, 0
    for view in (v for v in ids if v != broken):
        valid = truth[view] > 0
        points = cameras[view].unproject(cameras[view].pixel_grid()[valid], truth[view][valid])
        seers = views_seeing(points, [cameras[v] for v in ids], [truth[v] for v in ids])
        with_broken = views_seeing(points, [cameras[broken]], [truth[broken]])
        only_pair = np.zeros(valid.shape, dtype=bool)
        only_pair[valid] = (seers == 2) & (with_broken == 1)  # this view and the broken one
        assert not (old.masks[view].final & ~default.masks[view].final).any()  # levels 0 and 1 only add
        only += int(only_pair.sum())
        kept += int(default.masks[view].final[only_pair].sum())
        kept_before += int(old.masks[view].final[only_pair].sum())
    assert only > 500 and kept > 0.95 * only and kept_before < 0.05 * only
    # Where a reference image is uniform (a backdrop), level 0 keeps nothing: only the levels with
    # agreeing sources do. The left half of one view's image is blanked.
    view = next(v for v in ids if v != broken)
    blank = dict(images)
    blank[view] = images[view].copy()
    blank[view][:, : blank[view].shape[1] // 2] = 90
    untextured = fuse_scene(depths, confidences, cameras, blank, pairs, FusionOptions(), progress=False)
    left = np.zeros(truth[view].shape, dtype=bool)
    left[:, : left.shape[1] // 2 - 2] = True  # the 5x5 window's reach stays inside the blank part
    level_zero_only = default.masks[view].final & ~old.masks[view].final
    assert level_zero_only[left].sum() > 100
    assert (untextured.masks[view].final[left] == old.masks[view].final[left]).all()
    assert (untextured.masks[view].final[~left] >= default.masks[view].final[~left]).all()
