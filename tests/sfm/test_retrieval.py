"""The retrieval matcher's first pass: strongest features, pair votes, each photo's best partners."""

from __future__ import annotations

import numpy as np

from aarmvs.sfm.retrieval import best_partner_pairs, pair_scores, strongest_features


def _unit(rows: np.ndarray) -> np.ndarray:
    return (rows / np.linalg.norm(rows, axis=1, keepdims=True)).astype(np.float32)


def test_strongest_features_are_the_largest_scale_ones_as_unit_rows() -> None:
    scales = np.array([1.0, 4.0, 2.0, 3.0])
    keypoints = np.zeros((4, 6), np.float32)
    keypoints[:, 2], keypoints[:, 5] = scales, scales  # a11 = a22 = scale: determinant scale^2
    keypoints[2, 3] = keypoints[2, 4] = 1.0  # det 2*2 - 1*1 = 3: scale sqrt(3) < 2, still third
    descriptors = np.arange(4 * 128, dtype=np.uint8).reshape(4, 128) % 7 + 1
    chosen = strongest_features(keypoints, descriptors, 2)
    assert chosen.shape == (2, 128) and chosen.dtype == np.float32
    assert np.allclose(np.linalg.norm(chosen, axis=1), 1)
    assert np.allclose(chosen, _unit(descriptors[[1, 3]].astype(np.float64)))
    four_column = np.stack([np.zeros(4), np.zeros(4), scales, np.zeros(4)], axis=1)  # (x, y, scale, angle)
    assert np.allclose(strongest_features(four_column, descriptors, 1), _unit(descriptors[[1]].astype(np.float64)))
    assert strongest_features(keypoints, descriptors, 10).shape == (4, 128)


def test_pair_votes_find_the_photos_that_share_features_in_any_order() -> None:
    """Eight photos on a ring, each sharing 40 noisy features with each ring neighbour and none with the
    others, listed in a shuffled order: every photo's two best partners are its ring neighbours."""
    rng = np.random.default_rng(3)
    ring = 8
    shared = [rng.normal(size=(40, 128)) for _ in range(ring)]  # shared[k]: seen by ring photos k and k + 1
    order = rng.permutation(ring)  # order[i]: the ring place of listed photo i
    features = []
    for place in order:
        rows = [shared[place], shared[(place - 1) % ring], rng.normal(size=(30, 128))]  # + 30 of its own
        noisy = np.concatenate(rows) + 0.05 * rng.normal(size=(110, 128))
        features.append(_unit(noisy))
    scores = pair_scores(features)
    assert (scores == scores.T).all() and (np.diag(scores) == 0).all()
    names = [f"p{i}" for i in range(ring)]
    pairs = best_partner_pairs(names, scores, 2)
    place_of = {name: int(place) for name, place in zip(names, order)}
    expected = {tuple(sorted((k, (k + 1) % ring))) for k in range(ring)}
    assert {tuple(sorted((place_of[a], place_of[b]))) for a, b in pairs} == expected
    assert all(names.index(a) < names.index(b) for a, b in pairs) and len(pairs) == len(set(pairs)) == ring
    ring_distance = [min(abs(order[i] - order[0]), ring - abs(order[i] - order[0])) for i in range(ring)]
    neighbours = scores[0][[i for i in range(ring) if ring_distance[i] == 1]]
    assert neighbours.min() >= 60  # most of the 2 x 40 shared features vote both ways


def test_partners_are_a_union_and_photos_without_votes_still_get_pairs() -> None:
    scores = np.array([[0, 9, 1, 0], [9, 0, 5, 0], [1, 5, 0, 0], [0, 0, 0, 0]])
    names = ["a", "b", "c", "d"]
    assert best_partner_pairs(names, scores, 1) == [("a", "b"), ("a", "d"), ("b", "c")]  # d: first by order
    assert len(best_partner_pairs(names, scores, 3)) == 6  # every pair once
    assert best_partner_pairs(names, scores, 10) == best_partner_pairs(names, scores, 3)
    empty = pair_scores([np.zeros((0, 128), np.float32), _unit(np.ones((3, 128)))])
    assert empty.shape == (2, 2) and not empty.any()
