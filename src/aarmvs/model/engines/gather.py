"""Gather-based plane-sweep warp of the fused inference engine.

``grid_sample`` on the CPU reads NCHW planes channel by channel and allocates its whole output per
call; for the plane sweep it is faster to keep the source features pixel-major (``(pixels, C)``,
one contiguous row per pixel) with a one-pixel zero border and let ``embedding_bag`` read the four
bilinear corner rows of every reference pixel and sum them with their weights in one pass. The
geometry (rays, translation, pixel convention) is :mod:`aarmvs.geometry.warp`'s; this module only lays
it out as table rows and weights, tested equal to ``grid_sample`` (``tests/model/engines/test_engines.py``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from aarmvs.geometry.warp import MIN_SOURCE_DEPTH, SweepGeometry, depth_planes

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
    depth = depth_planes(depth.to(geometry.rays.dtype), geometry)[:, 0]  # (B, 1, H*W or 1)
    points = geometry.rays * depth
    points += geometry.trans  # (B, 3, H*W): same multiply-then-add order as the grid warp
    z = points[:, 2:3]
    in_front = z > MIN_SOURCE_DEPTH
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
