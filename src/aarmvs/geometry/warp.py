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

# Points whose source-camera depth is below this (in the units of the projection) read zeros.
_MIN_SOURCE_DEPTH = 1e-6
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


def _depth_planes(depth: torch.Tensor, geometry: SweepGeometry) -> torch.Tensor:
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
    depth = _depth_planes(depth.to(geometry.rays.dtype), geometry)
    # Same operation order as the authors' warp (multiply, add, divide, normalise), so that float32
    # rounding matches the reference outputs as closely as possible.
    points = geometry.rays.unsqueeze(1) * depth + geometry.trans.unsqueeze(1)  # (B, K, 3, H*W)
    z = points[:, :, 2:3]
    in_front = z > _MIN_SOURCE_DEPTH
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


# Gather-based warp for inference ---------------------------------------------------------------------
# ``grid_sample`` on the CPU reads NCHW planes channel by channel and allocates its whole output per
# call; for the plane sweep it is faster to keep the source features pixel-major (``(pixels, C)``,
# one contiguous row per pixel) with a one-pixel zero border and let ``embedding_bag`` read the four
# bilinear corner rows of every reference pixel and sum them with their weights in one pass.

#: Offsets of the four bilinear corners (north-west, north-east, south-west, south-east) in a padded
#: table row of width ``W + 2`` are ``0, 1, W + 2, W + 3``.
_CORNERS = 4


def padded_table(views: int, channels: int, height: int, width: int, extra_rows: int = 0,
                 dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> torch.Tensor:
    """A zero table ``(views * (H+2) * (W+2) + extra_rows, C)`` for :func:`padded_slot` and :func:`bilinear_taps`."""
    return torch.zeros(views * (height + 2) * (width + 2) + extra_rows, channels, dtype=dtype, device=device)


def padded_slot(table: torch.Tensor, view: int, height: int, width: int) -> torch.Tensor:
    """The ``(H, W, C)`` interior of view ``view`` in a padded table (write its features here)."""
    size = (height + 2) * (width + 2)
    return table[view * size : (view + 1) * size].view(height + 2, width + 2, -1)[1:-1, 1:-1]


def padded_feature_table(features: torch.Tensor) -> torch.Tensor:
    """``(B, C, H, W)`` -> ``(B * (H+2) * (W+2), C)``: pixel-major rows with a zero border of one pixel.

    Row ``b * (H+2) * (W+2) + (y+1) * (W+2) + (x+1)`` holds the ``C`` features of pixel ``(x, y)`` of
    view ``b``; border rows are zero, so bilinear corners outside the image read zeros.
    """
    batch, channels, height, width = features.shape
    table = padded_table(batch, channels, height, width, dtype=features.dtype, device=features.device)
    for view in range(batch):
        padded_slot(table, view, height, width).copy_(features[view].permute(1, 2, 0))
    return table


def bilinear_taps(
    geometry: SweepGeometry, depth: torch.Tensor, out: tuple[torch.Tensor, torch.Tensor] | None = None,
    first_view: int = 0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Corner rows ``(B, H*W, 4)`` long and weights ``(B, H*W, 4)`` of the warp at depth ``(B,)`` or ``(B,H,W)``.

    Rows index the table of :func:`padded_feature_table` (all ``B`` views stacked); the weights are
    ``grid_sample``'s bilinear weights with ``align_corners=True`` (pixel centres at integer
    coordinates) and zeros padding: corners outside the source image land on the zero border, and
    points behind the source camera (or non-finite) read zero. Computed in the geometry's dtype.
    ``out`` optionally gives ``(index, weight)`` tensors of that shape (e.g. column slices of bigger
    tap buffers) to write into. ``first_view``: the geometry's views are views ``first_view, ...`` of
    the table (a slice of a bigger geometry, see :meth:`SweepGeometry.views`).
    """
    batch, height, width = geometry.batch, geometry.height, geometry.width
    depth = _depth_planes(depth.to(geometry.rays.dtype), geometry)[:, 0]  # (B, 1, H*W or 1)
    points = geometry.rays * depth
    points += geometry.trans  # (B, 3, H*W): same multiply-then-add order as the grid warp
    z = points[:, 2:3]
    in_front = z > _MIN_SOURCE_DEPTH
    xy = points[:, :2].div_(torch.where(in_front, z, 1.0))
    # Coordinates beyond the border are clamped onto it: the corner there is zero, the weight of its
    # neighbour inside becomes 0 (x = -1 or x = W). Behind-camera / NaN points go to -1 (all zero).
    limits = torch.tensor([width, height], dtype=xy.dtype, device=xy.device).view(1, 2, 1)
    xy = torch.where(in_front, xy, -1.0)
    xy = torch.minimum(xy.clamp_(min=-1.0), limits)
    corner = torch.minimum(xy.floor(), limits - 1.0)
    fraction = xy - corner  # (B, 2, P): (x, y) weights of the far corners
    near = 1.0 - fraction
    padded_width = width + 2
    rows = corner.to(torch.long).add_(1)  # padded coordinates, 0 .. W+1 (x) and 0 .. H+1 (y)
    start = rows[:, 1] * padded_width + rows[:, 0]
    views = torch.arange(first_view, first_view + batch, device=start.device)
    start += views.view(-1, 1) * ((height + 2) * padded_width)
    if out is None:
        index = torch.empty(batch, height * width, _CORNERS, dtype=torch.long, device=start.device)
        weight = torch.empty(batch, height * width, _CORNERS, dtype=xy.dtype, device=xy.device)
    else:
        index, weight = out  # index may be int32 (embedding_bag accepts it; half the memory)
    # grid_sample's weights nw = (1-wy)(1-wx), ne = (1-wy)wx, sw = wy(1-wx), se = wy wx, one corner
    # column at a time: broadcasting (B,P,2,1) x (B,P,1,2) into the interleaved columns was 6x slower.
    corners = ((near, near, 0), (near, fraction, 1), (fraction, near, padded_width), (fraction, fraction, padded_width + 1))
    for column, (along_y, along_x, offset) in enumerate(corners):
        torch.mul(along_y[:, 1], along_x[:, 0], out=weight[..., column])
        torch.add(start, offset, out=index[..., column])
    return index, weight


def gather_warp(table: torch.Tensor, index: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``(M, C)`` weighted sums of table rows: ``sum_k weight[m, k] * table[index[m, k]]`` (one ``embedding_bag``).

    With :func:`bilinear_taps` on a :func:`padded_feature_table` these are the bilinear samples;
    further taps (e.g. a reference row with weight -1) add to them in the same pass.
    """
    return F.embedding_bag(index, table, per_sample_weights=weight.to(table.dtype), mode="sum")
