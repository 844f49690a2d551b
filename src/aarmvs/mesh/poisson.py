"""Screened Poisson surface reconstruction (Open3D's implementation of Kazhdan and Hoppe 2013).

The fused cloud's normals face the camera each point came from, so the Poisson indicator needs no
re-orientation. Vertex colours are interpolated from the points by Open3D. Poisson's surface is
watertight, so it also spans holes and the space around the scene: trimming removes vertices of low
sample density (``trim``) and faces far from every point (``max_spacing``). Small pieces are then removed
and the surface optionally smoothed (:mod:`aarmvs.mesh.cleanup`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.io.manifest import check_output_file
from aarmvs.io.atomic import atomic_path
from aarmvs.io.layout import OutputLayout
from aarmvs.mesh.cleanup import remove_small_islands, smooth_mesh
from aarmvs.mesh.texture import texture_mesh
from aarmvs.mesh.options import MESH_SUFFIXES, MeshOptions
from aarmvs.evaluation.tanks import open3d_or_none
from aarmvs.io.ply import PointCloud, check_usable_cloud, read_ply
from aarmvs.progress import log

OPEN3D_MISSING = ("aarmvs mesh needs Open3D: pip install 'aarmvs[mesh]' (Open3D's wheel also needs the "
                  "system package libusb-1.0-0: apt-get install -y libusb-1.0-0)")


@dataclass(frozen=True)
class MeshStats:
    vertices: int
    faces: int
    removed_by_density: int
    removed_by_distance: int
    pieces: int = 1
    """Connected pieces after trimming."""
    removed_pieces: int = 0
    """Of them, those removed as small islands."""


def import_open3d():
    """Open3D, or a one-line error saying how to install it."""
    o3d = open3d_or_none()
    if o3d is None:
        raise AarmvsError(OPEN3D_MISSING)
    return o3d


def median_spacing(points: np.ndarray, sample: int = 20_000, seed: int = 0) -> float:
    """The median distance from a point to its nearest neighbour (on a random sample of points)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    chosen = points[rng.choice(len(points), size=min(sample, len(points)), replace=False)]
    distances, _ = cKDTree(points).query(chosen, k=2)
    return float(np.median(distances[:, 1]))


def poisson_mesh(points: np.ndarray, normals: np.ndarray, colors: np.ndarray | None, options: MeshOptions):
    """A trimmed, coloured Poisson mesh (an ``open3d.geometry.TriangleMesh``) and what trimming removed.

    ``options`` are validated by the caller (:func:`mesh_reconstruction` does)."""
    o3d = import_open3d()
    if len(points) < 100:
        raise AarmvsError(f"only {len(points)} points: too few for a surface")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, np.float64))
    if colors is not None:
        cloud.colors = o3d.utility.Vector3dVector(np.asarray(colors, np.float64) / 255.0)
    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        cloud, depth=options.depth, scale=options.scale, linear_fit=False, point_weight=options.point_weight)
    densities = np.asarray(densities)
    low_density = densities < np.quantile(densities, options.trim) if options.trim > 0 else np.zeros(len(densities), bool)
    far = np.zeros(len(densities), bool)
    if options.max_spacing > 0:
        from scipy.spatial import cKDTree

        distances, _ = cKDTree(points).query(np.asarray(mesh.vertices), k=1)
        far = distances > options.max_spacing * median_spacing(points)
        far &= ~low_density
    mesh.remove_vertices_by_mask(low_density | far)
    mesh.remove_unreferenced_vertices()
    pieces, removed_pieces = remove_small_islands(mesh, options.min_island)
    mesh = smooth_mesh(mesh, options.smooth)
    mesh.compute_vertex_normals()
    if mesh.has_vertex_colors():  # interpolation can overshoot [0, 1] slightly
        mesh.vertex_colors = o3d.utility.Vector3dVector(np.clip(np.asarray(mesh.vertex_colors), 0.0, 1.0))
    stats = MeshStats(len(mesh.vertices), len(mesh.triangles), int(low_density.sum()), int(far.sum()),
                      pieces, removed_pieces)
    return mesh, stats


def write_mesh(path: str | Path, mesh) -> Path:
    """Writes a mesh as PLY (binary) or OBJ by the suffix, atomically."""
    o3d = import_open3d()
    path = Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise file_error(path, f"mesh files end in {' or '.join(MESH_SUFFIXES)}")
    if mesh.has_textures():
        return _write_textured_obj(o3d, path, mesh)
    with atomic_path(path) as temporary:
        if not o3d.io.write_triangle_mesh(str(temporary), mesh, write_ascii=False, write_vertex_colors=True):
            raise file_error(path, "Open3D could not write the mesh")
        if path.suffix.lower() == ".ply":  # Open3D reports success on a full disk: the sizes must add up
            try:
                read_ply(temporary)
            except AarmvsError:
                raise file_error(path, "cannot write (the file came out short: is the disk full?)") from None
    return path


def _write_textured_obj(o3d, path: Path, mesh) -> Path:
    """The OBJ, its MTL and PNGs written under their final names in a staging folder beside ``path``,
    then renamed into place, the OBJ last (so that it never names files that are not there yet)."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".mesh-", dir=path.parent) as staging:
        staged = Path(staging) / path.name
        if not o3d.io.write_triangle_mesh(str(staged), mesh, write_ascii=False, write_vertex_colors=True):
            raise file_error(path, "Open3D could not write the mesh")
        for written in sorted(Path(staging).iterdir(), key=lambda item: item.name == path.name):
            os.replace(written, path.parent / written.name)
    return path


#: Fewer distinct points than this, or points all at one place, crash Open3D's Poisson solver.
MIN_DISTINCT_POINTS = 3


def has_distinct_rows(rows: np.ndarray, count: int, prefix: int = 1024) -> bool:
    """Whether ``rows`` holds at least ``count`` distinct rows (``len(np.unique(rows, axis=0)) >= count``),
    looked for in the first ``prefix`` rows before all of them: a cloud's first points are nearly always
    distinct, and sorting all rows costs seconds for millions (``benchmarks/bench_meshable.py``)."""
    for stop in dict.fromkeys((min(prefix, len(rows)), len(rows))):
        if len(np.unique(rows[:stop], axis=0)) >= count:
            return True
    return False


def check_meshable(cloud: PointCloud, path: Path) -> PointCloud:
    """``cloud``, refused with one line when Poisson reconstruction cannot take it: no normals, NaN or
    infinite values, zero-length normals, fewer than :data:`MIN_DISTINCT_POINTS` distinct points or all
    points at one place (the last two end Open3D's process with a segmentation fault)."""
    if cloud.normals is None:
        raise file_error(path, "the cloud has no normals (nx ny nz), which Poisson reconstruction needs")
    check_usable_cloud(cloud, path, MIN_DISTINCT_POINTS)
    zero = int(np.count_nonzero(np.linalg.norm(cloud.normals, axis=1) == 0))
    if zero:
        raise file_error(path, f"{zero:,} of {len(cloud):,} points have zero-length normals")
    if not has_distinct_rows(cloud.points, MIN_DISTINCT_POINTS) or not np.ptp(cloud.points, axis=0).max() > 0:
        distinct = len(np.unique(cloud.points, axis=0))
        raise file_error(path, f"the cloud's {len(cloud):,} points lie at {distinct} distinct place(s); Poisson "
                         f"reconstruction needs at least {MIN_DISTINCT_POINTS} spread over a volume or a surface")
    return cloud


def mesh_reconstruction(folder: str | Path, output: str | Path, options: MeshOptions,
                        show_progress: bool = True) -> MeshStats:
    """``folder/fused.ply`` (points, normals, colours) to a trimmed Poisson mesh at ``output`` (the ``aarmvs
    mesh`` command: ``options`` are validated here, once)."""
    options.validate()
    output = Path(output)
    if output.suffix.lower() not in MESH_SUFFIXES:
        raise file_error(output, f"mesh files end in {' or '.join(MESH_SUFFIXES)}")
    folder = Path(folder)
    cloud_path = OutputLayout(folder).fused_cloud if folder.is_dir() else folder
    if not cloud_path.is_file():
        raise file_error(cloud_path, "no fused point cloud (give an output folder of `aarmvs reconstruct` or a PLY)")
    check_output_file(output, inputs=[cloud_path])
    if options.texture and (not folder.is_dir() or output.suffix.lower() != ".obj"):
        raise file_error(output, "a textured mesh is an .obj made from an output folder of `aarmvs reconstruct`")
    views = _texture_views(folder) if options.texture else None
    cloud = check_meshable(read_ply(cloud_path), cloud_path)
    log(f"screened Poisson on {len(cloud):,} points (octree depth {options.depth})", show_progress)
    mesh, stats = poisson_mesh(cloud.points, cloud.normals, cloud.colors, options)
    if stats.faces == 0:
        raise AarmvsError(f"{cloud_path}: trimming left no faces; lower --trim or raise --max-spacing")
    if views is not None:
        used = texture_mesh(mesh, views)
        log(f"textured from {used} of {len(views)} views", show_progress)
    write_mesh(output, mesh)
    return stats


def _texture_views(folder: Path) -> list:
    """The views of a reconstruction folder, read before any work (their images become the texture)."""
    from aarmvs.io.reconstruction import read_reconstruction

    reconstruction = read_reconstruction(folder)
    return [reconstruction.views[v] for v in sorted(reconstruction.views)]
