"""Modulated deformable 3x3 convolution (DCNv2) in plain PyTorch, with an optional torchvision path.

``y(p) = b + sum_k w_k * x(p + p_k + dp_k) * m_k`` over the 9 taps ``p_k`` of a 3x3 kernel (row-major,
row offsets -1, 0, 1 outer). Offsets ``dp`` come from a 3x3 convolution with 18 outputs: the first 9
channels are the row (vertical) offsets of the 9 taps, the last 9 the column (horizontal) offsets -- the
layout of the released AA-RMVSNet weights. The modulation ``m = sigmoid(m_conv(x))``. Samples are bilinear
with zeros outside the image.

The plain path samples all 9 taps with one ``grid_sample`` into a ``(B, C, 9, H, W)`` tensor and
contracts it with the weights in one matrix product, so it runs on any device and supports autograd
(including double-precision gradcheck). torchvision's ``deform_conv2d`` expects interleaved
``(dy, dx)`` per tap; :func:`to_torchvision_offsets` converts.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

KERNEL_TAPS = 9
# Largest sampled-tap tensor (elements) built at once; bigger images are processed in row blocks.
MAX_TAP_ELEMENTS = 1 << 24

try:  # torchvision is optional; it often does not import beside a CPU-only torch build.
    from torchvision.ops import deform_conv2d as _torchvision_deform_conv2d
except Exception:  # noqa: BLE001 - any import failure just disables the fast path
    _torchvision_deform_conv2d = None


def torchvision_available() -> bool:
    """Whether ``torchvision.ops.deform_conv2d`` imported."""
    return _torchvision_deform_conv2d is not None


def _tap_offsets(device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Fixed row and column offsets ``(9,)`` of the 3x3 taps, row-major."""
    steps = torch.arange(-1, 2, device=device, dtype=dtype)
    rows, cols = torch.meshgrid(steps, steps, indexing="ij")
    return rows.reshape(-1), cols.reshape(-1)


def deformable_sampling_grid(offset: torch.Tensor) -> torch.Tensor:
    """``grid_sample`` grid ``(B, 9*H, W, 2)`` (align_corners=True) of the 9 taps at every pixel.

    ``offset`` is ``(B, 18, H, W)``: 9 row offsets then 9 column offsets.
    """
    batch, _, height, width = offset.shape
    tap_rows, tap_cols = _tap_offsets(offset.device, offset.dtype)
    base_rows = torch.arange(height, device=offset.device, dtype=offset.dtype).view(1, 1, height, 1)
    base_cols = torch.arange(width, device=offset.device, dtype=offset.dtype).view(1, 1, 1, width)
    rows = offset[:, :KERNEL_TAPS] + (tap_rows.view(1, -1, 1, 1) + base_rows)
    cols = offset[:, KERNEL_TAPS:] + (tap_cols.view(1, -1, 1, 1) + base_cols)
    grid_x = cols * (2.0 / max(width - 1, 1)) - 1.0
    grid_y = rows * (2.0 / max(height - 1, 1)) - 1.0
    return torch.stack([grid_x, grid_y], dim=-1).view(batch, KERNEL_TAPS * height, width, 2)


def modulated_deform_conv3x3(
    x: torch.Tensor,
    offset: torch.Tensor,
    mask: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    max_tap_elements: int = MAX_TAP_ELEMENTS,
) -> torch.Tensor:
    """Plain-PyTorch DCNv2, stride 1, padding 1, dilation 1.

    ``x (B,C,H,W)``, ``offset (B,18,H,W)`` (rows then columns), ``mask (B,9,H,W)``,
    ``weight (O,C,3,3)``, ``bias (O,)`` -> ``(B,O,H,W)``. Output rows are processed in blocks so that
    the sampled ``(B, C, 9, rows, W)`` tensor stays below ``max_tap_elements``.
    """
    batch, channels, height, width = x.shape
    # Sampling positions need at least float32 (bf16 cannot address pixels beyond ~256).
    sample_dtype = torch.promote_types(x.dtype, torch.float32)
    grid = deformable_sampling_grid(offset.to(sample_dtype)).view(batch, KERNEL_TAPS, height, width, 2)
    source = x.to(sample_dtype)
    kernel = weight.reshape(weight.shape[0], -1).to(x.dtype)
    rows_per_block = max(1, min(height, max_tap_elements // max(1, batch * channels * KERNEL_TAPS * width)))
    blocks = []
    for top in range(0, height, rows_per_block):
        rows = min(rows_per_block, height - top)
        block_grid = grid[:, :, top : top + rows].reshape(batch, KERNEL_TAPS * rows, width, 2)
        taps = F.grid_sample(source, block_grid, mode="bilinear", padding_mode="zeros", align_corners=True)
        taps = taps.view(batch, channels, KERNEL_TAPS, rows, width).to(x.dtype)
        taps = taps * mask[:, :, top : top + rows].to(x.dtype).unsqueeze(1)
        # (O, C*9) @ (B, C*9, rows*W): weight's (C, 3, 3) flattening matches the (C, tap) order of ``taps``.
        blocks.append(torch.matmul(kernel, taps.view(batch, channels * KERNEL_TAPS, rows * width)).view(batch, -1, rows, width))
    out = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=2)
    if bias is not None:
        out = out + bias.to(out.dtype).view(1, -1, 1, 1)
    return out


def to_torchvision_offsets(offset: torch.Tensor) -> torch.Tensor:
    """Rows-then-columns ``(B,18,H,W)`` offsets -> torchvision's interleaved ``(dy, dx)`` per tap."""
    batch, _, height, width = offset.shape
    return offset.view(batch, 2, KERNEL_TAPS, height, width).transpose(1, 2).reshape(batch, 2 * KERNEL_TAPS, height, width)


def torchvision_deform_conv3x3(
    x: torch.Tensor, offset: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None
) -> torch.Tensor:
    """Same as :func:`modulated_deform_conv3x3` through ``torchvision.ops.deform_conv2d``."""
    if _torchvision_deform_conv2d is None:
        raise RuntimeError("torchvision.ops.deform_conv2d is not available")
    return _torchvision_deform_conv2d(x, to_torchvision_offsets(offset), weight, bias, padding=1, mask=mask)


class ModulatedDeformConv2d(nn.Module):
    """DCNv2 3x3 block: ``conv`` (the kernel), ``p_conv`` (18 offsets), ``m_conv`` (9 modulations).

    The offset and modulation branches start at zero (offsets 0, modulation sigmoid(0) = 0.5), so a new
    block begins as half a plain 3x3 convolution. ``use_torchvision`` picks the torchvision kernel when
    it is importable (it is not used for double precision or when unavailable).
    """

    def __init__(self, in_channels: int, out_channels: int, use_torchvision: bool = False) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size=3, padding=1, bias=True)
        self.p_conv = nn.Conv2d(in_channels, 2 * KERNEL_TAPS, kernel_size=3, padding=1, bias=True)
        self.m_conv = nn.Conv2d(in_channels, KERNEL_TAPS, kernel_size=3, padding=1, bias=True)
        self.use_torchvision = use_torchvision
        for branch in (self.p_conv, self.m_conv):
            nn.init.zeros_(branch.weight)
            nn.init.zeros_(branch.bias)

    def offsets_and_mask(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``(B,18,H,W)`` offsets and the ``(B,9,H,W)`` modulation of input ``x``."""
        return self.p_conv(x), torch.sigmoid(self.m_conv(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        offset, mask = self.offsets_and_mask(x)
        if self.use_torchvision and torchvision_available() and x.dtype != torch.float64:
            return torchvision_deform_conv3x3(x, offset, mask, self.conv.weight, self.conv.bias)
        return modulated_deform_conv3x3(x, offset, mask, self.conv.weight, self.conv.bias)


class PlainConv2d(nn.Module):
    """The ``intra_view_aa=False`` ablation: a plain 3x3 convolution under the same ``conv`` name."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size=3, padding=1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)
