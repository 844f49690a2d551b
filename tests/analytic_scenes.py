"""Analytic scenes with exact depth (planes, spheres seen by cameras on an arc), shared by the filtering and fusion tests."""

from __future__ import annotations

import numpy as np
import torch

from aarmvs.geometry.camera import Camera

WIDTH, HEIGHT, FOCAL = 160, 120, 150.0
PLANE_NORMAL = np.array([0.2, -0.1, -1.0]) / np.linalg.norm([0.2, -0.1, -1.0])  # faces the cameras


def look_at(centre, target, width=WIDTH, height=HEIGHT, focal=FOCAL) -> Camera:
    """A camera at ``centre`` facing ``target`` (image y along world +y)."""
    centre = np.asarray(centre, float)
    forward = np.asarray(target, float) - centre
    forward /= np.linalg.norm(forward)
    right = np.cross([0.0, 1.0, 0.0], forward)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    K = np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(K, rotation, -rotation @ centre, width, height)


def arc_cameras(count: int, spread: float = 0.4, distance: float = 600.0, **size) -> list[Camera]:
    """``count`` cameras on an arc around the origin, all facing it."""
    return [
        look_at((distance * np.sin(a), 40 * np.cos(3 * a), -distance * np.cos(a)), (0, 0, 0), **size)
        for a in np.linspace(-spread, spread, count)
    ]


def pixel_rays(camera: Camera) -> np.ndarray:
    """World directions through every pixel, scaled so that the camera-frame z is 1."""
    grid = camera.pixel_grid()
    return np.concatenate([grid, np.ones_like(grid[..., :1])], -1) @ np.linalg.inv(camera.K).T @ camera.R


def plane_depth(camera: Camera, normal=PLANE_NORMAL, offset: float = 0.0) -> np.ndarray:
    """Exact depth of the plane ``normal . X = offset``."""
    return (offset - normal @ camera.center) / (pixel_rays(camera) @ normal)


def sphere_depth(camera: Camera, centre=np.zeros(3), radius: float = 150.0) -> np.ndarray:
    """Exact depth of a sphere; 0 where the ray misses it."""
    rays, offset = pixel_rays(camera), camera.center - centre
    a, b = (rays * rays).sum(-1), 2 * (rays @ offset)
    disc = b * b - 4 * a * (offset @ offset - radius**2)
    with np.errstate(invalid="ignore"):
        depth = (-b - np.sqrt(disc)) / (2 * a)
    return np.where(disc >= 0, depth, 0.0)


def as_tensor(depth: np.ndarray) -> torch.Tensor:
    return torch.tensor(depth, dtype=torch.float32)


def plane_depths(cameras: list[Camera]) -> list[torch.Tensor]:
    return [as_tensor(plane_depth(c)) for c in cameras]


def perturb_world_region(depth: np.ndarray, camera: Camera, factor: float, x_min: float = 40.0) -> np.ndarray:
    """Depths of the pixels whose surface point has world x > ``x_min``, scaled by ``factor``."""
    points = camera.backproject(depth)
    return np.where(points[..., 0] > x_min, depth * factor, depth)


def seen_count(ref: Camera, depth: np.ndarray, sources: list[Camera], margin: float) -> np.ndarray:
    """How many sources see each reference pixel's surface point ``margin`` px inside their image."""
    points = ref.backproject(depth)
    count = np.zeros(depth.shape, int)
    for cam in sources:
        uv, z = cam.project(points)
        inside = (z > 0) & (uv[..., 0] >= margin) & (uv[..., 0] <= cam.width - 1 - margin)
        count += inside & (uv[..., 1] >= margin) & (uv[..., 1] <= cam.height - 1 - margin)
    return count


def world_x(camera: Camera, depth: np.ndarray) -> np.ndarray:
    return camera.backproject(depth)[..., 0]
