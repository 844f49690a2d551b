"""The DTU protocol on a hand-made scan: ObsMask/Plane .mat files written by scipy, numbers worked out here."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.io import savemat

from aarmvs.errors import AarmvsError
from aarmvs.evaluation.options import DtuOptions
from aarmvs.evaluation.dtu import (
    above_plane,
    evaluate_dtu,
    in_search_blocks,
    load_observation_mask,
    load_plane,
    matlab_round,
)


def grid_xy(z: float) -> np.ndarray:
    """The 36 points (x, y, z) for x, y in 1..6."""
    x, y = np.meshgrid(np.arange(1.0, 7.0), np.arange(1.0, 7.0), indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(36, z)], axis=1)


@pytest.fixture()
def dtu_files(tmp_path):
    """Res 1 mm, BB [0, 40]^3, a 41^3 mask observed except for voxels with x index >= 8; plane z = 1."""
    mask = np.ones((41, 41, 41), dtype=bool)
    mask[8:, :, :] = False
    savemat(tmp_path / "ObsMask1_10.mat", {"ObsMask": mask, "BB": np.array([[0.0, 0, 0], [40, 40, 40]]), "Res": 1.0})
    savemat(tmp_path / "Plane1.mat", {"P": np.array([[0.0], [0.0], [1.0], [-1.0]])})
    return tmp_path / "ObsMask1_10.mat", tmp_path / "Plane1.mat"


def scan_clouds() -> tuple[np.ndarray, np.ndarray]:
    gt = np.concatenate([
        grid_xy(2.0),  # above the plane z = 1
        grid_xy(0.5),  # below it: not used for completeness, but a target for accuracy
        [[6.0, 6.0, 12.0]],  # above: nearest prediction (6, 6, 2.3) at 9.7
        [[20.0, 20.0, 10.0]],  # above: nothing within 20 mm -> discarded
        [[-1.0, 3.0, 3.0]],  # above but left of BB: outside MATLAB's search blocks -> unused
    ])
    pred = np.concatenate([
        grid_xy(2.3),  # 0.3 above the GT grid
        [[4.0, 4.0, 2.3], [4.0, 4.0, 2.3]],  # duplicates: thinned away
        [[9.0, 5.0, 2.0]],  # x voxel 9 is not observed: not in the accuracy
        [[5.0, 9.0, 2.0]],  # y voxel 9 is observed (axis order check): 3.0 from GT (5, 6, 2)
        [[3.0, 3.0, 39.0]],  # in the mask, 27.3 from the nearest GT: discarded (>= 20)
        [[2.0, 2.0, -0.4]],  # in the mask (rounds to voxel 0) but below BB: MATLAB gives it no distance
        [[1.0, 6.0, 0.9]],  # 0.4 above the GT point (1, 6, 0.5)
    ])
    return pred, gt


def test_constructed_scan_gives_the_worked_out_numbers(dtu_files):
    mask_path, plane_path = dtu_files
    pred, gt = scan_clouds()
    result = evaluate_dtu(pred, gt, load_observation_mask(mask_path), load_plane(plane_path))
    expected_accuracy = (36 * 0.3 + 3.0 + 0.4) / 38
    expected_completeness = (36 * 0.3 + 9.7) / 37
    assert result.accuracy.mean == pytest.approx(expected_accuracy, rel=1e-9)
    assert result.completeness.mean == pytest.approx(expected_completeness, rel=1e-9)
    assert result.overall == pytest.approx((expected_accuracy + expected_completeness) / 2, rel=1e-9)
    assert result.accuracy.median == pytest.approx(0.3) and result.completeness.median == pytest.approx(0.3)
    numbers = result.to_dict()
    assert numbers["pred_points_input"] == len(pred)
    assert numbers["pred_points_thinned"] == len(pred) - 2
    assert numbers["pred_points_in_mask"] == len(pred) - 2 - 1  # all but the x = 9 point
    assert numbers["pred_points_used"] == 38
    assert numbers["gt_points_above_plane"] == 36 + 3
    assert numbers["gt_points_used"] == 37


def test_results_repeat_for_a_seed_and_the_thinning_distance_matters(dtu_files):
    mask, plane = load_observation_mask(dtu_files[0]), load_plane(dtu_files[1])
    pred, gt = scan_clouds()
    first = evaluate_dtu(pred, gt, mask, plane, DtuOptions(seed=5))
    second = evaluate_dtu(pred, gt, mask, plane, DtuOptions(seed=5))
    np.testing.assert_array_equal(first.pred_points, second.pred_points)
    # Thinning at 1.0 mm keeps one of every pair of grid neighbours (spacing 1.0, inclusive).
    coarse = evaluate_dtu(pred, gt, mask, plane, DtuOptions(thin_distance=1.0))
    assert len(coarse.pred_points) < len(first.pred_points)


def test_matlab_rounding_search_blocks_and_plane_side():
    np.testing.assert_array_equal(matlab_round(np.array([-1.5, -0.5, 0.5, 1.5, 2.5, 2.4])), [-2, -1, 1, 2, 3, 2])
    bbox = np.array([[0.0, 0, 0], [100.0, 10, 10]])
    # floor(100 / 60) + 1 = 2 blocks along x: [0, 120); one along y and z: [0, 60).
    points = np.array([[119.9, 5, 5], [120.0, 5, 5], [5, 59.9, 5], [5, 60.0, 5], [-1e-9, 5, 5]])
    assert in_search_blocks(points, bbox, 60.0).tolist() == [True, False, True, False, False]
    assert above_plane(np.array([[0, 0, 2.0], [0, 0, 0.5], [0, 0, 1.0]]), np.array([0, 0, 1.0, -1])).tolist() == [
        True, False, False,
    ]


def test_bad_mat_files_name_the_file(tmp_path):
    savemat(tmp_path / "NoBB.mat", {"ObsMask": np.ones((2, 2, 2), bool), "Res": 1.0})
    with pytest.raises(AarmvsError, match="NoBB.mat.*BB"):
        load_observation_mask(tmp_path / "NoBB.mat")
    savemat(tmp_path / "Plane3.mat", {"P": np.array([1.0, 2.0, 3.0])})
    with pytest.raises(AarmvsError, match="Plane3.mat.*4 numbers"):
        load_plane(tmp_path / "Plane3.mat")
    (tmp_path / "junk.mat").write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(AarmvsError, match="junk.mat"):
        load_plane(tmp_path / "junk.mat")
    with pytest.raises(AarmvsError, match="missing.mat: file not found"):
        load_plane(tmp_path / "missing.mat")


def test_options_are_validated():
    with pytest.raises(AarmvsError, match="thin_distance"):
        DtuOptions(thin_distance=0).validate()
    with pytest.raises(AarmvsError, match="block_size"):
        DtuOptions(block_size=10.0).validate()
