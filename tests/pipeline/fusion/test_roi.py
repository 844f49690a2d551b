"""The region of interest: a robust oriented box of sparse points, its files, and fusion inside it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.pipeline.fusion.fuse import fuse_scene
from aarmvs.pipeline.fusion.roi import (
    MARGIN,
    RegionOfInterest,
    auto_roi,
    box_of_points,
    read_roi,
    resolve_roi,
)
from aarmvs.pipeline.run.options import check_roi_choice
from tests.analytic_scenes import arc_cameras, as_tensor, plane_depth

pytestmark = pytest.mark.usefixtures("single_thread")


def rotation(angle_degrees: float) -> np.ndarray:
    """A rotation about the axis (1, 1, 1)."""
    axis = np.ones(3) / np.sqrt(3.0)
    angle = np.radians(angle_degrees)
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def object_and_floaters(seed: int = 0):
    """20,000 points filling a rotated 400 x 200 x 100 box at (10, -20, 600), and 1% far floaters."""
    rng = np.random.default_rng(seed)
    axes = rotation(30.0)
    half = np.array([200.0, 100.0, 50.0])
    centre = np.array([10.0, -20.0, 600.0])
    inside = centre + (rng.uniform(-1, 1, (20_000, 3)) * half) @ axes
    floaters = centre + rng.normal(0, 1, (200, 3)) * 2000.0
    return inside, floaters, axes, half, centre


def test_the_box_of_sparse_points_follows_the_object_and_leaves_the_floaters_out():
    inside, floaters, axes, half, centre = object_and_floaters()
    roi = box_of_points(np.concatenate([inside, floaters]), "test points")
    assert np.allclose(np.abs(roi.axes @ axes.T), np.eye(3), atol=0.02)  # the object's own axes (up to sign)
    assert np.allclose(roi.axes @ roi.axes.T, np.eye(3)) and np.linalg.det(roi.axes) > 0
    order = np.argmax(np.abs(roi.axes @ axes.T), axis=1)
    # The 1st to 99th percentile of a uniform side is 98% of it; the margin widens each side by 10% of that.
    expected = half[order] * 0.98 * (1 + 2 * MARGIN)
    assert np.allclose(roi.half_size, expected, rtol=0.02), (roi.half_size, expected)
    assert np.linalg.norm(roi.center - centre) < 5.0
    assert roi.contains(inside).all()
    assert roi.contains(floaters).mean() < 0.01
    assert "400" not in roi.describe() and "from test points" in roi.describe()


def test_the_tensor_test_equals_the_plain_one():
    inside, floaters, *_ = object_and_floaters(1)
    points = np.concatenate([inside, floaters])
    roi = box_of_points(inside, "object")
    near_faces = roi.center + (np.random.default_rng(2).uniform(-1.02, 1.02, (5000, 3)) * roi.half_size) @ roi.axes
    for sample in (points, near_faces):
        plain = roi.contains(sample)
        fast = roi.contains_tensor(torch.from_numpy(sample.astype(np.float32))).numpy()
        assert 0 < plain.sum() < len(plain)
        agree = (plain == fast).mean()
        assert agree > 0.999, agree  # float32 rounding can move a point on a face


def test_a_written_box_reads_back_and_bad_files_are_named(tmp_path):
    roi = box_of_points(object_and_floaters()[0], "object")
    path = tmp_path / "roi.json"
    path.write_text(json.dumps(roi.to_dict()))
    again = read_roi(path)
    assert np.allclose(again.center, roi.center) and np.allclose(again.axes, roi.axes)
    assert np.allclose(again.half_size, roi.half_size) and "object" in again.source
    assert resolve_roi(str(path), tmp_path).half_size.tolist() == again.half_size.tolist()
    assert resolve_roi("none", tmp_path) is None

    bad = {
        "not json": "{",
        "a list": "[1, 2]",
        "no centre": json.dumps({"axes": np.eye(3).tolist(), "half_size": [1, 1, 1]}),
        "skew axes": json.dumps({"center": [0, 0, 0], "axes": [[1, 0, 0], [1, 1, 0], [0, 0, 1]], "half_size": [1, 1, 1]}),
        "flat": json.dumps({"center": [0, 0, 0], "axes": np.eye(3).tolist(), "half_size": [1, 0, 1]}),
        "nan": json.dumps({"center": [0, float("nan"), 0], "axes": np.eye(3).tolist(), "half_size": [1, 1, 1]}),
    }
    for name, text in bad.items():
        path.write_text(text)
        with pytest.raises(AarmvsError, match="roi.json") as caught:
            read_roi(path)
        assert "\n" not in str(caught.value), name
    with pytest.raises(AarmvsError, match="missing.json: --roi: no such file"):
        check_roi_choice(str(tmp_path / "missing.json"))
    check_roi_choice("auto")
    with pytest.raises(AarmvsError, match="too few"):
        box_of_points(np.zeros((5, 3)), "five points")


def test_a_ply_of_points_gives_its_box(tmp_path):
    from aarmvs.io.ply import write_ply

    inside, *_ = object_and_floaters()
    write_ply(tmp_path / "object.ply", inside.astype(np.float32))
    roi = read_roi(tmp_path / "object.ply")
    assert roi.contains(inside).all() and "object.ply" in roi.source


def test_auto_takes_the_points_seen_by_three_photos_of_the_scene_model(tmp_path):
    pytest.importorskip("pycolmap")
    from aarmvs.io.importers.colmap import ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, write_model

    assert auto_roi(tmp_path) is None  # a calibrated scene without sparse points: no region
    inside, floaters, *_ = object_and_floaters()
    inside = inside[:2000]
    cameras = {1: ColmapCamera(1, "PINHOLE", 640, 480, np.array([500.0, 500.0, 320.0, 240.0]))}
    count = len(inside) + len(floaters)
    images = {i: ColmapImage(i, np.array([1.0, 0, 0, 0]), np.zeros(3), 1, f"{i:06d}.png",
                             np.zeros((count, 2)), np.full(count, -1, np.int64)) for i in (1, 2, 3)}
    points = {}
    for n, xyz in enumerate(np.concatenate([inside, floaters])):
        seen = (1, 2, 3) if n < len(inside) else (1, 2)  # the floaters are two-view points
        for image_id in seen:
            images[image_id].point3d_ids[n] = n + 1
        points[n + 1] = ColmapPoint(n + 1, xyz, np.zeros(3, np.uint8), 0.5, np.array(seen), np.full(len(seen), n))
    write_model(tmp_path / "sparse", ColmapModel(cameras, images, points))
    roi = auto_roi(tmp_path)
    assert roi is not None and f"{len(inside)} sparse points" in roi.source
    assert roi.contains(inside).all()
    assert np.all(roi.half_size < [250, 130, 70])  # the floaters did not stretch it

    (tmp_path / "roi.json").write_text(json.dumps(RegionOfInterest(np.zeros(3), np.eye(3), np.ones(3)).to_dict()))
    assert auto_roi(tmp_path).half_size.tolist() == [1.0, 1.0, 1.0]  # the scene's own box comes first


def test_fusion_keeps_exactly_the_points_inside_the_box():
    cameras = dict(enumerate(arc_cameras(4)))
    depths = {v: as_tensor(plane_depth(c)) for v, c in cameras.items()}
    pairs = {v: [s for s in cameras if s != v] for v in cameras}
    everything = fuse_scene(depths, None, cameras, None, pairs)
    left = box_of_points(everything.points, "all points")
    left = RegionOfInterest(left.center - 0.5 * left.half_size[0] * left.axes[0], left.axes,
                            left.half_size * np.array([0.5, 1.0, 1.0]), "half")
    cropped = fuse_scene(depths, None, cameras, None, pairs, roi=left)
    expected = left.contains(everything.points)
    assert 0.3 < expected.mean() < 0.7
    assert np.array_equal(cropped.points, everything.points[expected])
    assert np.array_equal(cropped.normals, everything.normals[expected])
    for view in cameras:
        stats, full = cropped.stats[view], everything.stats[view]
        assert stats.final + stats.outside_roi == full.final and stats.final == cropped.masks[view].final.sum()
    assert sum(s.outside_roi for s in cropped.stats.values()) == (~expected).sum()


def test_library_fusion_draws_no_progress_unless_asked(capsys):
    cameras = dict(enumerate(arc_cameras(2)))
    depths = {v: as_tensor(plane_depth(c)) for v, c in cameras.items()}
    pairs = {0: [1], 1: [0]}
    fuse_scene(depths, None, cameras, None, pairs)
    assert capsys.readouterr().err == ""
    fuse_scene(depths, None, cameras, None, pairs, progress=True)
    assert "fusion" in capsys.readouterr().err
