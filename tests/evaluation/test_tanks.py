"""Tanks and Temples evaluation: crop volume, alignment, voxel grid and F-score on generated clouds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.evaluation.options import SCENE_TAU, TanksOptions
from aarmvs.evaluation.tanks import (
    CropVolume,
    curve_distances,
    evaluate_tanks,
    load_alignment,
    point_in_polygon,
    transform_points,
)


def plane_grid(count: int, spacing: float) -> np.ndarray:
    coordinates = np.arange(count) * spacing
    x, y = np.meshgrid(coordinates, coordinates, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)


def write_crop(path, polygon_xy, z_range, axis="Z"):
    polygon = [[x, y, 0.0] for x, y in polygon_xy]
    path.write_text(json.dumps({
        "axis_max": z_range[1], "axis_min": z_range[0], "bounding_polygon": polygon,
        "class_name": "SelectionPolygonVolume", "orthogonal_axis": axis, "version_major": 1, "version_minor": 0,
    }))
    return path


def test_known_sideways_shift_without_downsampling():
    gt = plane_grid(101, 0.01)
    pred = gt + [0.2, 0.0, 0.0]  # 81 of 101 columns overlap; 5 more per side within tau
    result = evaluate_tanks(pred, gt, TanksOptions(tau=0.055, voxel_factor=0.0))
    assert result.scores.precision == pytest.approx(86 / 101)
    assert result.scores.recall == pytest.approx(86 / 101)
    assert result.scores.fscore == pytest.approx(86 / 101)
    # The curve at tau is the precision itself; at 5 tau it covers columns up to 0.275 away.
    index_tau = np.argmin(np.abs(result.curve_distances - 0.055))
    assert result.precision_curve[index_tau] == pytest.approx(86 / 101)
    assert result.precision_curve[-1] == pytest.approx(1.0)


def test_shift_along_the_normal_with_the_benchmark_downsampling():
    gt = plane_grid(201, 0.005)
    tau = 0.02
    same = evaluate_tanks(gt, gt, TanksOptions(tau=tau))
    assert same.scores.fscore == 1.0
    lifted = evaluate_tanks(gt + [0, 0, 2 * tau], gt, TanksOptions(tau=tau))
    assert lifted.scores.fscore == 0.0
    below = lifted.curve_distances <= 2 * tau * 0.999
    assert np.all(lifted.precision_curve[below] == 0.0)
    assert np.all(lifted.precision_curve[lifted.curve_distances > 2 * tau * 1.001] == 1.0)
    # Downsampled at tau / 2 = 0.01: 101 x 101 voxels of 2 x 2 (edges: 1) grid points each.
    assert len(same.gt_points) == 101 * 101


def test_crop_volume_keeps_the_prism(tmp_path):
    crop = CropVolume.from_json(write_crop(tmp_path / "crop.json", [(0, 0), (1, 0), (1, 1), (0, 1)], (-0.5, 0.5)))
    points = np.array([[0.5, 0.5, 0.0], [1.5, 0.5, 0.0], [0.5, 0.5, 0.6], [0.9, 0.1, -0.5], [-0.1, 0.5, 0.0]])
    assert crop.contains(points).tolist() == [True, False, False, True, False]
    # A triangle in the x-z plane with y as the height axis.
    triangle = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    assert point_in_polygon(np.array([[0.5, 0.5], [1.5, 1.5]]), triangle).tolist() == [True, False]


def test_crop_removes_far_ground_truth_so_recall_is_full(tmp_path):
    gt = plane_grid(51, 0.02)
    far = plane_grid(10, 0.02) + [5.0, 5.0, 0.0]  # ground truth the prediction does not cover
    square = [(-0.1, -0.1), (1.1, -0.1), (1.1, 1.1), (-0.1, 1.1)]
    crop = CropVolume.from_json(write_crop(tmp_path / "crop.json", square, (-1, 1)))
    options = TanksOptions(tau=0.01, voxel_factor=0.0)
    uncropped = evaluate_tanks(gt, np.concatenate([gt, far]), options)
    cropped = evaluate_tanks(gt, np.concatenate([gt, far]), options, crop=crop)
    assert uncropped.scores.recall == pytest.approx(len(gt) / (len(gt) + len(far)))
    assert cropped.scores.recall == 1.0 and cropped.scores.precision == 1.0


def test_alignment_file_is_applied_to_the_prediction(tmp_path):
    gt = plane_grid(41, 0.025)
    angle = 0.3
    rotation = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, [1.0, -2.0, 0.5]
    # The prediction lives in another frame: transform maps it onto the ground truth.
    pred = (gt - transform[:3, 3]) @ rotation
    np.savetxt(tmp_path / "align.txt", transform)
    loaded = load_alignment(tmp_path / "align.txt")
    np.testing.assert_allclose(transform_points(pred, loaded), gt, atol=1e-12)
    options = TanksOptions(tau=0.01, voxel_factor=0.0)
    assert evaluate_tanks(pred, gt, options, alignment=loaded).scores.fscore == 1.0
    assert evaluate_tanks(pred, gt, options).scores.fscore == 0.0


def test_bad_inputs_name_the_file(tmp_path):
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(AarmvsError, match="bad.txt.*16"):
        load_alignment(tmp_path / "bad.txt")
    (tmp_path / "crop.json").write_text(json.dumps({"axis_min": 0, "axis_max": 1}))
    with pytest.raises(AarmvsError, match="crop.json.*orthogonal_axis"):
        CropVolume.from_json(tmp_path / "crop.json")
    with pytest.raises(AarmvsError, match="tau"):
        TanksOptions(tau=-1).validate()


def test_curve_runs_to_five_tau_and_known_scene_thresholds():
    distances = curve_distances(TanksOptions(tau=0.01))
    assert len(distances) == 500
    assert distances[0] == pytest.approx(1e-4) and distances[-1] == pytest.approx(0.05)
    assert SCENE_TAU["Ignatius"] == 0.003 and SCENE_TAU["Courthouse"] == 0.025
