"""The camera model: projection identities and the intrinsics of resized, cropped and padded images."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from aarmvs.geometry.camera import Camera


def rotation(ax: float, ay: float, az: float) -> np.ndarray:
    cx, cy, cz, sx, sy, sz = np.cos(ax), np.cos(ay), np.cos(az), np.sin(ax), np.sin(ay), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


@pytest.fixture
def camera() -> Camera:
    K = np.array([[500.0, 0.3, 161.7], [0, 505.0, 118.2], [0, 0, 1]])
    return Camera(K, rotation(0.1, -0.3, 0.05), np.array([10.0, -20.0, 600.0]), 320, 240)


def test_backproject_then_project_is_identity(camera: Camera) -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(400, 900, size=(camera.height, camera.width))
    points = camera.backproject(depth)
    uv, z = camera.project(points)
    np.testing.assert_allclose(uv, camera.pixel_grid(), atol=1e-8)
    np.testing.assert_allclose(z, depth, rtol=1e-12)


def test_projection_matrix_matches_project(camera: Camera) -> None:
    points = np.array([[1.0, 2.0, 3.0], [-50.0, 20.0, 10.0]])
    uvw = np.c_[points, np.ones(2)] @ camera.projection.T
    uv, z = camera.project(points)
    np.testing.assert_allclose(uvw[:, :2] / uvw[:, 2:3], uv, rtol=1e-12)
    np.testing.assert_allclose(uvw[:, 2], z, rtol=1e-12)
    np.testing.assert_allclose(camera.world_to_camera(camera.center), 0, atol=1e-9)


def test_from_projection_recovers_k_r_t(camera: Camera) -> None:
    recovered = Camera.from_projection(3.7 * camera.projection, camera.width, camera.height)
    np.testing.assert_allclose(recovered.K, camera.K, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(recovered.R, camera.R, atol=1e-12)
    np.testing.assert_allclose(recovered.t, camera.t, rtol=1e-9)


def sample(image: np.ndarray, uv: np.ndarray) -> float:
    """Bilinear lookup at pixel coordinates (pixel centres at integers)."""
    u, v = uv
    u0, v0 = int(np.floor(u)), int(np.floor(v))
    a, b = u - u0, v - v0
    return float(
        (1 - a) * (1 - b) * image[v0, u0] + a * (1 - b) * image[v0, u0 + 1]
        + (1 - a) * b * image[v0 + 1, u0] + a * b * image[v0 + 1, u0 + 1]
    )


def ramp_image(camera: Camera) -> np.ndarray:
    """An image whose value is a linear function of the continuous pixel position."""
    grid = camera.pixel_grid()
    return 0.37 * grid[..., 0] + 1.3 * grid[..., 1] + 5.0


def test_resize_crop_pad_keep_a_point_on_the_same_content(camera: Camera) -> None:
    image = ramp_image(camera)
    point = camera.unproject(np.array([150.3, 101.8]), np.array(700.0))
    expected = sample(image, camera.project(point)[0])

    tensor = torch.from_numpy(image)[None, None]
    resized = F.interpolate(tensor, size=(96, 128), mode="bilinear", align_corners=False)[0, 0].numpy()
    small = camera.resized(128, 96, "exact")
    assert sample(resized, small.project(point)[0]) == pytest.approx(expected, abs=1e-9)

    crop = small.cropped(left=8, top=4, width=100, height=80)
    cropped = resized[4:84, 8:108]
    assert sample(cropped, crop.project(point)[0]) == pytest.approx(expected, abs=1e-9)

    pad = crop.padded(left=3, top=5, right=2, bottom=1)
    padded = np.pad(cropped, ((5, 1), (3, 2)))
    assert (pad.width, pad.height) == (105, 86)
    assert sample(padded, pad.project(point)[0]) == pytest.approx(expected, abs=1e-9)


def test_mvsnet_resize_convention_is_off_by_half_a_pixel_times_one_minus_scale(camera: Camera) -> None:
    exact = camera.resized(160, 120, "exact")
    mvsnet = camera.resized(160, 120, "mvsnet")
    np.testing.assert_allclose(mvsnet.K[:2, 2] - exact.K[:2, 2], [0.25, 0.25])
    scaled = camera.scaled(0.5, "mvsnet")
    np.testing.assert_allclose(scaled.K, mvsnet.K)
    assert scaled.size == (160, 120)
    with pytest.raises(ValueError):
        camera.resized(10, 10, "corner")  # type: ignore[arg-type]


def test_ray_directions_are_unit_and_point_through_pixels(camera: Camera) -> None:
    rays = camera.ray_directions()
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0)
    points = camera.center + 250.0 * rays
    uv, z = camera.project(points)
    np.testing.assert_allclose(uv, camera.pixel_grid(), atol=1e-8)
    assert np.all(z > 0)
