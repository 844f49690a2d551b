"""Plane-sweep warp: exact sampling positions, a rendered textured plane, batching equivalences."""

import numpy as np
import pytest
import torch

from aarmvs.geometry.camera import Camera
from aarmvs.geometry.warp import plane_sweep_geometry, sampling_grid, warp_to_reference, warp_with_geometry

WIDTH, HEIGHT = 96, 72


def rotation(axis: str, degrees: float) -> np.ndarray:
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def make_cameras() -> tuple[Camera, Camera]:
    K = np.array([[90.0, 0, (WIDTH - 1) / 2], [0, 90.0, (HEIGHT - 1) / 2], [0, 0, 1]])
    reference = Camera(K, np.eye(3), np.zeros(3), WIDTH, HEIGHT)
    R = rotation("y", -4.0) @ rotation("x", 2.0)
    centre = np.array([0.35, -0.1, 0.05])
    source = Camera(K, R, -R @ centre, WIDTH, HEIGHT)
    return reference, source


def texture(points: np.ndarray) -> np.ndarray:
    """A smooth 3-channel texture of world x, y (wavelengths of ~10 pixels at depth 4)."""
    x, y = points[..., 0], points[..., 1]
    return np.stack(
        [0.5 + 0.5 * np.sin(14 * x) * np.cos(11 * y), 0.5 + 0.5 * np.sin(9 * x + 7 * y), 0.5 + 0.5 * np.cos(17 * y - 5 * x)],
        axis=0,
    )


def render_plane(camera: Camera, normal: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Image ``(3,H,W)`` of the textured plane ``normal . X = offset`` and its depth map ``(H,W)``."""
    rays = camera.ray_directions()
    centre = camera.center
    distance = (offset - normal @ centre) / (rays @ normal)
    points = centre + distance[..., None] * rays
    return texture(points), camera.world_to_camera(points)[..., 2]


def to_tensor(array: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array)).float()[None]


def projections(reference: Camera, source: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    return to_tensor(source.projection), to_tensor(reference.projection)


def photometric_error(warped: torch.Tensor, reference_image: np.ndarray, margin: int = 6) -> float:
    """Mean absolute difference away from the borders, over pixels the warp filled."""
    warped = warped[0].numpy()[:, margin:-margin, margin:-margin]
    target = reference_image[:, margin:-margin, margin:-margin]
    filled = np.all(warped != 0, axis=0)
    assert filled.mean() > 0.5, "the source should see most of the reference view"
    return float(np.abs(warped - target)[:, filled].mean())


@pytest.mark.parametrize("tilted", [False, True])
def test_warping_at_the_true_depth_reproduces_the_reference(tilted):
    reference, source = make_cameras()
    normal = np.array([0.25, -0.15, 1.0]) if tilted else np.array([0.0, 0.0, 1.0])
    normal = normal / np.linalg.norm(normal)
    offset = 4.0 * normal[2]
    ref_image, ref_depth = render_plane(reference, normal, offset)
    src_image, _ = render_plane(source, normal, offset)
    src_proj, ref_proj = projections(reference, source)
    depth = to_tensor(ref_depth) if tilted else torch.tensor([4.0])
    if not tilted:
        np.testing.assert_allclose(ref_depth, 4.0, rtol=1e-12)
    right = photometric_error(warp_to_reference(to_tensor(src_image), src_proj, ref_proj, depth), ref_image)
    wrong = photometric_error(warp_to_reference(to_tensor(src_image), src_proj, ref_proj, depth * 1.15), ref_image)
    assert right < 0.02
    assert wrong > 5 * right and wrong > 0.08


def test_sampling_positions_match_camera_projection():
    reference, source = make_cameras()
    src_proj, ref_proj = (torch.from_numpy(camera.projection)[None] for camera in (source, reference))
    geometry = plane_sweep_geometry(src_proj, ref_proj, HEIGHT, WIDTH, dtype=torch.float64)
    depth = 3.3
    grid = sampling_grid(geometry, torch.tensor([depth], dtype=torch.float64))[0].numpy()
    pixels = (grid + 1.0) * np.array([(WIDTH - 1) / 2, (HEIGHT - 1) / 2])
    expected, _ = source.project(reference.unproject(reference.pixel_grid(), np.full((HEIGHT, WIDTH), depth)))
    np.testing.assert_allclose(pixels, expected, atol=1e-9)


def test_pixel_centres_map_onto_pixel_centres():
    """An identity warp (same camera) returns the input exactly: integer coordinates are pixel centres."""
    reference, _ = make_cameras()
    proj = to_tensor(reference.projection)
    features = torch.randn(1, 5, HEIGHT, WIDTH)
    warped = warp_to_reference(features, proj, proj, torch.tensor([2.0]))
    torch.testing.assert_close(warped, features, atol=1e-4, rtol=0)


def test_points_behind_the_source_read_zero():
    reference, _ = make_cameras()
    # At z = 1 looking towards -z: reference points at depth 2 lie 1 unit behind it.
    behind = Camera(reference.K, rotation("y", 180.0), np.array([0.0, 0.0, 1.0]), WIDTH, HEIGHT)
    np.testing.assert_allclose(behind.center, [0.0, 0.0, 1.0], atol=1e-12)
    warped = warp_to_reference(torch.ones(1, 2, HEIGHT, WIDTH), to_tensor(behind.projection),
                               to_tensor(reference.projection), torch.tensor([2.0]))
    assert torch.count_nonzero(warped) == 0


def test_batched_sources_and_depths_equal_single_calls():
    reference, source = make_cameras()
    other = Camera(source.K, rotation("x", -3.0), np.array([-0.2, 0.1, 0.0]), WIDTH, HEIGHT)
    torch.manual_seed(0)
    features = torch.randn(2, 4, HEIGHT, WIDTH)
    src_proj = torch.cat([to_tensor(source.projection), to_tensor(other.projection)])
    ref_proj = to_tensor(reference.projection).expand(2, 4, 4)
    depths = torch.tensor([[3.0, 4.0, 5.0], [3.5, 4.5, 6.0]])
    geometry = plane_sweep_geometry(src_proj, ref_proj, HEIGHT, WIDTH)
    together = warp_with_geometry(features, geometry, depths)
    assert together.shape == (2, 4, 3, HEIGHT, WIDTH)
    for view in range(2):
        for k in range(3):
            single = warp_to_reference(features[view : view + 1], src_proj[view : view + 1], ref_proj[view : view + 1],
                                       depths[view, k : k + 1])
            torch.testing.assert_close(together[view, :, k], single[0], atol=1e-5, rtol=1e-5)
    per_pixel = depths[:, :, None, None].expand(2, 3, HEIGHT, WIDTH)
    torch.testing.assert_close(warp_with_geometry(features, geometry, per_pixel), together, atol=1e-5, rtol=1e-5)
