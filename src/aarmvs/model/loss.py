"""Training loss: cross-entropy against the one-hot of the hypothesis nearest to the ground truth."""

from __future__ import annotations

import torch


def nearest_hypothesis(depth_gt: torch.Tensor, depth_values: torch.Tensor) -> torch.Tensor:
    """Index ``(B,H,W)`` of the hypothesis nearest in depth to ``depth_gt (B,H,W)``.

    ``depth_values`` is ``(B,D)`` or ``(B,D,H,W)``; any spacing (linear, inverse) works.
    """
    hypotheses = depth_values if depth_values.dim() == 4 else depth_values[:, :, None, None]
    return (hypotheses - depth_gt.unsqueeze(1)).abs().argmin(dim=1)


def _depth_bounds(depth_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Smallest and largest hypothesis, shaped to broadcast against ``(B,H,W)``."""
    low, high = depth_values.amin(dim=1), depth_values.amax(dim=1)
    if depth_values.dim() == 2:
        return low[:, None, None], high[:, None, None]
    return low, high


def valid_pixels(depth_gt: torch.Tensor, mask: torch.Tensor, depth_values: torch.Tensor) -> torch.Tensor:
    """``mask`` and a finite ground truth inside ``[min, max]`` of the hypotheses."""
    low, high = _depth_bounds(depth_values)
    return mask.bool() & torch.isfinite(depth_gt) & (depth_gt >= low) & (depth_gt <= high)


def masked_cross_entropy(
    log_probs: torch.Tensor, depth_gt: torch.Tensor, mask: torch.Tensor, depth_values: torch.Tensor
) -> torch.Tensor:
    """Mean over valid pixels of ``-log P(nearest hypothesis)``; 0 (with a gradient) when none is valid.

    ``log_probs (B,D,H,W)`` (log-softmax over ``D``), ``depth_gt (B,H,W)``, ``mask (B,H,W)`` bool,
    ``depth_values (B,D)`` or ``(B,D,H,W)``.
    """
    valid = valid_pixels(depth_gt, mask, depth_values)
    safe_gt = torch.where(valid, depth_gt, _depth_bounds(depth_values)[0].to(depth_gt.dtype))
    target = nearest_hypothesis(safe_gt, depth_values)
    negative_log = -torch.gather(log_probs, 1, target.unsqueeze(1)).squeeze(1)
    # where() rather than a product: a -inf log-probability at an invalid pixel must not give NaN.
    total = torch.where(valid, negative_log, torch.zeros_like(negative_log)).sum()
    return total / valid.sum().clamp_min(1).to(total.dtype)
