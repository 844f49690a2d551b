"""Modulated deformable 3x3 convolution (DCNv2) in plain PyTorch, with a torchvision path for the tests.

``y(p) = b + sum_k w_k * x(p + p_k + dp_k) * m_k`` over the 9 taps ``p_k`` of a 3x3 kernel (row-major,
row offsets -1, 0, 1 outer). Offsets ``dp`` come from a 3x3 convolution with 18 outputs: the first 9
channels are the row (vertical) offsets of the 9 taps, the last 9 the column (horizontal) offsets -- the
layout of the released AA-RMVSNet weights. The modulation ``m = sigmoid(m_conv(x))``. Samples are bilinear
with zeros outside the image.

Two plain-PyTorch samplings compute the same function with different float rounding:

- ``"grid_sample"``: all 9 taps in one ``grid_sample`` (coordinates normalised to ``[-1, 1]`` and back)
  into a ``(B, C, 9, H, W)`` tensor, contracted with the weights in one matrix product.
- ``"authors"``: the arithmetic of the authors' module (the widely used plain-PyTorch ``DeformConv2d``):
  positions ``p = (p_0 + p_n) + offset`` in the coordinates of the zero-padded image, the four integer
  corners ``floor(p)`` and ``floor(p) + 1`` and ``p`` itself clamped to the padded image, bilinear weights
  ``(1 + (q - p))`` / ``(1 - (q - p))``, values gathered from the padded image, multiplied by the
  modulation and contracted by a stride-3 convolution over the taps laid out as 3x3 blocks. Clamping
  only ever moves a sample onto the zero border, so both samplings agree up to rounding.

Both run on any device and support autograd (including double-precision gradcheck). torchvision's
``deform_conv2d`` expects interleaved ``(dy, dx)`` per tap; :func:`to_torchvision_offsets` converts.

The network uses ``"grid_sample"``. The ``"authors"`` sampling and the torchvision path
(:func:`torchvision_deform_conv3x3`, ``use_torchvision``) are test oracles: nothing in the package
selects them; the tests use them to check the default sampling against the authors' arithmetic and
against torchvision's kernel.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

KERNEL_TAPS = 9
SAMPLINGS = ("grid_sample", "authors")
DEFAULT_SAMPLING = "grid_sample"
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


def _rows_per_block(batch: int, channels: int, height: int, width: int, max_tap_elements: int) -> int:
    """Output rows per block so that a ``(B, C, 9, rows, W)`` tap tensor stays below ``max_tap_elements``."""
    return max(1, min(height, max_tap_elements // max(1, batch * channels * KERNEL_TAPS * width)))


def _grid_sample_block(
    source: torch.Tensor, grid: torch.Tensor, mask: torch.Tensor, kernel: torch.Tensor, top: int, rows: int
) -> torch.Tensor:
    """Output rows ``top : top + rows`` (no bias) of the ``"grid_sample"`` sampling."""
    batch, channels, _, width = source.shape
    block_grid = grid[:, :, top : top + rows].reshape(batch, KERNEL_TAPS * rows, width, 2)
    taps = F.grid_sample(source, block_grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    taps = taps.view(batch, channels, KERNEL_TAPS, rows, width).to(kernel.dtype)
    taps = taps * mask[:, :, top : top + rows].to(kernel.dtype).unsqueeze(1)
    # (O, C*9) @ (B, C*9, rows*W): weight's (C, 3, 3) flattening matches the (C, tap) order of ``taps``.
    return torch.matmul(kernel, taps.view(batch, channels * KERNEL_TAPS, rows * width)).view(batch, -1, rows, width)


def _grid_sample_deform_conv(
    x: torch.Tensor, offset: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
    max_tap_elements: int,
) -> torch.Tensor:
    batch, channels, height, width = x.shape
    # Sampling positions need at least float32 (bf16 cannot address pixels beyond ~256).
    sample_dtype = torch.promote_types(x.dtype, torch.float32)
    grid = deformable_sampling_grid(offset.to(sample_dtype)).view(batch, KERNEL_TAPS, height, width, 2)
    source = x.to(sample_dtype)
    kernel = weight.reshape(weight.shape[0], -1).to(x.dtype)
    step = _rows_per_block(batch, channels, height, width, max_tap_elements)
    blocks = [
        _grid_sample_block(source, grid, mask, kernel, top, min(step, height - top)) for top in range(0, height, step)
    ]
    out = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=2)
    if bias is not None:
        out = out + bias.to(out.dtype).view(1, -1, 1, 1)
    return out


def _padded_positions(offset: torch.Tensor, top: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Tap positions ``(B, 9, rows, W)`` (rows, columns) in the padded image for output rows from ``top``.

    ``p = (p_0 + p_n) + offset`` with ``p_0`` counted from 1 (the padding) and ``p_n`` the tap offsets:
    the integer part is exact, the offset is added last (one rounding, as in the authors' module).
    """
    _, _, rows, width = offset.shape
    tap_rows, tap_cols = _tap_offsets(offset.device, offset.dtype)
    base_rows = torch.arange(top + 1, top + rows + 1, device=offset.device, dtype=offset.dtype).view(1, 1, rows, 1)
    base_cols = torch.arange(1, width + 1, device=offset.device, dtype=offset.dtype).view(1, 1, 1, width)
    pos_rows = (base_rows + tap_rows.view(1, -1, 1, 1)) + offset[:, :KERNEL_TAPS]
    pos_cols = (base_cols + tap_cols.view(1, -1, 1, 1)) + offset[:, KERNEL_TAPS:]
    return pos_rows, pos_cols


def _gather_corners(padded: torch.Tensor, corner_rows: torch.Tensor, corner_cols: torch.Tensor) -> torch.Tensor:
    """``padded (B,C,Hp,Wp)`` at integer corners ``(B,9,rows,W)`` -> ``(B,C,9,rows,W)``."""
    batch, channels, _, padded_width = padded.shape
    index = (corner_rows * padded_width + corner_cols).view(batch, 1, -1).expand(batch, channels, -1)
    return padded.reshape(batch, channels, -1).gather(2, index).view(batch, channels, *corner_rows.shape[1:])


def _authors_block(
    padded: torch.Tensor, offset: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
    top: int,
) -> torch.Tensor:
    """Output rows ``top : top + rows`` of the ``"authors"`` sampling (``offset``/``mask`` cut to those rows)."""
    batch, channels, padded_height, padded_width = padded.shape
    rows, width = offset.shape[-2:]
    pos_rows, pos_cols = _padded_positions(offset, top)
    floor_rows, floor_cols = pos_rows.detach().floor(), pos_cols.detach().floor()
    # Corners: top-left (floor) and bottom-right (floor + 1), each clamped to the padded image.
    top_rows, left_cols = floor_rows.clamp(0, padded_height - 1), floor_cols.clamp(0, padded_width - 1)
    bottom_rows, right_cols = (floor_rows + 1).clamp(0, padded_height - 1), (floor_cols + 1).clamp(0, padded_width - 1)
    pos_rows, pos_cols = pos_rows.clamp(0, padded_height - 1), pos_cols.clamp(0, padded_width - 1)
    # Bilinear factors: distance to the far corner, written as 1 + (q - p) and 1 - (q - p).
    near_top, near_bottom = 1 + (top_rows - pos_rows), 1 - (bottom_rows - pos_rows)
    near_left, near_right = 1 + (left_cols - pos_cols), 1 - (right_cols - pos_cols)
    top_rows, left_cols, bottom_rows, right_cols = (t.long() for t in (top_rows, left_cols, bottom_rows, right_cols))
    corners = (
        (near_top * near_left, top_rows, left_cols),
        (near_bottom * near_right, bottom_rows, right_cols),
        (near_top * near_right, top_rows, right_cols),
        (near_bottom * near_left, bottom_rows, left_cols),
    )
    taps = None
    for factor, corner_rows, corner_cols in corners:  # summed in this order (top-left, bottom-right, ...)
        term = factor.unsqueeze(1) * _gather_corners(padded, corner_rows, corner_cols)
        taps = term if taps is None else taps + term
    taps = (taps * mask.unsqueeze(1)).to(weight.dtype)
    # Each output pixel's 9 taps as a 3x3 block of a (3*rows, 3*W) image; a stride-3 conv contracts them.
    blocks = taps.view(batch, channels, 3, 3, rows, width).permute(0, 1, 4, 2, 5, 3)
    blocks = blocks.reshape(batch, channels, 3 * rows, 3 * width)
    return F.conv2d(blocks, weight, None if bias is None else bias.to(weight.dtype), stride=3)


def _authors_deform_conv(
    x: torch.Tensor, offset: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None,
    max_tap_elements: int,
) -> torch.Tensor:
    batch, channels, height, width = x.shape
    sample_dtype = torch.promote_types(x.dtype, torch.float32)
    padded = F.pad(x.to(sample_dtype), (1, 1, 1, 1))
    offset, mask, kernel = offset.to(sample_dtype), mask.to(sample_dtype), weight.to(x.dtype)
    step = _rows_per_block(batch, channels, height, width, max_tap_elements)
    blocks = [
        _authors_block(padded, offset[:, :, top : top + step], mask[:, :, top : top + step], kernel, bias, top)
        for top in range(0, height, step)
    ]
    return blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=2)


def modulated_deform_conv3x3(
    x: torch.Tensor,
    offset: torch.Tensor,
    mask: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    max_tap_elements: int = MAX_TAP_ELEMENTS,
    sampling: str = DEFAULT_SAMPLING,
) -> torch.Tensor:
    """Plain-PyTorch DCNv2, stride 1, padding 1, dilation 1.

    ``x (B,C,H,W)``, ``offset (B,18,H,W)`` (rows then columns), ``mask (B,9,H,W)``,
    ``weight (O,C,3,3)``, ``bias (O,)`` -> ``(B,O,H,W)``. ``sampling`` is one of :data:`SAMPLINGS`
    (see the module docstring). Output rows are processed in blocks so that the sampled
    ``(B, C, 9, rows, W)`` tensor stays below ``max_tap_elements``.
    """
    if sampling == "grid_sample":
        return _grid_sample_deform_conv(x, offset, mask, weight, bias, max_tap_elements)
    if sampling == "authors":
        return _authors_deform_conv(x, offset, mask, weight, bias, max_tap_elements)
    raise ValueError(f"sampling must be one of {', '.join(SAMPLINGS)}, got {sampling!r}")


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
    block begins as half a plain 3x3 convolution. ``sampling`` picks the plain-PyTorch arithmetic (one
    of :data:`SAMPLINGS`, see the module docstring); ``use_torchvision`` picks the torchvision kernel
    instead when it is importable (it is not used for double precision or when unavailable). The
    network keeps the defaults; the other choices are test oracles.
    """

    def __init__(
        self, in_channels: int, out_channels: int, use_torchvision: bool = False, sampling: str = DEFAULT_SAMPLING
    ) -> None:
        super().__init__()
        if sampling not in SAMPLINGS:
            raise ValueError(f"sampling must be one of {', '.join(SAMPLINGS)}, got {sampling!r}")
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size=3, padding=1, bias=True)
        self.p_conv = nn.Conv2d(in_channels, 2 * KERNEL_TAPS, kernel_size=3, padding=1, bias=True)
        self.m_conv = nn.Conv2d(in_channels, KERNEL_TAPS, kernel_size=3, padding=1, bias=True)
        self.use_torchvision = use_torchvision
        self.sampling = sampling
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
        return modulated_deform_conv3x3(x, offset, mask, self.conv.weight, self.conv.bias, sampling=self.sampling)

    def extra_repr(self) -> str:
        return f"sampling={self.sampling!r}, use_torchvision={self.use_torchvision}"


class PlainConv2d(nn.Module):
    """The ``intra_view_aa=False`` ablation: a plain 3x3 convolution under the same ``conv`` name."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size=3, padding=1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)
