"""Depth-map metrics on constructed maps whose errors are set pixel by pixel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.evaluation.depth import (
    depth_metrics,
    evaluate_depth_maps,
    match_depth_views,
    resample_nearest,
)
from aarmvs.evaluation.options import DepthMetricOptions
from aarmvs.io.images import write_image
from aarmvs.io.pfm import write_pfm


def constructed_view() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GT 500 mm everywhere on a 10x10 map; errors 1, 3, 6, 10 mm on blocks; holes and a mask."""
    gt = np.full((10, 10), 500.0, dtype=np.float32)
    gt[0, :] = 0.0  # no ground truth on row 0 (10 pixels)
    mask = np.ones((10, 10), dtype=bool)
    mask[1, :] = False  # masked out: row 1 (10 pixels)
    pred = gt.copy()
    pred[2:4, :] += 1.0  # 20 px, error 1
    pred[4:6, :] += 3.0  # 20 px, error 3
    pred[6, :] -= 6.0  # 10 px, error 6
    pred[7, :] += 10.0  # 10 px, error 10
    pred[8, :5] = 0.0  # 5 px without prediction
    pred[8, 5:] = np.nan  # 5 px without prediction
    pred[0, :] = 123.0  # predictions without GT do not count
    return pred, gt, mask  # row 9: 10 px exact


def test_metrics_of_a_constructed_view():
    pred, gt, mask = constructed_view()
    metrics = depth_metrics(pred, gt, mask)
    errors = np.array([1.0] * 20 + [3.0] * 20 + [6.0] * 10 + [10.0] * 10 + [0.0] * 10)
    assert metrics.gt_pixels == 80 and metrics.evaluated_pixels == 70
    assert metrics.completeness == pytest.approx(70 / 80)
    assert metrics.mean_abs_error == pytest.approx(errors.mean(), rel=1e-6)
    assert metrics.median_abs_error == pytest.approx(np.median(errors))
    assert metrics.rmse == pytest.approx(math.sqrt(np.mean(errors**2)), rel=1e-6)
    assert metrics.abs_within == pytest.approx({2.0: 30 / 70, 4.0: 50 / 70, 8.0: 60 / 70})
    # Relative to 500 mm: 1 % = 5 mm, 2 % = 10 mm (inclusive).
    assert metrics.rel_within == pytest.approx({0.01: 50 / 70, 0.02: 70 / 70})
    flat = metrics.to_dict()
    assert flat["abs_within_2"] == pytest.approx(30 / 70) and flat["rel_within_1pct"] == pytest.approx(50 / 70)


def test_no_mask_and_empty_views():
    pred, gt, _ = constructed_view()
    assert depth_metrics(pred, gt).gt_pixels == 90
    empty = depth_metrics(np.zeros_like(gt), gt)
    assert empty.completeness == 0.0 and math.isnan(empty.mean_abs_error)
    with pytest.raises(AarmvsError, match="differ in size"):
        depth_metrics(pred[:5], gt)
    with pytest.raises(AarmvsError, match="abs_thresholds"):
        DepthMetricOptions(abs_thresholds=(2.0, -1.0)).validate()


def test_validate_returns_a_normalised_copy_and_changes_nothing():
    given = DepthMetricOptions(abs_thresholds=[2, 4], rel_thresholds=[0.01])
    checked = given.validate()
    assert checked.abs_thresholds == (2.0, 4.0) and checked.rel_thresholds == (0.01,)
    assert given.abs_thresholds == [2, 4] and given.rel_thresholds == [0.01]


def test_nearest_resampling_on_pixel_centres():
    """``size`` is (width, height), as everywhere: a 2x3 (H, W) map to 6x4 and back."""
    small = np.arange(6, dtype=np.float32).reshape(2, 3)
    up = resample_nearest(small, (6, 4))
    np.testing.assert_array_equal(up, np.kron(small, np.ones((2, 2))))
    down = resample_nearest(up, (3, 2))
    np.testing.assert_array_equal(down, small)
    big = np.arange(16, dtype=np.float32).reshape(4, 4)
    np.testing.assert_array_equal(resample_nearest(big, (2, 2)), big[1::2, 1::2])
    np.testing.assert_array_equal(resample_nearest(big, (8, 8))[::2, ::2], big)
    assert resample_nearest(small, (4, 2)).shape == (2, 4)


def write_views(tmp_path, scale: int = 1):
    """Three views: GT/mask at 10x10, predictions at 10/scale resolution (PFM)."""
    pred_dir, gt_dir, mask_dir = tmp_path / "pred", tmp_path / "gt", tmp_path / "mask"
    for folder in (pred_dir, gt_dir, mask_dir):
        folder.mkdir()
    pred, gt, mask = constructed_view()
    for view in range(3):
        write_pfm(gt_dir / f"{view:08d}.pfm", gt)
        write_image(mask_dir / f"{view:08d}.png", np.repeat((mask * 255).astype(np.uint8)[..., None], 3, axis=2))
        shown = pred if view != 2 else gt  # view 2 is perfect
        write_pfm(pred_dir / f"{view:08d}.pfm", np.ascontiguousarray(shown[::scale, ::scale]))
    return pred_dir, gt_dir, mask_dir


def test_folders_are_matched_and_pooled(tmp_path):
    pred_dir, gt_dir, mask_dir = write_views(tmp_path)
    evaluation = evaluate_depth_maps(pred_dir, gt_dir, mask_dir)
    assert [view.view.name for view in evaluation.views] == ["00000000", "00000001", "00000002"]
    assert evaluation.views[2].metrics.mean_abs_error == 0.0
    # Pooled over the three views: 2 x 70 evaluated pixels with errors, 70 (view 2) + 10 of view 0/1 exact.
    errors = np.array(([1.0] * 20 + [3.0] * 20 + [6.0] * 10 + [10.0] * 10 + [0.0] * 10) * 2 + [0.0] * 80)
    assert evaluation.scene.evaluated_pixels == len(errors)
    assert evaluation.scene.completeness == pytest.approx(len(errors) / 240)
    assert evaluation.scene.mean_abs_error == pytest.approx(errors.mean(), rel=1e-6)
    assert evaluation.scene.median_abs_error == pytest.approx(np.median(errors))
    assert evaluation.to_dict()["resampled_views"] == []


def test_lower_resolution_predictions_are_resampled_and_flagged(tmp_path):
    pred_dir, gt_dir, mask_dir = write_views(tmp_path, scale=2)
    evaluation = evaluate_depth_maps(pred_dir, gt_dir, mask_dir)
    assert evaluation.to_dict()["resampled_views"] == ["00000000", "00000001", "00000002"]
    view = evaluation.views[0]
    assert view.pred_size == (5, 5) and view.gt_size == (10, 10)
    # Nearest neighbour: GT rows 2k and 2k+1 take prediction row k = full-resolution row 2k.
    pred, gt, mask = constructed_view()
    expected = depth_metrics(np.repeat(np.repeat(pred[::2, ::2], 2, 0), 2, 1), gt, mask)
    assert view.metrics == expected


def test_missing_predictions_and_masks_are_errors(tmp_path):
    pred_dir, gt_dir, mask_dir = write_views(tmp_path)
    (pred_dir / "00000001.pfm").unlink()
    with pytest.raises(AarmvsError, match="00000001.pfm"):
        match_depth_views(pred_dir, gt_dir)
    (mask_dir / "00000002.png").unlink()
    write_pfm(pred_dir / "00000001.pfm", np.ones((10, 10), np.float32))
    with pytest.raises(AarmvsError, match="no mask"):
        match_depth_views(pred_dir, gt_dir, mask_dir)
    with pytest.raises(AarmvsError, match="folder not found"):
        match_depth_views(tmp_path / "nowhere", gt_dir)


def test_own_names_win_and_hidden_or_foreign_files_are_ignored(tmp_path):
    """A hidden stray (another tool's temporary) or a foreign name with a view's number does not stop a run;
    two foreign names for one view, with none of the tool's own, still do."""
    pred_dir, gt_dir, _ = write_views(tmp_path)
    write_pfm(pred_dir / ".00000001.ab12cd.tmp.pfm", np.zeros((10, 10), np.float32))
    write_pfm(pred_dir / "00000001_old.pfm", np.zeros((10, 10), np.float32))
    views = match_depth_views(pred_dir, gt_dir)
    assert [view.pred_path.name for view in views] == ["00000000.pfm", "00000001.pfm", "00000002.pfm"]
    (pred_dir / "00000001.pfm").rename(pred_dir / "view1.pfm")
    with pytest.raises(AarmvsError, match="two files match view 1"):
        match_depth_views(pred_dir, gt_dir)
