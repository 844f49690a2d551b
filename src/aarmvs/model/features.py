"""Feature extraction with intra-view adaptive aggregation (paper Sec. 3.1).

Both layouts: an encoder gives maps at full, 1/2 and 1/4 resolution; per scale a (deformable) 3x3
convolution; the coarse maps are upsampled bilinearly (``align_corners=True``) to full size and the three
are concatenated into 32 channels (16 + 8 + 8).

- ``v2`` (released weights): encoder conv3x3 3->8, 8->16, 16->32 (x0), 32->32 stride 2 (x1), 32->32
  stride 2 (x2), each conv+GN+ReLU; per scale DCN 32->32 +GN+ReLU then conv1x1+GN+ReLU to 16/8/8.
- ``paper`` (appendix table): encoder 3->8, 8->16, 16->16, 16->16 s2, 16->16 s2; DCN 16->16, 16->8, 16->8.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.deform_conv import ModulatedDeformConv2d, PlainConv2d
from aarmvs.model.layers import conv_gn_relu, group_norm

FEATURE_CHANNELS = 32
SCALE_CHANNELS = (16, 8, 8)


class IntraViewAggregation(nn.Module):
    """Per-scale (deformable) convolutions ``deformconv{0,1,2}`` and, for v2, 1x1 projections ``conv{0,1,2}``."""

    def __init__(self, encoder_channels: int, layout: str, deformable: bool) -> None:
        super().__init__()
        self.layout = layout
        for scale, out_channels in enumerate(SCALE_CHANNELS):
            if layout == "v2":
                block = nn.Sequential(
                    self._spatial_conv(encoder_channels, encoder_channels, deformable),
                    group_norm(encoder_channels),
                    nn.ReLU(inplace=True),
                )
                setattr(self, f"deformconv{scale}", block)
                setattr(self, f"conv{scale}", conv_gn_relu(encoder_channels, out_channels, kernel_size=1))
            else:
                setattr(self, f"deformconv{scale}", nn.Sequential(self._spatial_conv(encoder_channels, out_channels, deformable)))

    @staticmethod
    def _spatial_conv(in_channels: int, out_channels: int, deformable: bool) -> nn.Module:
        return ModulatedDeformConv2d(in_channels, out_channels) if deformable else PlainConv2d(in_channels, out_channels)

    def scale_features(self, scale: int, x: torch.Tensor) -> torch.Tensor:
        """The aggregated features of one scale, at that scale's resolution."""
        x = getattr(self, f"deformconv{scale}")(x)
        if self.layout == "v2":
            x = getattr(self, f"conv{scale}")(x)
        return x


class FeatureNet(nn.Module):
    """Images ``(N,3,H,W)`` -> features ``(N,32,H,W)``; parameter names match the released checkpoints."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        config.validate()
        width = 32 if config.layout == "v2" else 16
        self.init_conv = nn.Sequential(conv_gn_relu(3, 8), conv_gn_relu(8, 16))
        self.conv0 = conv_gn_relu(16, width)
        self.conv1 = conv_gn_relu(width, width, stride=2)
        self.conv2 = conv_gn_relu(width, width, stride=2)
        self.intraAA = IntraViewAggregation(width, config.layout, config.intra_view_aa)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x0 = self.conv0(self.init_conv(images))
        x1 = self.conv1(x0)
        x2 = self.conv2(x1)
        size = x0.shape[-2:]
        parts = [self.intraAA.scale_features(0, x0)]
        for scale, x in ((1, x1), (2, x2)):
            coarse = self.intraAA.scale_features(scale, x)
            parts.append(F.interpolate(coarse, size=size, mode="bilinear", align_corners=True))
        return torch.cat(parts, dim=1)
