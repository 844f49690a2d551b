"""``aarmvs mesh --texture`` on a reconstructed generated scene: the written texture shows what the images show."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from aarmvs.cli import main
from aarmvs.io.reconstruction import read_reconstruction
from aarmvs.mesh.texture import DEPTH_TOLERANCE
from tests.support import open3d_or_skip


def _texels(textures: list[np.ndarray], material: np.ndarray, uv: np.ndarray, flip: bool = True) -> np.ndarray:
    """The texture colour at each face's ``uv`` (OBJ convention: v up), per face's material."""
    colours = np.zeros((len(uv), 3))
    for number, texture in enumerate(textures):
        mine = material == number
        height, width = texture.shape[:2]
        column = np.clip(np.floor(uv[mine, 0] * width).astype(int), 0, width - 1)
        v = 1.0 - uv[mine, 1] if flip else uv[mine, 1]
        row = np.clip(np.floor(v * height).astype(int), 0, height - 1)
        colours[mine] = texture[row, column, :3]
    return colours


def _seen_colours(centres: np.ndarray, views) -> tuple[np.ndarray, np.ndarray]:
    """Per face centre, the mean colour of the images that see it (depth maps agree) and how many do."""
    total, count = np.zeros((len(centres), 3)), np.zeros(len(centres))
    for view in views:
        camera, depth, image = view.camera, view.depth(), view.image()
        uv, z = camera.project(centres)
        column, row = np.floor(uv[:, 0] + 0.5).astype(int), np.floor(uv[:, 1] + 0.5).astype(int)
        inside = (z > 0) & (column >= 0) & (column < camera.width) & (row >= 0) & (row < camera.height)
        seen = np.zeros(len(centres), bool)
        seen[inside] = np.abs(depth[row[inside], column[inside]] - z[inside]) <= DEPTH_TOLERANCE * z[inside]
        total[seen] += image[row[seen], column[seen], :3]
        count[seen] += 1
    return total / np.maximum(count, 1)[:, None], count


@pytest.mark.slow
def test_the_texture_matches_the_images_that_see_each_face(fast_reconstruction, tmp_path: Path) -> None:
    o3d = open3d_or_skip()
    out = fast_reconstruction.output
    assert main(["mesh", str(out), "-o", str(tmp_path / "mesh.obj"), "--depth", "8", "--texture", "--quiet"]) == 0
    assert (tmp_path / "mesh.mtl").is_file() and list(tmp_path.glob("*.png"))
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "mesh.obj"), enable_post_processing=True)  # loads the textures
    assert mesh.has_triangle_uvs() and mesh.has_textures()
    faces = np.asarray(mesh.triangles)
    centres = np.asarray(mesh.vertices)[faces].mean(axis=1)
    uv = np.asarray(mesh.triangle_uvs).reshape(-1, 3, 2).mean(axis=1)
    material = np.asarray(mesh.triangle_material_ids)
    textures = [np.asarray(texture) for texture in mesh.textures]
    views = [view for _, view in sorted(read_reconstruction(out).views.items())]
    seen, count = _seen_colours(centres, views)
    checked = count >= 2
    assert checked.mean() > 0.5
    error = np.abs(_texels(textures, material, uv) - seen)[checked].mean(axis=1)
    flipped = np.abs(_texels(textures, material, uv, flip=False) - seen)[checked].mean(axis=1)
    assert np.median(error) < 12.0, np.median(error)  # 8-bit levels
    assert np.median(error) < 0.5 * np.median(flipped), (np.median(error), np.median(flipped))


def test_a_texture_needs_an_obj_from_an_output_folder(tmp_path: Path, capsys) -> None:
    from aarmvs.io.ply import write_ply

    rng = np.random.default_rng(0)
    write_ply(tmp_path / "fused.ply", rng.random((500, 3)), normals=np.tile([0.0, 0.0, 1.0], (500, 1)))
    assert main(["mesh", str(tmp_path), "-o", str(tmp_path / "m.ply"), "--texture"]) == 2
    assert "a textured mesh is an .obj" in capsys.readouterr().err
