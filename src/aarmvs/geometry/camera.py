"""The one camera model of aarmvs.

A pinhole camera with intrinsics ``K`` (3x3) and a world-to-camera pose ``x_cam = R @ x_world + t``.
Depth is the camera-frame ``z``. Pixel convention: the centre of pixel ``(col, row)`` is at image
coordinates ``u = col, v = row`` (integer coordinates are pixel centres; the image spans
``[-0.5, W - 0.5] x [-0.5, H - 0.5]``).

Resizing an image from ``W x H`` to ``W' x H'`` with pixel-centre-aligned interpolation (OpenCV
``INTER_LINEAR``, ``torch`` ``align_corners=False``) maps ``u -> sx * (u + 0.5) - 0.5``: the
``"exact"`` convention. The MVSNet tools (and so the released AA-RMVSNet weights and the reference
outputs) scale ``fx, fy, cx, cy`` by the same factor instead (``u -> s * u``), the ``"mvsnet"``
convention, which is off by ``0.5 * (1 - s)`` pixels. Both are offered; see ``docs/conventions.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aarmvs.geometry.conventions import ResizeConvention


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: intrinsics ``K``, world-to-camera rotation ``R`` and translation ``t``."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "t", np.asarray(self.t, dtype=np.float64).reshape(3))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # Construction and matrices ---------------------------------------------------------------
    @classmethod
    def from_extrinsic(cls, K: np.ndarray, extrinsic: np.ndarray, width: int, height: int) -> "Camera":
        """From a 3x3 ``K`` and a 4x4 (or 3x4) world-to-camera matrix."""
        extrinsic = np.asarray(extrinsic, dtype=np.float64)
        return cls(K, extrinsic[:3, :3], extrinsic[:3, 3], width, height)

    @classmethod
    def from_projection(cls, P: np.ndarray, width: int, height: int) -> "Camera":
        """From a 3x4 (or 4x4) projection ``K [R | t]`` (up to scale), by RQ decomposition."""
        P = np.asarray(P, dtype=np.float64)[:3, :4]
        M = P[:, :3]
        # RQ decomposition through QR of the flipped, transposed matrix.
        flip = np.flipud(np.eye(3))
        q, r = np.linalg.qr((flip @ M).T)
        K = flip @ r.T @ flip
        R = flip @ q.T
        signs = np.diag(np.sign(np.diag(K)))
        K, R = K @ signs, signs @ R
        scale = K[2, 2]
        K = K / scale
        t = np.linalg.solve(K, P[:, 3] / scale)
        if np.linalg.det(R) < 0:
            R, t = -R, -t
        return cls(K, R, t, width, height)

    @property
    def extrinsic(self) -> np.ndarray:
        """4x4 world-to-camera matrix."""
        E = np.eye(4)
        E[:3, :3], E[:3, 3] = self.R, self.t
        return E

    @property
    def projection(self) -> np.ndarray:
        """4x4 ``[[K [R | t]], [0 0 0 1]]``: world to (u*z, v*z, z, 1)."""
        P = np.eye(4)
        P[:3, :4] = self.K @ self.extrinsic[:3, :4]
        return P

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return self.width, self.height

    # Points -------------------------------------------------------------------------------------
    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """``(..., 3)`` world points to camera coordinates."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(..., 3)`` world points to pixel coordinates ``(..., 2)`` and depths ``(...)``."""
        cam = self.world_to_camera(points)
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = cam @ self.K.T
            uv = uvw[..., :2] / uvw[..., 2:3]
        return uv, z

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` at camera-frame depths ``(...)`` to world points."""
        uv = np.asarray(uv, dtype=np.float64)
        depth = np.asarray(depth, dtype=np.float64)
        homogeneous = np.concatenate([uv, np.ones_like(uv[..., :1])], axis=-1)
        rays = homogeneous @ np.linalg.inv(self.K).T
        cam = rays * depth[..., None]
        return (cam - self.t) @ self.R

    def pixel_grid(self) -> np.ndarray:
        """``(H, W, 2)`` pixel-centre coordinates ``(u, v)``."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return np.stack([u, v], axis=-1)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """A ``(H, W)`` depth map to ``(H, W, 3)`` world points (one per pixel centre)."""
        depth = np.asarray(depth)
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth map {depth.shape} does not match camera {self.height}x{self.width}")
        return self.unproject(self.pixel_grid(), depth)

    def ray_directions(self) -> np.ndarray:
        """``(H, W, 3)`` world-frame unit ray directions through each pixel centre."""
        homogeneous = np.concatenate([self.pixel_grid(), np.ones((self.height, self.width, 1))], axis=-1)
        rays = homogeneous @ np.linalg.inv(self.K).T @ self.R
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    # Image changes --------------------------------------------------------------------------------
    def resized(self, width: int, height: int, convention: ResizeConvention = "exact") -> "Camera":
        """The camera of this image resized to ``width x height``."""
        K = _scale_intrinsics(self.K, width / self.width, height / self.height, convention)
        return Camera(K, self.R, self.t, width, height)

    def scaled(self, scale: float, convention: ResizeConvention = "exact") -> "Camera":
        """Resized by one factor, the size rounded down as ``int(size * scale)`` (the MVSNet tools).

        The intrinsics follow the factor itself, not the rounded size.
        """
        K = _scale_intrinsics(self.K, scale, scale, convention)
        return Camera(K, self.R, self.t, int(self.width * scale), int(self.height * scale))

    def cropped(self, left: int, top: int, width: int, height: int) -> "Camera":
        """The camera of the crop ``[left, left + width) x [top, top + height)``."""
        K = self.K.copy()
        K[0, 2] -= left
        K[1, 2] -= top
        return Camera(K, self.R, self.t, width, height)

    def padded(self, left: int, top: int, right: int, bottom: int) -> "Camera":
        """The camera of the image padded by the given pixel counts on each side."""
        K = self.K.copy()
        K[0, 2] += left
        K[1, 2] += top
        return Camera(K, self.R, self.t, self.width + left + right, self.height + top + bottom)


def _scale_intrinsics(K: np.ndarray, sx: float, sy: float, convention: ResizeConvention) -> np.ndarray:
    """Intrinsics of an image resized by ``(sx, sy)`` under the given pixel convention."""
    if convention not in ("exact", "mvsnet"):
        raise ValueError(f"unknown resize convention {convention!r}")
    K = K.copy()
    K[0, :] *= sx
    K[1, :] *= sy
    if convention == "exact":
        K[0, 2] += 0.5 * sx - 0.5
        K[1, 2] += 0.5 * sy - 0.5
    return K
