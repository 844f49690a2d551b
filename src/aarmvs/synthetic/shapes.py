"""Analytic ray-primitive intersections for the synthetic scenes.

Every primitive lives in its own local frame: ``x_world = rotation @ x_local + centre``. Rays are
given as world origins ``(..., 3)`` and world directions ``(..., 3)`` (any length, not necessarily
unit); ``intersect`` returns the ray parameter ``t`` of the nearest hit in front of the origin
(``t > MIN_T``) or ``inf``. With directions whose camera-frame ``z`` is 1, ``t`` is the depth.
``normals`` gives outward unit normals at given surface points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Smallest accepted ray parameter: hits closer than this to the origin are ignored.
MIN_T = 1e-6


def right_multiply(vectors: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``vectors @ matrix`` for ``(..., 3)`` vectors, without BLAS (whose thread start-up dominates
    for these skinny products on a busy machine)."""
    return np.einsum("...i,ij->...j", vectors, matrix)


def rotation_z(angle_deg: float) -> np.ndarray:
    """Rotation about the world ``z`` axis (up) by ``angle_deg`` degrees."""
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_x(angle_deg: float) -> np.ndarray:
    """Rotation about the world ``x`` axis by ``angle_deg`` degrees."""
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class Primitive:
    """Base class: a pose (local-to-world rotation and centre) and the local-frame geometry."""

    centre: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", np.asarray(self.centre, dtype=np.float64).reshape(3))
        object.__setattr__(self, "rotation", np.asarray(self.rotation, dtype=np.float64).reshape(3, 3))

    # Frames ---------------------------------------------------------------------------------------
    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` to the local frame."""
        return right_multiply(points - self.centre, self.rotation)

    def directions_to_local(self, directions: np.ndarray) -> np.ndarray:
        """World directions ``(..., 3)`` to the local frame."""
        return right_multiply(directions, self.rotation)

    def normals_to_world(self, normals: np.ndarray) -> np.ndarray:
        """Local normals ``(..., 3)`` to the world frame."""
        return right_multiply(normals, self.rotation.T)

    # Geometry (overridden) ------------------------------------------------------------------------
    def local_corners(self) -> np.ndarray:
        """``(8, 3)`` corners of a local bounding box."""
        raise NotImplementedError

    def local_intersect(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Nearest ``t`` in the local frame (``inf`` for a miss)."""
        raise NotImplementedError

    def local_normals(self, points: np.ndarray) -> np.ndarray:
        """Outward unit normals at local surface points."""
        raise NotImplementedError

    # Public API -----------------------------------------------------------------------------------
    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Nearest hit ``t > MIN_T`` of world rays (``inf`` where the ray misses)."""
        return self.local_intersect(self.to_local(origins), self.directions_to_local(directions))

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Outward unit world normals at world surface points ``(..., 3)``."""
        return self.normals_to_world(self.local_normals(self.to_local(points)))

    def bounding_corners(self) -> np.ndarray:
        """``(8, 3)`` world corners of a box containing the primitive."""
        return self.local_corners() @ self.rotation.T + self.centre

    def bounding_radius(self) -> float:
        """Radius of a sphere about ``centre`` containing the primitive."""
        return float(np.linalg.norm(self.local_corners(), axis=1).max())


def _box_corners(half: np.ndarray) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    return signs * half


def _nearest_positive(*candidates: np.ndarray) -> np.ndarray:
    """Elementwise smallest candidate above ``MIN_T`` (candidates hold ``inf`` or ``nan`` for none)."""
    best = np.full(np.shape(candidates[0]), np.inf)
    for t in candidates:
        valid = t > MIN_T  # nan compares False
        np.minimum(best, np.where(valid, t, np.inf), out=best)
    return best


@dataclass(frozen=True)
class Rectangle(Primitive):
    """A one-sided rectangle in the local ``z = 0`` plane, ``|x| <= half_x, |y| <= half_y``, normal ``+z``."""

    half_x: float = 1.0
    half_y: float = 1.0

    def local_corners(self) -> np.ndarray:
        return _box_corners(np.array([self.half_x, self.half_y, 0.0]))

    def local_intersect(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -origins[..., 2] / directions[..., 2]
        x = origins[..., 0] + t * directions[..., 0]
        y = origins[..., 1] + t * directions[..., 1]
        inside = (np.abs(x) <= self.half_x) & (np.abs(y) <= self.half_y)
        return np.where(inside & (t > MIN_T), t, np.inf)

    def local_normals(self, points: np.ndarray) -> np.ndarray:
        normals = np.zeros_like(points)
        normals[..., 2] = 1.0
        return normals


@dataclass(frozen=True)
class Sphere(Primitive):
    """A sphere of ``radius`` about ``centre``."""

    radius: float = 1.0

    def local_corners(self) -> np.ndarray:
        return _box_corners(np.full(3, self.radius))

    def bounding_radius(self) -> float:
        return float(self.radius)

    def local_intersect(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        a = np.einsum("...i,...i->...", directions, directions)
        b = np.einsum("...i,...i->...", origins, directions)
        c = np.einsum("...i,...i->...", origins, origins) - self.radius**2
        discriminant = b * b - a * c
        with np.errstate(invalid="ignore"):
            root = np.sqrt(discriminant)
        near = (-b - root) / a
        far = (-b + root) / a
        return _nearest_positive(near, far)

    def local_normals(self, points: np.ndarray) -> np.ndarray:
        return points / np.linalg.norm(points, axis=-1, keepdims=True)


@dataclass(frozen=True)
class Box(Primitive):
    """An axis-aligned box (in the local frame) with half extents ``half``."""

    half: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def local_corners(self) -> np.ndarray:
        return _box_corners(np.asarray(self.half, dtype=np.float64))

    def local_intersect(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        half = np.asarray(self.half, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            inverse = 1.0 / directions
            t1 = (-half - origins) * inverse
            t2 = (half - origins) * inverse
        # fmin/fmax skip the nan of a zero direction component whose origin lies on a slab plane.
        t_near = np.fmax.reduce(np.fmin(t1, t2), axis=-1)
        t_far = np.fmin.reduce(np.fmax(t1, t2), axis=-1)
        hit = (t_near <= t_far) & (t_far > MIN_T)
        t = np.where(t_near > MIN_T, t_near, t_far)
        return np.where(hit, t, np.inf)

    def local_normals(self, points: np.ndarray) -> np.ndarray:
        half = np.asarray(self.half, dtype=np.float64)
        relative = np.abs(points) / half
        axis = np.argmax(relative, axis=-1)
        normals = np.zeros_like(points)
        np.put_along_axis(normals, axis[..., None], 1.0, axis=-1)
        return normals * np.sign(points)


@dataclass(frozen=True)
class Cylinder(Primitive):
    """A capped cylinder around the local ``z`` axis: ``x^2 + y^2 <= radius^2, |z| <= half_height``."""

    radius: float = 1.0
    half_height: float = 1.0

    def local_corners(self) -> np.ndarray:
        return _box_corners(np.array([self.radius, self.radius, self.half_height]))

    def local_intersect(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        ox, oy, oz = origins[..., 0], origins[..., 1], origins[..., 2]
        dx, dy, dz = directions[..., 0], directions[..., 1], directions[..., 2]
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - self.radius**2
        with np.errstate(divide="ignore", invalid="ignore"):
            root = np.sqrt(b * b - a * c)
            side_near = (-b - root) / a
            side_far = (-b + root) / a
            caps = [(z - oz) / dz for z in (-self.half_height, self.half_height)]
            candidates = []
            for t in (side_near, side_far):
                z = oz + t * dz
                candidates.append(np.where(np.abs(z) <= self.half_height, t, np.inf))
            for t in caps:  # inf * 0 (rays parallel to the caps) gives nan: no hit
                x, y = ox + t * dx, oy + t * dy
                candidates.append(np.where(x * x + y * y <= self.radius**2, t, np.inf))
        return _nearest_positive(*candidates)

    def local_normals(self, points: np.ndarray) -> np.ndarray:
        radial = np.linalg.norm(points[..., :2], axis=-1)
        on_cap = np.abs(np.abs(points[..., 2]) - self.half_height) < np.abs(radial - self.radius)
        normals = np.zeros_like(points)
        with np.errstate(invalid="ignore", divide="ignore"):
            normals[..., 0] = points[..., 0] / radial
            normals[..., 1] = points[..., 1] / radial
        normals[on_cap] = 0.0
        normals[..., 2] = np.where(on_cap, np.sign(points[..., 2]), 0.0)
        return normals
