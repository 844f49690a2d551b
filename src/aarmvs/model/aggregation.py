"""Inter-view adaptive aggregation of per-view matching costs (paper Sec. 3.2).

``c_i = (f_src_i - f_ref)^2`` and ``C = 1/(N-1) sum_i (1 + w(c_i)) * c_i`` where ``w`` is a pixel-wise
attention map from a small CNN (:class:`ViewReweighting`); without inter-view AA, ``C = mean_i c_i``.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from aarmvs.model.engines.convolution import conv_layer
from aarmvs.model.layers import conv_gn_relu, group_norm


class ResidualBlock(nn.Module):
    """``relu(x + stem(x))`` with ``stem = [conv1x1+GN+ReLU, conv1x1, GN]``."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            conv_gn_relu(channels, channels, kernel_size=1),
            nn.Conv2d(channels, channels, kernel_size=1, bias=True),
            group_norm(channels),
        )

    # Named parts (the released weights' layout keeps them in ``stem``).
    @property
    def inner_conv(self) -> nn.Conv2d:
        return self.stem[0][0]

    @property
    def inner_norm(self) -> nn.GroupNorm:
        return self.stem[0][1]

    @property
    def outer_conv(self) -> nn.Conv2d:
        return self.stem[1]

    @property
    def outer_norm(self) -> nn.GroupNorm:
        return self.stem[2]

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

    # Named parts (the released weights' layout keeps them in ``reweight_network``).
    @property
    def conv(self) -> nn.Conv2d:
        """The 3x3 convolution ``channels -> hidden``."""
        return self.reweight_network[0][0]

    @property
    def norm(self) -> nn.GroupNorm:
        return self.reweight_network[0][1]

    @property
    def residual(self) -> ResidualBlock:
        return self.reweight_network[1]

    @property
    def head(self) -> nn.Conv2d:
        """The 1x1 convolution ``hidden -> 1`` before the sigmoid."""
        return self.reweight_network[2]

    def forward(self, cost: torch.Tensor) -> torch.Tensor:
        # The 3x3 convolution through conv_layer (its float64 route), the rest as the layers are.
        hidden = self.norm(conv_layer(self.conv, cost)).relu_()
        return self.reweight_network[1:](hidden)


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
