"""``aarmvs mesh`` on a reconstructed generated scene: near the exact surface, trimmed, coloured."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aarmvs.cli import main
from aarmvs.io.ply import read_ply
from aarmvs.mesh.options import MeshOptions
from tests.support import open3d_or_skip


def _scene_radius(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)) / 2.0)


@pytest.mark.slow
def test_mesh_lies_on_the_ground_truth_and_has_no_faces_far_from_the_points(fast_reconstruction, tmp_path: Path,
                                                                            capsys) -> None:
    from scipy.spatial import cKDTree

    o3d = open3d_or_skip()
    out = fast_reconstruction.output
    truth = read_ply(fast_reconstruction.scene / "gt" / "points.ply").points
    fused = read_ply(out / "fused.ply").points
    radius = _scene_radius(truth)
    assert main(["mesh", str(out), "-o", str(tmp_path / "mesh.ply"), "--depth", "8"]) == 0
    assert "faces" in capsys.readouterr().out
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.ply"))
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    assert len(faces) >= 1000 and mesh.has_vertex_colors()
    to_truth = cKDTree(truth).query(vertices)[0]
    assert np.median(to_truth) < 0.02 * radius, np.median(to_truth) / radius
    centroids_to_points = cKDTree(fused).query(vertices[faces].mean(axis=1))[0]
    assert centroids_to_points.max() < 0.02 * radius, centroids_to_points.max() / radius

    # Untrimmed, Poisson's watertight surface reaches far from the samples: what the trimming removes.
    assert main(["mesh", str(out), "-o", str(tmp_path / "raw.obj"), "--depth", "7", "--trim", "0",
                 "--max-spacing", "0"]) == 0
    raw = o3d.io.read_triangle_mesh(str(tmp_path / "raw.obj"))
    raw_centroids = np.asarray(raw.vertices)[np.asarray(raw.triangles)].mean(axis=1)
    assert cKDTree(fused).query(raw_centroids)[0].max() > 0.1 * radius


def test_bad_inputs_are_one_line_errors(tmp_path: Path, capsys) -> None:
    assert main(["mesh", str(tmp_path), "-o", str(tmp_path / "m.ply")]) == 2
    assert "fused.ply: no fused point cloud" in capsys.readouterr().err
    assert main(["mesh", str(tmp_path), "-o", str(tmp_path / "m.stl")]) == 2
    assert "m.stl: mesh files end in .ply or .obj" in capsys.readouterr().err
    from aarmvs.io.ply import write_ply

    write_ply(tmp_path / "fused.ply", np.random.default_rng(0).random((500, 3)))
    assert main(["mesh", str(tmp_path), "-o", str(tmp_path / "m.ply")]) == 2
    assert "has no normals" in capsys.readouterr().err
    assert not (tmp_path / "m.ply").exists()
    for bad in (MeshOptions(depth=3), MeshOptions(trim=1.0), MeshOptions(max_spacing=-1)):
        with pytest.raises(Exception, match="--"):
            bad.validate()


def test_without_open3d_the_command_says_what_to_install(tmp_path: Path, capsys, monkeypatch) -> None:
    import sys

    from aarmvs.io.ply import write_ply

    rng = np.random.default_rng(0)
    write_ply(tmp_path / "fused.ply", rng.random((500, 3)), normals=np.tile([0.0, 0.0, 1.0], (500, 1)))
    monkeypatch.setitem(sys.modules, "open3d", None)  # as when the wheel or its libusb is missing
    assert main(["mesh", str(tmp_path), "-o", str(tmp_path / "m.ply"), "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "pip install 'aarmvs[mesh]'" in error and "libusb-1.0-0" in error and error.count("\n") == 1
    from aarmvs.evaluation.tanks import downsample_points

    points = rng.random((100, 3))
    assert np.array_equal(downsample_points(points, 0.5), downsample_points(points, 0.5, "numpy"))  # Tanks: NumPy


def test_the_distinct_points_check_equals_the_plain_count_and_refuses_two_places(tmp_path: Path, capsys) -> None:
    from aarmvs.io.ply import write_ply
    from aarmvs.mesh.poisson import has_distinct_rows

    rng = np.random.default_rng(0)
    spread = rng.random((3000, 3)).astype(np.float32)
    two_places = np.repeat(spread[:2], 1500, axis=0)
    late = np.concatenate([two_places, spread[2:3]])  # the third place only after the prefix
    for rows in (spread, two_places, late, spread[:2], spread[:0], np.repeat(spread[:1], 5000, axis=0)):
        for count in (1, 2, 3, 4):
            assert has_distinct_rows(rows, count) == (len(np.unique(rows, axis=0)) >= count), (len(rows), count)
    assert has_distinct_rows(late, 3) and not has_distinct_rows(two_places, 3)
    write_ply(tmp_path / "fused.ply", two_places, normals=np.tile([0.0, 0.0, 1.0], (len(two_places), 1)))
    assert main(["mesh", str(tmp_path), "-o", str(tmp_path / "m.ply"), "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "3,000 points lie at 2 distinct place(s)" in error and error.count("\n") == 1, error
