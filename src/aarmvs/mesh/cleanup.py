"""After Poisson: small pieces removed, and optional smoothing.

* Islands: Poisson and trimming leave, beside the object, many small connected pieces (floaters, bits of
  background). Pieces with fewer faces than ``min_island`` x the largest piece's are removed.
* Smoothing: ``smooth`` rounds of Taubin's lambda/mu filter (Taubin 1995: lambda 0.5, mu -0.53), which
  flattens the noise of flat areas without Laplacian smoothing's shrinking.
"""

from __future__ import annotations

import numpy as np

#: Taubin's shrink and inflate factors.
TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53


def remove_small_islands(mesh, min_island: float) -> tuple[int, int]:
    """Removes the connected pieces smaller than ``min_island`` x the largest (in faces), in place.

    Returns ``(pieces, removed pieces)``; ``min_island`` 0 keeps every piece.
    """
    if len(mesh.triangles) == 0:
        return 0, 0
    clusters, counts, _ = mesh.cluster_connected_triangles()
    clusters, counts = np.asarray(clusters), np.asarray(counts)
    small = counts < min_island * counts.max()
    if small.any():
        mesh.remove_triangles_by_mask(small[clusters])
        mesh.remove_unreferenced_vertices()
    return len(counts), int(small.sum())


def smooth_mesh(mesh, rounds: int):
    """The mesh after ``rounds`` of Taubin smoothing (the mesh itself for 0), vertex colours kept."""
    if rounds <= 0:
        return mesh
    smoothed = mesh.filter_smooth_taubin(number_of_iterations=rounds, lambda_filter=TAUBIN_LAMBDA, mu=TAUBIN_MU)
    smoothed.compute_vertex_normals()
    return smoothed
