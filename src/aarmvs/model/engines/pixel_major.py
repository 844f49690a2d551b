"""Pixel-major ``(H*W, C)`` images for the fused engine: views to and from channels-last NCHW, GroupNorms.

A pixel-major tensor (or a column slice of one) is the same memory as a channels-last ``(1, C, H, W)``
tensor, so convolutions run on the engine's buffers without copies.
"""

from __future__ import annotations

import torch


def nchw_view(pixels: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """A pixel-major ``(H*W, C)`` tensor (or column slice of one) as a channels-last ``(1, C, H, W)`` view."""
    return pixels.unflatten(0, (height, width)).permute(2, 0, 1).unsqueeze(0)


def pixel_view(image: torch.Tensor) -> torch.Tensor:
    """A channels-last ``(1, C, H, W)`` tensor as its pixel-major ``(H*W, C)`` view."""
    return image[0].permute(1, 2, 0).reshape(-1, image.shape[1])


def pixel_group_norm_affine(pixels: torch.Tensor, groups: int, weight: torch.Tensor, bias: torch.Tensor,
                            eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel ``(scale, shift)`` (at least float32) with ``GroupNorm(x) = x * scale + shift`` for one
    pixel-major image ``(H*W, C)`` (channel ``c`` in group ``c // (C / groups)``).

    The group means and mean squares come from column sums (matrix products with a ones row, far
    faster on the CPU than ``var_mean`` over the pixel dimension). Statistics in at least float32
    (variance ``E[x^2] - E[x]^2``: accurate for activations whose mean is not orders of magnitude above
    their spread, as here).
    """
    channels = pixels.shape[1]
    stats_dtype = torch.promote_types(pixels.dtype, torch.float32)
    data = pixels.to(stats_dtype)
    ones = data.new_ones(1, data.shape[0])
    moments = torch.cat([ones @ data, ones @ data.square()]).view(2, groups, -1).mean(dim=2) / data.shape[0]
    group_mean, group_variance = moments[0].unsqueeze(1), (moments[1] - moments[0].square()).clamp_(min=0).unsqueeze(1)
    scale = (group_variance + eps).rsqrt().expand(groups, channels // groups).reshape(channels) * weight
    shift = bias - group_mean.expand(groups, channels // groups).reshape(channels) * scale
    return scale, shift


def pixel_group_norm(pixels: torch.Tensor, groups: int, weight: torch.Tensor, bias: torch.Tensor, eps: float,
                     out: torch.Tensor | None = None) -> torch.Tensor:
    """GroupNorm of one pixel-major image ``(H*W, C)``: :func:`pixel_group_norm_affine`, then one
    ``x * scale + shift`` pass in the image's dtype (into ``out`` if given)."""
    scale, shift = pixel_group_norm_affine(pixels, groups, weight, bias, eps)
    scale, shift = scale.to(pixels.dtype), shift.to(pixels.dtype)
    if out is None:
        return torch.addcmul(shift, pixels, scale)
    return torch.addcmul(shift, pixels, scale, out=out)


def planar_group_norm(planes: torch.Tensor, groups: int, weight: torch.Tensor, bias: torch.Tensor, eps: float) -> torch.Tensor:
    """GroupNorm of one planar image ``(C, H*W)`` (contiguous; channel ``c`` in group ``c // (C / groups)``).

    For maps with few channels (the reweighting net's 4): every pass runs along whole contiguous
    planes, where pixel-major rows of 4 values would not vectorise. Two-pass statistics (mean, then
    the mean square deviation as a dot product); ``var_mean`` was 10x slower on the CPU here.
    """
    channels = planes.shape[0]
    grouped = planes.view(groups, -1)
    mean = grouped.mean(dim=1, keepdim=True)
    deviation = grouped - mean
    variance = torch.linalg.vecdot(deviation, deviation) / grouped.shape[1]
    per_group = channels // groups
    scale = (variance + eps).rsqrt().repeat_interleave(per_group) * weight
    shift = bias - mean[:, 0].repeat_interleave(per_group) * scale
    return torch.addcmul(shift.view(channels, 1), planes, scale.view(channels, 1))
