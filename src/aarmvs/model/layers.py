"""Small building blocks shared by the network parts."""

from __future__ import annotations

import torch.nn as nn


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with ``max(1, channels // 8)`` groups, as everywhere in AA-RMVSNet."""
    return nn.GroupNorm(max(1, channels // 8), channels)


def conv_gn_relu(in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1) -> nn.Sequential:
    """``Sequential(conv, GroupNorm, ReLU)`` (indices 0 and 1 hold the parameters, as in the released weights)."""
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride, padding=kernel_size // 2, bias=True),
        group_norm(out_channels),
        nn.ReLU(inplace=True),
    )
