"""A small ray caster: per-pixel visibility, Lambertian shading with shadows, supersampled colour.

For each view it casts one ray through every pixel centre (the ground-truth depth, mask and object
index: the surface hit at the pixel centre) and ``supersample x supersample`` rays per pixel. A
pixel whose sub-samples all hit the centre's object is shaded once at its centre, with the texture
filtered to the pixel footprint; an edge pixel's colour is the average of its sub-samples (in linear
light). Colours are then sRGB-encoded. Rays are built with a camera-frame ``z`` of 1, so the ray
parameter of a hit is its depth. Objects are culled per view by the screen rectangle of their
bounding box. Shading is view-independent (Lambertian, a point
light with inverse-square fall-off, hard shadows, ambient), so the scenes are photo-consistent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from aarmvs.geometry.camera import Camera
from aarmvs.synthetic.shapes import MIN_T, Primitive
from aarmvs.synthetic.texture import Material, SolidNoise, albedo

#: Smallest cosine between ray and surface used for the texture footprint (grazing views).
_MIN_FOOTPRINT_COSINE = 0.2


@dataclass(frozen=True)
class SceneObject:
    """One named, textured primitive. ``role`` tags what it exercises (``"thin"``, ``"low_texture"``, ...)."""

    name: str
    primitive: Primitive
    material: Material
    role: str = "object"
    casts_shadow: bool = True


@dataclass(frozen=True)
class Lighting:
    """A point light (world position, intensity at ``reference_distance``) plus ambient light."""

    position: tuple[float, float, float]
    diffuse: float = 0.85
    ambient: float = 0.25
    reference_distance: float = 1000.0
    shadows: bool = True


@dataclass
class SceneModel:
    """The objects, the light and the background colour (linear RGB) of a synthetic scene."""

    objects: list[SceneObject]
    lighting: Lighting
    background: tuple[float, float, float] = (0.02, 0.02, 0.025)
    _noises: dict[int, SolidNoise] = field(default_factory=dict, repr=False)

    def noise(self, seed: int) -> SolidNoise:
        """The solid noise of a material seed (built once)."""
        if seed not in self._noises:
            self._noises[seed] = SolidNoise(seed)
        return self._noises[seed]

    def index(self, name: str) -> int:
        """Index of the object called ``name``."""
        return [obj.name for obj in self.objects].index(name)


@dataclass(frozen=True)
class RenderedView:
    """One rendered view: ``image`` uint8 (H, W, 3) and, per pixel centre, the surface hit there:
    ``depth`` float32 (0 where nothing is hit), ``mask`` bool, ``object_ids`` int16 (-1 for none),
    world ``points`` float64 and ``normals`` float32 (H, W, 3) and the pixel ``footprint`` on the
    surface (world units)."""

    image: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    object_ids: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    footprint: np.ndarray


@dataclass(frozen=True)
class _RayGrid:
    """Rays through a regular grid of image points: ``us`` (W'), ``vs`` (H'), directions (H', W', 3)."""

    camera: Camera
    us: np.ndarray
    vs: np.ndarray

    @cached_property
    def directions(self) -> np.ndarray:
        # World direction of pixel (u, v): R^T K^-1 (u, v, 1), as an outer sum over the grid axes.
        # K's last row is (0, 0, 1), so the camera-frame z of every direction is 1.
        M = self.camera.R.T @ np.linalg.inv(self.camera.K)
        return M[:, 0] * self.us[None, :, None] + (M[:, 1] * self.vs[:, None, None] + M[:, 2])

    def window(self, primitive: Primitive) -> tuple[slice, slice]:
        """Rows and columns of the grid whose rays can hit ``primitive`` (its projected bounding box)."""
        uv, z = self.camera.project(primitive.bounding_corners())
        if np.any(z <= MIN_T):
            return slice(0, len(self.vs)), slice(0, len(self.us))
        (u0, v0), (u1, v1) = uv.min(0) - 1.0, uv.max(0) + 1.0
        cols = slice(np.searchsorted(self.us, u0), np.searchsorted(self.us, u1, side="right"))
        rows = slice(np.searchsorted(self.vs, v0), np.searchsorted(self.vs, v1, side="right"))
        return rows, cols


def _cast(model: SceneModel, grid: _RayGrid) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit per grid ray: ``(t (H', W'), object index (H', W') int16, -1 for none)``."""
    shape = (len(grid.vs), len(grid.us))
    best = np.full(shape, np.inf)
    ids = np.full(shape, -1, dtype=np.int16)
    origin = grid.camera.center
    for index, obj in enumerate(model.objects):
        rows, cols = grid.window(obj.primitive)
        if rows.start >= rows.stop or cols.start >= cols.stop:
            continue
        t = obj.primitive.intersect(origin, grid.directions[rows, cols])
        closer = t < best[rows, cols]
        best[rows, cols] = np.where(closer, t, best[rows, cols])
        ids[rows, cols] = np.where(closer, index, ids[rows, cols])
    return best, ids


def _in_shadow(model: SceneModel, points: np.ndarray, normals: np.ndarray, skip: int) -> np.ndarray:
    """Whether the segment from each surface point to the light is blocked by another object."""
    light = np.asarray(model.lighting.position, dtype=np.float64)
    origins = points + 1e-3 * normals
    to_light = light - origins  # t in (0, 1) reaches the light
    distance = np.linalg.norm(to_light, axis=1)
    blocked = np.zeros(len(points), dtype=bool)
    occluders = [i for i, obj in enumerate(model.objects) if obj.casts_shadow and i != skip]
    if not occluders:
        return blocked
    # Prefilter by each occluder's bounding sphere, seen from the light as a cone: one matrix product.
    centres = np.stack([model.objects[i].primitive.centre for i in occluders]) - light
    centre_distance = np.linalg.norm(centres, axis=1)
    radii = np.array([model.objects[i].primitive.bounding_radius() for i in occluders])
    cone_cosine = np.sqrt(np.clip(1.0 - (radii / centre_distance) ** 2, 0.0, 1.0))
    cosines = np.einsum("ni,ki->nk", -to_light / distance[:, None], centres / centre_distance[:, None])
    candidates = (cosines >= cone_cosine) & (distance[:, None] > centre_distance - radii)
    for column, index in enumerate(occluders):
        near = candidates[:, column] & ~blocked
        if not near.any():
            continue
        t = model.objects[index].primitive.intersect(origins[near], to_light[near])
        blocked[np.flatnonzero(near)[t < 1.0]] = True
    return blocked


def surface_colour(
    model: SceneModel, index: int, points: np.ndarray, normals: np.ndarray, footprint: np.ndarray
) -> np.ndarray:
    """Linear RGB ``(N, 3)`` of object ``index`` at its world surface ``points`` (shaded, shadowed).

    ``footprint`` is the sample spacing on the surface in world units (sets the texture filter).
    """
    obj = model.objects[index]
    local_points = obj.primitive.to_local(points)
    base = albedo(obj.material, model.noise(obj.material.noise_seed), local_points, footprint)
    light = np.asarray(model.lighting.position, dtype=np.float64)
    to_light = light - points
    distance = np.linalg.norm(to_light, axis=1)
    lambert = np.clip(np.einsum("ij,ij->i", normals, to_light) / distance, 0.0, None)
    lambert *= (model.lighting.reference_distance / distance) ** 2
    if model.lighting.shadows:
        lambert[_in_shadow(model, points, normals, index)] = 0.0
    light_level = model.lighting.ambient + model.lighting.diffuse * lambert
    return base * light_level[:, None].astype(np.float32)


def _hit_geometry(
    model: SceneModel, grid: _RayGrid, t: np.ndarray, where: np.ndarray, index: int, pixel_step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points, normals and texture footprints of the grid hits ``where`` on object ``index``."""
    directions = grid.directions[where]
    depth = t[where]
    points = grid.camera.center + depth[:, None] * directions
    normals = model.objects[index].primitive.normals(points)
    ray_length = np.linalg.norm(directions, axis=1)
    cosine = np.abs(np.einsum("ij,ij->i", normals, directions)) / ray_length
    focal = 0.5 * (grid.camera.K[0, 0] + grid.camera.K[1, 1])
    # Geometric mean of the foreshortened footprint axes (1 and 1/cos pixel steps).
    footprint = depth * ray_length * pixel_step / focal / np.sqrt(np.maximum(cosine, _MIN_FOOTPRINT_COSINE))
    return points, normals, footprint


def _shade(
    model: SceneModel, grid: _RayGrid, t: np.ndarray, ids: np.ndarray, pixel_step: float, select: np.ndarray
) -> np.ndarray:
    """Linear RGB ``(H', W', 3)`` of the grid hits where ``select`` (background colour elsewhere).

    ``pixel_step`` is the grid spacing in pixels (sets the texture footprint).
    """
    colour = np.empty(t.shape + (3,), dtype=np.float32)
    colour[...] = np.asarray(model.background, dtype=np.float32)
    for index in np.unique(ids[select & (ids >= 0)]):
        where = (ids == index) & select
        points, normals, footprint = _hit_geometry(model, grid, t, where, int(index), pixel_step)
        colour[where] = surface_colour(model, int(index), points, normals, footprint)
    return colour


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear ``[0, 1]`` to 8-bit sRGB."""
    linear = np.clip(linear, 0.0, 1.0)
    encoded = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * np.power(linear, 1 / 2.4) - 0.055)
    return np.round(encoded * 255.0).astype(np.uint8)


def render_view(model: SceneModel, camera: Camera, supersample: int = 2) -> RenderedView:
    """Renders one view of ``model`` through ``camera`` (see the module docstring)."""
    width, height = camera.width, camera.height
    centres = _RayGrid(camera, np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    depth, ids = _cast(model, centres)
    mask = ids >= 0
    points = np.zeros((height, width, 3), dtype=np.float64)
    normals = np.zeros((height, width, 3), dtype=np.float32)
    footprint = np.zeros((height, width), dtype=np.float32)
    for index in np.unique(ids[mask]):
        where = ids == index
        points[where], normals[where], footprint[where] = _hit_geometry(model, centres, depth, where, int(index), 1.0)

    # Adaptive supersampling: pixels whose s x s sub-samples all hit the centre's object are shaded
    # once at the centre (the texture is already filtered to the pixel footprint); the others (object
    # and mask edges) are the average of their sub-samples.
    s = int(supersample)
    offsets = (np.arange(s) + 0.5) / s - 0.5
    sub = _RayGrid(
        camera,
        (np.arange(width)[:, None] + offsets[None, :]).ravel(),
        (np.arange(height)[:, None] + offsets[None, :]).ravel(),
    )
    sub_t, sub_ids = _cast(model, sub)
    blocks = sub_ids.reshape(height, s, width, s)
    edge = np.any(blocks != ids[:, None, :, None], axis=(1, 3))
    colour = _shade(model, centres, depth, ids, 1.0, select=~edge)
    sub_select = np.repeat(np.repeat(edge, s, axis=0), s, axis=1)
    sub_colour = _shade(model, sub, sub_t, sub_ids, 1.0 / s, select=sub_select)
    colour[edge] = sub_colour.reshape(height, s, width, s, 3).mean(axis=(1, 3))[edge]
    return RenderedView(
        image=srgb_encode(colour),
        depth=np.where(mask, depth, 0.0).astype(np.float32),
        mask=mask,
        object_ids=ids,
        points=points,
        normals=normals,
        footprint=footprint,
    )
