"""Small islands and smoothing on a generated scene with an exact surface: a noisy box and floaters."""

from __future__ import annotations

import numpy as np
import pytest

from aarmvs.mesh.options import MeshOptions
from aarmvs.mesh.poisson import poisson_mesh
from tests.support import open3d_or_skip

HALF = np.array([60.0, 40.0, 20.0])
NOISE = 0.6


def box_distance(points: np.ndarray) -> np.ndarray:
    """Exact distance of points to the surface of the box ``[-HALF, HALF]``."""
    q = np.abs(points) - HALF
    return np.abs(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))


def noisy_box_and_floaters(seed: int = 0):
    """Points on the box's faces with outward normals and normal noise, and 8 small blobs around it."""
    rng = np.random.default_rng(seed)
    points, normals = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            others = [a for a in range(3) if a != axis]
            area = 4 * HALF[others[0]] * HALF[others[1]]
            count = int(area * 2.0)
            face = np.zeros((count, 3))
            face[:, others] = rng.uniform(-1, 1, (count, 2)) * HALF[others]
            face[:, axis] = sign * HALF[axis] + rng.normal(0, NOISE, count)
            normal = np.zeros(3)
            normal[axis] = sign
            points.append(face)
            normals.append(np.tile(normal, (count, 1)))
    for centre in rng.uniform(-1, 1, (8, 3)) * HALF * 2.5 + np.sign(rng.uniform(-1, 1, (8, 3))) * HALF:
        blob = rng.normal(0, 1, (1500, 3))
        points.append(centre + 3.0 * blob)
        normals.append(blob / np.linalg.norm(blob, axis=1, keepdims=True))
    points, normals = np.concatenate(points), np.concatenate(normals)
    colors = np.full((len(points), 3), 200, np.uint8)
    return points, normals, colors


def test_small_islands_go_by_default_and_stay_when_asked():
    open3d_or_skip()
    points, normals, colors = noisy_box_and_floaters()
    kept, kept_stats = poisson_mesh(points, normals, colors, MeshOptions(depth=7, min_island=0.0))
    cleaned, stats = poisson_mesh(points, normals, colors, MeshOptions(depth=7))
    assert kept_stats.removed_pieces == 0 and kept_stats.pieces > 3
    assert stats.pieces == kept_stats.pieces and stats.removed_pieces == stats.pieces - 1
    clusters, counts, _ = cleaned.cluster_connected_triangles()
    assert len(counts) == 1
    vertices = np.asarray(cleaned.vertices)
    assert box_distance(vertices).max() < 5.0  # only the box is left
    assert box_distance(np.asarray(kept.vertices)).max() > 10.0  # the floaters were there


def test_smoothing_brings_the_flat_faces_closer_to_the_exact_surface():
    open3d_or_skip()
    points, normals, colors = noisy_box_and_floaters(1)
    errors = {}
    for rounds in (0, 10):
        mesh, _ = poisson_mesh(points, normals, colors, MeshOptions(depth=8, smooth=rounds))
        vertices = np.asarray(mesh.vertices)
        flat = np.sum(np.abs(vertices) > HALF - 5.0, axis=1) == 1  # on one face, away from edges
        errors[rounds] = float(np.sqrt(np.mean(box_distance(vertices[flat]) ** 2)))
        assert mesh.has_vertex_colors()
    assert errors[10] < 0.7 * errors[0], errors


def test_bad_cleanup_options_name_their_flag():
    for bad in (MeshOptions(min_island=1.5), MeshOptions(min_island=float("nan")), MeshOptions(smooth=-1)):
        with pytest.raises(Exception, match="--(min-island|smooth)"):
            bad.validate()
