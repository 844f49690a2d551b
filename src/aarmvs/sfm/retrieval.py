"""Which photo pairs to match, found from the photos' own features (the ``retrieval`` matcher).

Exhaustive matching costs every pair of photos; most pairs of a large set share nothing. A cheap first
pass finds the pairs worth matching without assuming any order of the photos and without a
vocabulary-tree file:

1. each photo's ``features`` largest-scale SIFT features (the most repeatable ones; the scale is the
   square root of the keypoint's affine determinant), their descriptors as unit vectors;
2. every photo's few against every other photo's few, by brute force (one matrix product per photo):
   a feature votes for the photo holding its nearest neighbour when Lowe's ratio test passes
   (nearest < ``ratio`` x second nearest, both in that photo); a pair's score is its votes both ways;
3. each photo's ``partners`` highest-scoring photos; the pairs to match are the union, each pair
   once (a pair chosen by both of its photos counts once).

The full matching and geometric verification then run only on those pairs. The first pass costs
``photos^2 x features^2 x 128`` multiply-adds (49 photos, 256 features: 20 GFLOP, about a second).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Lowe's ratio of the first pass.
RATIO = 0.8


def strongest_features(keypoints: np.ndarray, descriptors: np.ndarray, count: int) -> np.ndarray:
    """The ``count`` largest-scale features' descriptors, ``(min(count, n), 128)`` float32 unit rows.

    ``keypoints``: COLMAP's ``(n, 6)`` (x, y, a11, a12, a21, a22) or ``(n, 4)`` (x, y, scale, angle);
    ``descriptors``: ``(n, 128)`` (COLMAP's uint8 or floats).
    """
    if keypoints.shape[1] >= 6:
        scale = np.sqrt(np.abs(keypoints[:, 2] * keypoints[:, 5] - keypoints[:, 3] * keypoints[:, 4]))
    else:
        scale = keypoints[:, 2]
    chosen = np.argsort(-scale, kind="stable")[:count]
    rows = descriptors[chosen].astype(np.float32)
    norms = np.linalg.norm(rows, axis=1, keepdims=True)
    return rows / np.maximum(norms, 1e-12)


def pair_scores(features: Sequence[np.ndarray], ratio: float = RATIO) -> np.ndarray:
    """``(n, n)`` symmetric int64 votes between every two photos (zero diagonal) from their few features each.

    ``features``: per photo ``(f_i, d)`` unit rows (:func:`strongest_features`); photos may have any count,
    fewer than two features give no votes.
    """
    count = len(features)
    width = max((len(f) for f in features), default=0)
    dim = next((f.shape[1] for f in features if len(f)), 128)
    # Padded to one width; padding similarities are -inf so they are never a nearest neighbour.
    stacked = np.zeros((count, width, dim), np.float32)
    present = np.zeros((count, width), bool)
    for index, rows in enumerate(features):
        stacked[index, : len(rows)] = rows
        present[index, : len(rows)] = True
    flat = stacked.reshape(count * width, dim)
    votes = np.zeros((count, count), np.int64)
    if width < 2:
        return votes
    for index in range(count):
        rows = features[index]
        if not len(rows):
            continue
        similarity = (rows @ flat.T).reshape(len(rows), count, width)
        similarity[:, ~present] = -np.inf
        top_two = -np.partition(-similarity, 1, axis=2)[:, :, :2]  # (f, n, 2): nearest, second nearest
        nearest = np.sqrt(np.maximum(2 - 2 * top_two[..., 0], 0))
        second = np.sqrt(np.maximum(2 - 2 * top_two[..., 1], 0))
        passed = np.isfinite(top_two[..., 1]) & (nearest < ratio * second)
        votes[index] = passed.sum(axis=0)
    np.fill_diagonal(votes, 0)
    return votes + votes.T


def best_partner_pairs(names: Sequence[str], scores: np.ndarray, partners: int) -> list[tuple[str, str]]:
    """The union of each photo's ``partners`` highest-scoring photos as ``(a, b)`` pairs in ``names`` order.

    Ties go to the earlier photo; a photo with no votes at all still gets its ``partners`` (by order),
    so that no photo is left without a pair to match.
    """
    count = len(names)
    chosen: set[tuple[int, int]] = set()
    for index in range(count):
        row = scores[index].astype(np.float64).copy()
        row[index] = -np.inf
        order = np.argsort(-row, kind="stable")[: min(partners, count - 1)]
        chosen.update((min(index, other), max(index, other)) for other in order.tolist())
    return [(names[a], names[b]) for a, b in sorted(chosen)]


def retrieval_pairs(pycolmap, database, names: Sequence[str], features: int, partners: int) -> list[tuple[str, str]]:
    """The pairs to match of the photos ``names`` whose SIFT features are in the COLMAP ``database``."""
    db = pycolmap.Database.open(str(database))
    try:
        ids = {image.name: image.image_id for image in db.read_all_images()}
        rows = [strongest_features(np.asarray(db.read_keypoints(ids[name])),
                                   np.asarray(db.read_descriptors(ids[name]).data), features) for name in names]
    finally:
        db.close()
    return best_partner_pairs(names, pair_scores(rows), partners)
