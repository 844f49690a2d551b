"""Point-cloud metrics on generated clouds whose distances are known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from aarmvs.errors import AarmvsError
from aarmvs.evaluation.pointcloud import (
    accuracy_completeness,
    cumulative_curve,
    inside_box,
    nearest_distances,
    precision_recall_fscore,
    thin_points,
    voxel_downsample,
)


def plane_grid(count: int, spacing: float, z: float = 0.0) -> np.ndarray:
    """A square grid of ``count x count`` points on the plane ``z`` with corner at the origin."""
    coordinates = np.arange(count) * spacing
    x, y = np.meshgrid(coordinates, coordinates, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def sphere_points(count: int, radius: float, centre: tuple[float, float, float]) -> np.ndarray:
    """Fibonacci-sphere points (near-uniform) on a sphere."""
    index = np.arange(count) + 0.5
    polar = np.arccos(1 - 2 * index / count)
    azimuth = math.pi * (1 + 5**0.5) * index
    unit = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1)
    return radius * unit + np.asarray(centre)


def planes_and_sphere() -> np.ndarray:
    planes = [plane_grid(150, 0.01), plane_grid(100, 0.01, z=0.5)]
    return np.concatenate(planes + [sphere_points(20000, 0.3, (0.7, 0.7, 1.2))])


def test_cloud_against_itself_has_zero_accuracy_and_completeness():
    cloud = planes_and_sphere()
    result = accuracy_completeness(cloud, cloud, max_dist=0.2)
    assert result.accuracy.mean == 0.0 and result.completeness.mean == 0.0
    assert result.overall == 0.0
    assert result.accuracy.used == len(cloud) and result.completeness.used == len(cloud)
    scores = precision_recall_fscore(cloud, cloud, threshold=1e-3)
    assert (scores.precision, scores.recall, scores.fscore) == (1.0, 1.0, 1.0)


def test_normal_noise_gives_accuracy_sigma_sqrt_two_over_pi():
    spacing, sigma = 0.002, 0.02
    gt = plane_grid(501, spacing)  # the plane z = 0 over [0, 1]^2
    rng = np.random.default_rng(1)
    lateral = rng.uniform(0.2, 0.8, size=(30000, 2))
    pred = np.column_stack([lateral, rng.normal(0.0, sigma, size=len(lateral))])
    result = accuracy_completeness(pred, gt)
    expected = sigma * math.sqrt(2 / math.pi)
    assert abs(result.accuracy.mean - expected) < 0.05 * expected
    # The median of |N(0, sigma)| is sigma * 0.6745 (the 75 % quantile of the normal).
    assert abs(result.accuracy.median - 0.6745 * sigma) < 0.05 * 0.6745 * sigma


def test_half_cloud_loses_the_expected_completeness():
    spacing = 0.01
    gt = plane_grid(101, spacing)  # x, y in {0, 0.01, ..., 1}
    half = gt[gt[:, 0] <= 0.5]
    # Every GT point right of x = 0.5 is nearest to the grid point at x = 0.5 on its own row.
    gaps = np.maximum(gt[:, 0] - 0.5, 0.0)
    result = accuracy_completeness(half, gt)
    assert result.accuracy.mean == 0.0
    assert result.completeness.mean == pytest.approx(gaps.mean(), rel=1e-12)
    assert result.completeness.median == pytest.approx(np.median(gaps), abs=1e-12)
    # With a cut-off the larger gaps are discarded, not clipped.
    cut = accuracy_completeness(half, gt, max_dist=0.2)
    kept = gaps[gaps < 0.2 - 1e-9]
    assert cut.completeness.used == len(kept)
    assert cut.completeness.mean == pytest.approx(kept.mean(), rel=1e-9)
    # Recall at a threshold counts the GT points closer than it: x <= 0.5 + 0.045.
    scores = precision_recall_fscore(half, gt, threshold=0.045)
    assert scores.precision == 1.0
    assert scores.recall == pytest.approx(np.count_nonzero(gt[:, 0] < 0.545) / len(gt))


def test_fscore_of_a_known_shift():
    spacing = 0.01
    gt = plane_grid(101, spacing)
    # Along the normal: every distance is the shift.
    lifted = gt + [0.0, 0.0, 0.003]
    assert precision_recall_fscore(lifted, gt, 0.005).fscore == 1.0
    assert precision_recall_fscore(lifted, gt, 0.002).fscore == 0.0
    # Sideways by 20 columns: 81 columns overlap, 5 more lie within tau = 0.055 on each side.
    shifted = gt + [0.2, 0.0, 0.0]
    scores = precision_recall_fscore(shifted, gt, 0.055)
    assert scores.precision == pytest.approx(86 / 101)
    assert scores.recall == pytest.approx(86 / 101)
    assert scores.fscore == pytest.approx(86 / 101)


def test_fscore_is_zero_when_nothing_matches_and_threshold_must_be_positive():
    gt = plane_grid(10, 0.1)
    assert precision_recall_fscore(gt + 5.0, gt, 0.1).fscore == 0.0
    with pytest.raises(AarmvsError):
        precision_recall_fscore(gt, gt, 0.0)


def test_bounding_box_limits_both_directions():
    gt = plane_grid(101, 0.01)
    pred = np.concatenate([gt, [[5.0, 5.0, 0.0]]])  # an outlier outside the box
    box = (np.array([-0.1, -0.1, -0.1]), np.array([1.1, 1.1, 0.1]))
    assert accuracy_completeness(pred, gt, bbox=box).accuracy.mean == 0.0
    assert accuracy_completeness(pred, gt).accuracy.mean > 0.0
    assert inside_box(pred, *box).sum() == len(gt)


def test_nearest_distances_with_a_bound_and_empty_inputs():
    target = np.zeros((1, 3))
    sources = np.array([[0.5, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    assert nearest_distances(sources, target).tolist() == [0.5, 1.0, 2.0]
    bounded = nearest_distances(sources, target, max_distance=1.0)
    assert bounded[0] == 0.5 and np.isinf(bounded[1:]).all()
    assert np.isinf(nearest_distances(sources, np.zeros((0, 3)))).all()
    assert nearest_distances(np.zeros((0, 3)), target).shape == (0,)
    with pytest.raises(AarmvsError):
        nearest_distances(np.zeros((3, 2)), target)


def _sequential_greedy(points: np.ndarray, radius: float, order: np.ndarray) -> np.ndarray:
    """reducePts_haa written plainly: visit in order, a kept point removes its neighbours."""
    tree = cKDTree(points)
    keep = np.ones(len(points), dtype=bool)
    for index in order:
        if keep[index]:
            keep[tree.query_ball_point(points[index], radius)] = False
            keep[index] = True
    return np.flatnonzero(keep)


def test_thinning_equals_the_sequential_greedy_reduction():
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 1, size=(3000, 3)) * [1, 1, 0.05]
    points = np.concatenate([points, points[:200]])  # exact duplicates
    radius, seed = 0.03, 11
    kept = thin_points(points, radius, seed)
    order = np.random.default_rng(seed).permutation(len(points))
    np.testing.assert_array_equal(kept, _sequential_greedy(points, radius, order))
    # No two kept points within the radius; every dropped point has a kept one within it.
    thinned = points[kept]
    assert len(cKDTree(thinned).query_pairs(radius)) == 0
    dropped = np.setdiff1d(np.arange(len(points)), kept)
    assert (nearest_distances(points[dropped], thinned) <= radius).all()
    np.testing.assert_array_equal(kept, thin_points(points, radius, seed))  # repeatable


def test_thinning_keeps_sparse_clouds_whole():
    points = plane_grid(20, 0.5)
    np.testing.assert_array_equal(thin_points(points, 0.2, seed=0), np.arange(len(points)))


def test_voxel_downsample_averages_points_and_colours_per_voxel():
    points = np.array([[0.0, 0, 0], [0.2, 0, 0], [1.0, 0, 0], [1.1, 0.1, 0]])
    colors = np.array([[0, 0, 0], [100, 50, 10], [255, 255, 255], [255, 255, 254]], dtype=np.uint8)
    # Grid origin: min - 0.5 voxel = -0.25; voxels [-0.25, 0.25), ..., [0.75, 1.25).
    centres, mean_colors = voxel_downsample(points, 0.5, colors)
    np.testing.assert_allclose(centres, [[0.1, 0, 0], [1.05, 0.05, 0]])
    np.testing.assert_array_equal(mean_colors, [[50, 25, 5], [255, 255, 254]])
    assert mean_colors.dtype == np.uint8
    dense = plane_grid(100, 0.01)
    reduced, _ = voxel_downsample(dense, 0.1)
    assert len(reduced) == 11 * 11  # origin -0.05: 11 voxels per axis over [-0.05, 1.05)


def test_cumulative_curve_is_the_share_strictly_below():
    distances = np.array([0.0, 0.1, 0.2, np.inf])
    np.testing.assert_allclose(cumulative_curve(distances, [0.05, 0.1, 0.25]), [0.25, 0.25, 0.75])


@pytest.mark.slow
def test_a_million_points_each_way_evaluate_quickly():
    import time

    rng = np.random.default_rng(0)
    gt = plane_grid(1000, 0.2)  # 1 million points, DTU-like spacing (mm)
    pred = gt[rng.permutation(len(gt))] + rng.normal(0.0, 0.3, size=gt.shape)
    started = time.perf_counter()
    result = accuracy_completeness(pred, gt, max_dist=20.0)
    elapsed = time.perf_counter() - started
    assert result.accuracy.used == len(pred)
    assert elapsed < 60.0, f"1M vs 1M took {elapsed:.1f} s (benchmarks/bench_evaluation.py prints the stages)"
