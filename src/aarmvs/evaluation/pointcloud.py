"""Point-cloud comparison: nearest-neighbour distances, accuracy/completeness, precision/recall/F-score.

Conventions used throughout the evaluation package:

- *accuracy* distances go from each predicted point to its nearest ground-truth point;
  *completeness* distances from each ground-truth point to its nearest predicted point.
- A distance that is not used (beyond a cut-off, outside a mask, no neighbour at all) is ``inf``;
  summaries (means, medians) are taken over the finite entries only.
- *precision* is the share of predicted points closer than the threshold to the ground truth,
  *recall* the share of ground-truth points closer than the threshold to the prediction (strict
  ``<``, as in the Tanks and Temples evaluation); the F-score is their harmonic mean (0 when both are 0).

Everything is vectorised numpy / ``scipy.spatial.cKDTree`` (queried with all cores).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from aarmvs.errors import AarmvsError


def as_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """Returns ``points`` as a float64 (N, 3) array; raises AarmvsError for any other shape."""
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise AarmvsError(f"{name}: expected an (N, 3) array of points, got shape {array.shape}")
    return array


def nearest_distances(
    from_points: np.ndarray, to_points: np.ndarray, max_distance: float | None = None
) -> np.ndarray:
    """Distance from every point of ``from_points`` to its nearest neighbour in ``to_points``.

    With ``max_distance`` the search stops there: distances of ``max_distance`` or more come back as
    ``inf`` (much faster when most points are close). With no ``to_points`` every distance is ``inf``.
    """
    from_points = as_points(from_points, "from_points")
    to_points = as_points(to_points, "to_points")
    if len(from_points) == 0:
        return np.zeros(0)
    if len(to_points) == 0:
        return np.full(len(from_points), np.inf)
    bound = np.inf if max_distance is None else float(max_distance)
    # Querying in spatial order keeps the tree walk in cache: about 3x faster on shuffled clouds.
    order = spatial_order(from_points)
    distances = np.empty(len(from_points))
    distances[order], _ = cKDTree(to_points).query(from_points[order], k=1, distance_upper_bound=bound, workers=-1)
    if max_distance is not None:
        distances[distances >= bound] = np.inf
    return distances


def spatial_order(points: np.ndarray, cells_per_axis: int = 256) -> np.ndarray:
    """A permutation that sorts points by the coarse grid cell they fall in (nearby points adjacent)."""
    low = points.min(axis=0)
    extent = float(np.max(points.max(axis=0) - low))
    if not extent > 0 or not np.isfinite(extent):
        return np.arange(len(points))
    cells = np.floor((points - low) * ((cells_per_axis - 1e-9) / extent)).astype(np.int64)
    return np.lexsort((cells[:, 2], cells[:, 1], cells[:, 0]))


def inside_box(points: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Boolean mask of the points with ``low <= p <= high`` in every coordinate."""
    points = as_points(points)
    low = np.asarray(low, dtype=np.float64).reshape(3)
    high = np.asarray(high, dtype=np.float64).reshape(3)
    return np.all((points >= low) & (points <= high), axis=1)


@dataclass(frozen=True)
class DistanceSummary:
    """Mean and median of the used (finite) distances in one direction."""

    mean: float
    median: float
    used: int
    total: int

    @staticmethod
    def of(distances: np.ndarray) -> "DistanceSummary":
        """Summarises the finite entries of ``distances`` (NaN mean/median when there are none)."""
        distances = np.asarray(distances, dtype=np.float64)
        finite = distances[np.isfinite(distances)]
        if len(finite) == 0:
            return DistanceSummary(math.nan, math.nan, 0, len(distances))
        return DistanceSummary(float(finite.mean()), float(np.median(finite)), len(finite), len(distances))


@dataclass(frozen=True)
class AccuracyCompleteness:
    """Accuracy (prediction to GT) and completeness (GT to prediction) of one comparison.

    ``pred_distances`` / ``gt_distances`` hold every point's distance (``inf`` = not used), aligned
    with the point arrays that were compared, for plots and error-coloured clouds.
    """

    accuracy: DistanceSummary
    completeness: DistanceSummary
    pred_distances: np.ndarray
    gt_distances: np.ndarray

    @property
    def overall(self) -> float:
        """The mean of accuracy and completeness (the number the MVS papers quote for DTU)."""
        return 0.5 * (self.accuracy.mean + self.completeness.mean)

    def to_dict(self) -> dict:
        """The summary numbers (no per-point arrays) as plain JSON-ready values."""
        return {
            "accuracy": self.accuracy.mean,
            "completeness": self.completeness.mean,
            "overall": self.overall,
            "accuracy_median": self.accuracy.median,
            "completeness_median": self.completeness.median,
            "pred_points_used": self.accuracy.used,
            "pred_points_total": self.accuracy.total,
            "gt_points_used": self.completeness.used,
            "gt_points_total": self.completeness.total,
        }


def accuracy_completeness(
    pred_points: np.ndarray,
    gt_points: np.ndarray,
    max_dist: float | None = None,
    bbox: tuple[np.ndarray, np.ndarray] | None = None,
) -> AccuracyCompleteness:
    """Accuracy and completeness of ``pred_points`` against ``gt_points``.

    Distances of ``max_dist`` or more are discarded (not clipped), as in the DTU protocol. With
    ``bbox = (low, high)`` only points inside the box are evaluated (both clouds are cropped before the
    nearest-neighbour search, so nothing outside the box counts in either direction).
    """
    pred_points = as_points(pred_points, "prediction")
    gt_points = as_points(gt_points, "ground truth")
    if max_dist is not None and not max_dist > 0:
        raise AarmvsError(f"max_dist must be positive, got {max_dist}")
    if bbox is not None:
        pred_points = pred_points[inside_box(pred_points, *bbox)]
        gt_points = gt_points[inside_box(gt_points, *bbox)]
    pred_distances = nearest_distances(pred_points, gt_points, max_dist)
    gt_distances = nearest_distances(gt_points, pred_points, max_dist)
    return AccuracyCompleteness(
        DistanceSummary.of(pred_distances), DistanceSummary.of(gt_distances), pred_distances, gt_distances
    )


@dataclass(frozen=True)
class PrecisionRecall:
    """Precision, recall and F-score at one distance threshold."""

    threshold: float
    precision: float
    recall: float
    fscore: float

    def to_dict(self) -> dict:
        return asdict(self)


def share_below(distances: np.ndarray, threshold: float) -> float:
    """The share of ``distances`` strictly below ``threshold`` (``inf`` counts as above; NaN if empty)."""
    distances = np.asarray(distances)
    if len(distances) == 0:
        return math.nan
    return float(np.count_nonzero(distances < threshold)) / len(distances)


def fscore_from_distances(
    pred_distances: np.ndarray, gt_distances: np.ndarray, threshold: float
) -> PrecisionRecall:
    """Precision/recall/F-score from precomputed accuracy and completeness distances."""
    if not threshold > 0:
        raise AarmvsError(f"the F-score threshold must be positive, got {threshold}")
    precision = share_below(pred_distances, threshold)
    recall = share_below(gt_distances, threshold)
    if math.isnan(precision) or math.isnan(recall):
        fscore = math.nan
    elif precision + recall > 0:
        fscore = 2.0 * precision * recall / (precision + recall)
    else:
        fscore = 0.0
    return PrecisionRecall(float(threshold), precision, recall, fscore)


def precision_recall_fscore(pred: np.ndarray, gt: np.ndarray, threshold: float) -> PrecisionRecall:
    """Precision, recall and F-score of the ``pred`` points against the ``gt`` points at ``threshold``."""
    if not threshold > 0:
        raise AarmvsError(f"the F-score threshold must be positive, got {threshold}")
    pred_distances = nearest_distances(pred, gt, threshold)
    gt_distances = nearest_distances(gt, pred, threshold)
    return fscore_from_distances(pred_distances, gt_distances, threshold)


def cumulative_curve(distances: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """For each edge ``e``: the share of ``distances`` strictly below ``e`` (a cumulative curve)."""
    distances = np.asarray(distances, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.float64)
    if len(distances) == 0:
        return np.full(len(edges), np.nan)
    ordered = np.sort(distances)
    return np.searchsorted(ordered, edges, side="left") / len(distances)


def voxel_downsample(
    points: np.ndarray, voxel_size: float, colors: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Replaces the points of every occupied voxel by their centroid (and colours by their mean).

    The voxel grid is Open3D's: its origin is the cloud's minimum corner minus half a voxel, a
    point's voxel is ``floor((p - origin) / voxel_size)``. The output is ordered by voxel key.
    """
    points = as_points(points)
    if not voxel_size > 0:
        raise AarmvsError(f"voxel size must be positive, got {voxel_size}")
    if len(points) == 0:
        return points.copy(), None if colors is None else np.asarray(colors)[:0]
    origin = points.min(axis=0) - 0.5 * voxel_size
    cells = np.floor((points - origin) / voxel_size).astype(np.int64)
    _, inverse, counts = np.unique(_voxel_keys(cells), return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centroids = np.stack(
        [np.bincount(inverse, weights=points[:, axis]) for axis in range(3)], axis=1
    ) / counts[:, None]
    if colors is None:
        return centroids, None
    colors = np.asarray(colors)
    mean_colors = np.stack(
        [np.bincount(inverse, weights=colors[:, channel].astype(np.float64)) for channel in range(colors.shape[1])],
        axis=1,
    ) / counts[:, None]
    if np.issubdtype(colors.dtype, np.integer):
        mean_colors = np.clip(np.rint(mean_colors), 0, np.iinfo(colors.dtype).max).astype(colors.dtype)
    return centroids, mean_colors


def voxel_thin_both(pred: np.ndarray, gt: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Both clouds voxel-downsampled (:func:`voxel_downsample`) so that every occupied voxel of surface
    counts once, wherever the cameras sampled it densely (the Tanks and Temples protocol, at tau / 2)."""
    return voxel_downsample(pred, voxel_size)[0], voxel_downsample(gt, voxel_size)[0]


def _voxel_keys(cells: np.ndarray) -> np.ndarray:
    """One sortable key per row of non-negative integer voxel coordinates (N, 3)."""
    extent = cells.max(axis=0) + 1
    if float(extent[0]) * float(extent[1]) * float(extent[2]) < 2.0**62:
        return (cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]
    # A grid too large for one int64 key: fall back to unique rows (slower, same result).
    _, keys = np.unique(cells, axis=0, return_inverse=True)
    return keys.reshape(-1)


def thin_points(points: np.ndarray, min_distance: float, seed: int = 0) -> np.ndarray:
    """Indices (ascending) of a random subset in which no two points are ``min_distance`` or closer.

    The same reduction as the DTU MATLAB ``reducePts_haa``: visit the points in a random order and
    keep a point unless an already kept point lies within ``min_distance`` (inclusive) of it, i.e. the
    greedy maximal independent set of the "within ``min_distance``" graph for a random ranking.
    It is computed in parallel rounds (every undecided point that ranks before all its undecided
    neighbours is kept, its neighbours dropped), which gives exactly the sequential greedy result.
    The ranking comes from ``numpy.random.default_rng(seed)``, so results repeat for a seed (they
    cannot repeat MATLAB's ``randperm`` draw).
    """
    points = as_points(points)
    if not min_distance > 0:
        raise AarmvsError(f"thinning distance must be positive, got {min_distance}")
    count = len(points)
    if count < 2:
        return np.arange(count)
    rank = np.empty(count, dtype=np.int64)
    rank[np.random.default_rng(seed).permutation(count)] = np.arange(count)
    # Memory: 16 bytes per pair of points within min_distance (then 8 while the rounds run).
    pairs = [cKDTree(points).query_pairs(float(min_distance), output_type="ndarray")]
    return np.flatnonzero(_greedy_independent_set(count, pairs, rank))


def _greedy_independent_set(count: int, edge_holder: list[np.ndarray], rank: np.ndarray) -> np.ndarray:
    """Boolean keep-mask of the greedy maximal independent set by ascending ``rank``.

    ``edge_holder`` is a one-element list with the (E, 2) pairs; it is emptied so that the int64 pairs
    can be freed once they are copied to the smaller index type.
    """
    edges = edge_holder.pop()
    undecided = np.ones(count, dtype=bool)
    kept = np.zeros(count, dtype=bool)
    index_type = np.int32 if count < 2**31 else np.int64  # halves the memory of the edge lists
    first, second = edges[:, 0].astype(index_type), edges[:, 1].astype(index_type)
    del edges
    while len(first):
        # The endpoint ranked later on an edge between undecided points cannot be a local minimum.
        later = np.where(rank[first] > rank[second], first, second)
        blocked = np.zeros(count, dtype=bool)
        blocked[later] = True
        winners = undecided & ~blocked
        kept |= winners
        undecided &= ~winners
        undecided[second[winners[first]]] = False
        undecided[first[winners[second]]] = False
        active = undecided[first] & undecided[second]
        first, second = first[active], second[active]
    kept |= undecided  # points left with no undecided neighbour
    return kept
