"""Texture from the photos: each face takes its texture from the view that sees it best.

For every face, a view sees it when its centre projects inside the view's image, in front of the
camera, and agrees with the view's depth map there within :data:`DEPTH_TOLERANCE` (relative; a face
hidden behind another surface does not). Of the views that see it, the face takes the one it faces
most squarely (largest cosine between its normal and the direction to the camera); a face that no
view sees takes the squarest view it projects into. Its texture coordinates are then its corners'
projections into that view's image, which becomes the texture of its material (one material per
view used), as MeshLab's "parameterization + texturing from registered rasters" does. The images
are the views' own (``OUT/images/``, at the depth maps' resolution). Written as OBJ with its MTL and
one PNG per used view.
"""

from __future__ import annotations

import numpy as np

#: Relative depth difference within which a view's depth map agrees with a face centre.
DEPTH_TOLERANCE = 0.01


def face_views(centres: np.ndarray, normals: np.ndarray, views) -> np.ndarray:
    """``(F,)`` the index into ``views`` each face takes its texture from (see the module)."""
    best = np.full(len(centres), -1, np.int64)
    best_score = np.full(len(centres), -np.inf)
    fallback = np.full(len(centres), -1, np.int64)
    fallback_score = np.full(len(centres), -np.inf)
    for index, view in enumerate(views):
        camera = view.camera
        uv, z = camera.project(centres)
        columns, rows = np.floor(uv[:, 0] + 0.5).astype(np.int64), np.floor(uv[:, 1] + 0.5).astype(np.int64)
        inside = (z > 0) & (columns >= 0) & (columns < camera.width) & (rows >= 0) & (rows < camera.height)
        towards = camera.center - centres
        score = np.einsum("ij,ij->i", normals, towards) / np.maximum(np.linalg.norm(towards, axis=1), 1e-12)
        score = np.where(inside, score, -np.inf)
        seen = inside.copy()
        depth = view.depth()
        if depth is not None:
            at = np.zeros(len(centres))
            at[inside] = depth[rows[inside], columns[inside]]
            seen &= np.abs(at - z) <= DEPTH_TOLERANCE * np.maximum(z, 1e-12)
        better = seen & (score > best_score)
        best[better], best_score[better] = index, score[better]
        squarer = score > fallback_score
        fallback[squarer], fallback_score[squarer] = index, score[squarer]
    return np.where(best >= 0, best, fallback)


def texture_mesh(mesh, views) -> int:
    """Gives ``mesh`` (Open3D) texture coordinates, per-face materials and the views' images as textures,
    in place; returns the number of views used. ``views``: :class:`aarmvs.io.reconstruction.ReconstructionView`."""
    import open3d as o3d

    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    corners = vertices[faces]  # (F, 3, 3)
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    chosen = face_views(corners.mean(axis=1), normals, views)
    used = sorted(set(chosen[chosen >= 0].tolist()))
    material = {view: number for number, view in enumerate(used)}
    uvs = np.zeros((len(faces), 3, 2))
    for view_index in used:
        mine = chosen == view_index
        camera = views[view_index].camera
        uv, _ = camera.project(corners[mine].reshape(-1, 3))
        # Pixel centres at (u + 0.5) / W; OBJ's v runs up from the image's bottom row.
        uvs[mine] = np.stack([(uv[:, 0] + 0.5) / camera.width, 1.0 - (uv[:, 1] + 0.5) / camera.height],
                             axis=1).reshape(-1, 3, 2)
    mesh.triangle_uvs = o3d.utility.Vector2dVector(uvs.reshape(-1, 2))
    mesh.triangle_material_ids = o3d.utility.IntVector(
        [material.get(int(view), 0) for view in chosen])
    mesh.textures = [o3d.geometry.Image(np.ascontiguousarray(_rgb8(views[view].image()))) for view in used]
    return len(used)


def _rgb8(image: np.ndarray) -> np.ndarray:
    """An image as ``(H, W, 3)`` uint8."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    return image[..., :3].astype(np.uint8, copy=False)
