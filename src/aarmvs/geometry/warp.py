"""Plane-sweep warping of source feature maps into the reference view (differentiable homography).

For a reference pixel ``x = (u, v, 1)`` and a fronto-parallel plane at reference depth ``d``, the
source pixel is the de-homogenised ``p(d) = rot @ x * d + trans`` with ``[rot | trans]`` the top 3x4
of ``src_proj @ inv(ref_proj)`` (both 4x4 world-to-pixel ``[[K [R|t]], [0 0 0 1]]``). The rays
``rot @ x`` do not depend on the depth, so :func:`plane_sweep_geometry` computes them once per view
pair and every further depth costs one multiply-add, a division and one ``grid_sample``. The
arithmetic runs in the features' precision (float32 normally, as in the authors' code, whose
rounding the released weights' reference outputs carry; float64 for a double sweep).

Pixel convention: integer coordinates are pixel centres, so normalised sampling coordinates are
``2 u / (W - 1) - 1`` with ``align_corners=True`` (the authors' homography warp, see
``docs/conventions.md``). Samples outside the source image, and points behind the source camera,
read zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

#: Points whose source-camera depth is below this (in the units of the projection) read zeros.
MIN_SOURCE_DEPTH = 1e-6
# A normalised coordinate far outside [-1, 1]: grid_sample returns zero there.
_OUTSIDE = 4.0


@dataclass(frozen=True)
class SweepGeometry:
    """Depth-independent part of the warp of ``B`` source views into their reference views.

    ``rays`` is ``(B, 3, H*W)``: ``rot @ (u, v, 1)`` for every reference pixel; ``trans`` is ``(B, 3, 1)``.
    The source point at depth ``d`` is ``rays * d + trans``.
    """

    rays: torch.Tensor
    trans: torch.Tensor
    height: int
    width: int

    @property
    def batch(self) -> int:
        return self.rays.shape[0]

    def views(self, start: int, stop: int) -> "SweepGeometry":
        """The geometry of views ``start .. stop-1`` only."""
        return SweepGeometry(self.rays[start:stop], self.trans[start:stop], self.height, self.width)


def relative_projection(
    src_proj: torch.Tensor, ref_proj: torch.Tensor, dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(rot (B,3,3), trans (B,3,1))`` of ``src_proj @ inv(ref_proj)``, computed in ``dtype``.

    float32 (as the authors' code does) keeps the rounding of the reference outputs; pass float64 for
    a double-precision sweep.
    """
    proj = src_proj.to(dtype) @ torch.linalg.inv(ref_proj.to(dtype))
    return proj[:, :3, :3], proj[:, :3, 3:4]


def plane_sweep_geometry(
    src_proj: torch.Tensor, ref_proj: torch.Tensor, height: int, width: int, dtype: torch.dtype = torch.float32
) -> SweepGeometry:
    """Precomputes the rays of a ``height x width`` reference view for ``B`` (source, reference) pairs.

    ``src_proj`` and ``ref_proj`` are ``(B, 4, 4)`` world-to-pixel matrices at the feature resolution.
    """
    rot, trans = relative_projection(src_proj, ref_proj, dtype)
    device = src_proj.device
    rows, cols = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device), torch.arange(width, dtype=dtype, device=device), indexing="ij"
    )
    pixels = torch.stack([cols.reshape(-1), rows.reshape(-1), torch.ones(height * width, dtype=dtype, device=device)])
    return SweepGeometry((rot @ pixels).contiguous(), trans.contiguous(), height, width)


def depth_planes(depth: torch.Tensor, geometry: SweepGeometry) -> torch.Tensor:
    """Depth as ``(B, K, 1, H*W or 1)`` from ``(B,)``, ``(B,K)``, ``(B,H,W)`` or ``(B,K,H,W)``."""
    batch, pixels = geometry.batch, geometry.height * geometry.width
    if depth.dim() == 1:
        return depth.view(batch, 1, 1, 1)
    if depth.dim() == 2:
        return depth.view(batch, -1, 1, 1)
    if depth.dim() == 3:
        return depth.reshape(batch, 1, 1, pixels)
    if depth.dim() == 4:
        return depth.reshape(batch, depth.shape[1], 1, pixels)
    raise ValueError(f"depth must have 1 to 4 dimensions, got shape {tuple(depth.shape)}")


def sampling_grid(geometry: SweepGeometry, depth: torch.Tensor) -> torch.Tensor:
    """Normalised ``grid_sample`` coordinates ``(B, K*H, W, 2)`` of ``K`` depth planes (``K=1`` for 1D/3D depth)."""
    depth = depth_planes(depth.to(geometry.rays.dtype), geometry)
    # Same operation order as the authors' warp (multiply, add, divide, normalise), so that float32
    # rounding matches the reference outputs as closely as possible.
    points = geometry.rays.unsqueeze(1) * depth + geometry.trans.unsqueeze(1)  # (B, K, 3, H*W)
    z = points[:, :, 2:3]
    in_front = z > MIN_SOURCE_DEPTH
    xy = points[:, :, :2] / torch.where(in_front, z, 1.0)
    half_size = torch.tensor(
        [(geometry.width - 1) / 2 or 1.0, (geometry.height - 1) / 2 or 1.0], dtype=xy.dtype, device=xy.device
    ).view(1, 1, 2, 1)
    normalised = torch.where(in_front, xy / half_size - 1.0, _OUTSIDE)
    planes = normalised.shape[1]
    grid = normalised.view(geometry.batch, planes, 2, geometry.height, geometry.width).permute(0, 1, 3, 4, 2)
    return grid.reshape(geometry.batch, planes * geometry.height, geometry.width, 2)


def warp_with_geometry(src_feat: torch.Tensor, geometry: SweepGeometry, depth: torch.Tensor) -> torch.Tensor:
    """Warps ``src_feat (B,C,H,W)`` with a precomputed geometry.

    ``depth (B,)`` or ``(B,H,W)`` gives ``(B,C,H,W)``; ``depth (B,K)`` or ``(B,K,H,W)`` gives
    ``(B,C,K,H,W)``, all ``K`` planes sampled in one ``grid_sample`` call.
    """
    batch, channels, height, width = src_feat.shape
    if (height, width) != (geometry.height, geometry.width) or batch != geometry.batch:
        raise ValueError(
            f"features {tuple(src_feat.shape)} do not match the geometry ({geometry.batch}, ., "
            f"{geometry.height}, {geometry.width})"
        )
    grid = sampling_grid(geometry, depth)
    if grid.dtype != src_feat.dtype:
        # Keep coordinates precise (bf16 cannot address pixels beyond ~256): sample in the grid's dtype.
        warped = F.grid_sample(src_feat.to(grid.dtype), grid, mode="bilinear", padding_mode="zeros", align_corners=True)
        warped = warped.to(src_feat.dtype)
    else:
        warped = F.grid_sample(src_feat, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    if depth.dim() in (1, 3):
        return warped
    return warped.view(batch, channels, -1, height, width)


def warp_to_reference(
    src_feat: torch.Tensor, src_proj: torch.Tensor, ref_proj: torch.Tensor, depth: torch.Tensor
) -> torch.Tensor:
    """Warps source features ``(B,C,H,W)`` onto reference depth plane(s); see :func:`warp_with_geometry`.

    ``src_proj``/``ref_proj`` are ``(B,4,4)`` world-to-pixel at the feature resolution. Several source
    views of one reference are warped in one call by stacking them along ``B`` (repeat ``ref_proj``).
    """
    geometry = plane_sweep_geometry(src_proj, ref_proj, src_feat.shape[-2], src_feat.shape[-1])
    return warp_with_geometry(src_feat, geometry, depth)
