"""Inter-view adaptive aggregation of per-view matching costs (paper Sec. 3.2).

``c_i = (f_src_i - f_ref)^2`` and ``C = 1/(N-1) sum_i (1 + w(c_i)) * c_i`` where ``w`` is a pixel-wise
attention map from a small CNN (:class:`ViewReweighting`); without inter-view AA, ``C = mean_i c_i``.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from aarmvs.model.layers import conv_gn_relu, group_norm, nchw_view, planar_group_norm


class ResidualBlock(nn.Module):
    """``relu(x + stem(x))`` with ``stem = [conv1x1+GN+ReLU, conv1x1, GN]``."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            conv_gn_relu(channels, channels, kernel_size=1),
            nn.Conv2d(channels, channels, kernel_size=1, bias=True),
            group_norm(channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(x + self.stem(x))


class ViewReweighting(nn.Module):
    """The attention network ``w``: cost ``(B,32,H,W)`` -> weight in (0, 1) ``(B,1,H,W)``."""

    def __init__(self, channels: int = 32, hidden: int = 4) -> None:
        super().__init__()
        self.reweight_network = nn.Sequential(
            conv_gn_relu(channels, hidden, kernel_size=3),
            ResidualBlock(hidden),
            nn.Conv2d(hidden, 1, kernel_size=1, bias=True),
            nn.Sigmoid(),
        )

    def forward(self, cost: torch.Tensor) -> torch.Tensor:
        return self.reweight_network(cost)


def matching_costs(reference: torch.Tensor, warped_sources: torch.Tensor) -> torch.Tensor:
    """Per-view costs ``(B,S,C,H,W)`` from reference ``(B,C,H,W)`` and warped sources ``(B,S,C,H,W)``."""
    difference = warped_sources - reference.unsqueeze(1)
    # Without autograd, square in place (one buffer less in the per-hypothesis hot path).
    return difference.square() if torch.is_grad_enabled() else difference.square_()


def aggregate_costs(costs: torch.Tensor, reweighting: ViewReweighting | None) -> torch.Tensor:
    """``(B,S,C,H,W)`` per-view costs -> ``(B,C,H,W)``: ``mean_i (1 + w_i) c_i``, or the plain mean."""
    if reweighting is None:
        return costs.mean(dim=1)
    batch, views = costs.shape[:2]
    weights = reweighting(costs.flatten(0, 1)).view(batch, views, 1, *costs.shape[-2:])
    # (1 + w) c summed over the views in order, divided by their number (the authors' rounding).
    return ((weights + 1.0) * costs).sum(dim=1) / views


class FastReweighting:
    """Inference-only :class:`ViewReweighting` on one pixel-major cost map ``(H*W, 32)``.

    The 3x3 convolution runs channels-last on the map as it lies in memory, in ``dtype`` (float32 or
    bfloat16). Its 4-channel output is then made planar ``(4, H*W)``, and everything after it (three
    GroupNorms, three 1x1 convolutions as ``(4, 4) @ (4, H*W)`` products, the sigmoid) runs along
    whole planes, in float32: pixel rows of 4 values do not vectorise (the planar tail is about 2x
    faster), bfloat16 element-wise kernels are slower than float32 ones on the CPU, and the weights
    scale every view's cost. Parameters are converted once.
    """

    def __init__(self, module: ViewReweighting, dtype: torch.dtype, device: torch.device) -> None:
        first, residual, last = module.reweight_network[0], module.reweight_network[1], module.reweight_network[2]
        inner, second, second_norm = residual.stem
        precise = torch.promote_types(dtype, torch.float32)
        as_type = lambda p, to=precise: p.detach().to(device, to)  # noqa: E731
        self.conv_weight = as_type(first[0].weight, dtype).contiguous(memory_format=torch.channels_last)
        self.conv_bias = as_type(first[0].bias, dtype)
        self.norms = [(n.num_groups, as_type(n.weight), as_type(n.bias), n.eps) for n in (first[1], inner[1], second_norm)]
        self.linears = [(as_type(c.weight.flatten(1)), as_type(c.bias).unsqueeze(1)) for c in (inner[0], second, last)]
        self.precise = precise

    def weights(self, cost: torch.Tensor, height: int, width: int) -> torch.Tensor:
        """Attention ``(H*W, 1)`` in (0, 1), float32 or wider, of a pixel-major cost ``(H*W, 32)`` in ``dtype``."""
        conv = F.conv2d(nchw_view(cost, height, width), self.conv_weight, self.conv_bias, padding=1)
        hidden = conv[0].to(self.precise).contiguous().view(conv.shape[1], -1)  # planar (4, H*W)
        (first, first_bias), (second, second_bias), (last, last_bias) = self.linears
        hidden = planar_group_norm(hidden, *self.norms[0]).relu_()
        stem = planar_group_norm(torch.addmm(first_bias, first, hidden), *self.norms[1]).relu_()
        stem = planar_group_norm(torch.addmm(second_bias, second, stem), *self.norms[2])
        return torch.addmm(last_bias, last, stem.add_(hidden).relu_()).sigmoid_().view(-1, 1)
