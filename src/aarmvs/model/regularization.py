"""Recurrent cost regularisation (paper Sec. 3.3): a U-shaped stack of five ConvLSTM cells.

Each depth slice of the aggregated cost goes through the stack once; the cells carry their states from
one hypothesis to the next. With ``v_j`` the outputs (``h``) of cell ``j``:

    h0 = cell0(-C)                            full,  32 -> 16
    h1 = cell1(maxpool(h0))                   1/2,   16 -> 16
    h2 = cell2(maxpool(h1))                   1/4,   16 -> 16
    h3 = cell3(cat[deconv_0(h2), h1])         1/2,   32 -> 16
    h4 = cell4(cat[deconv_1(h3), h0])         full,  32 -> 8
    score = conv_0(h4)                        full,   8 -> 1

The concatenation puts the upsampled map first and the skip second; that order (and using the cells'
``h`` as skips) reproduces the authors' reference outputs (``tests/model/test_reference.py``).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from aarmvs.model.engines.convolution import conv2d, conv_layer
from aarmvs.model.layers import group_norm

CellState = tuple[torch.Tensor, torch.Tensor]
# (input channels, hidden channels) of the five cells.
CELL_SHAPES = ((32, 16), (16, 16), (16, 16), (32, 16), (32, 8))


class ConvLSTMCell(nn.Module):
    """``[i, f, o, g] = split(conv3x3(cat[x, h]))``; ``c' = sig(f) c + sig(i) tanh(g)``; ``h' = sig(o) tanh(c')``."""

    def __init__(self, input_channels: int, hidden_channels: int) -> None:
        super().__init__()
        self.hidden_channels = hidden_channels
        self.conv = nn.Conv2d(input_channels + hidden_channels, 4 * hidden_channels, kernel_size=3, padding=1, bias=True)

    def forward(self, x: torch.Tensor, state: CellState | None) -> CellState:
        """One step; ``state=None`` means zero ``h`` and ``c`` (the first hypothesis)."""
        hidden = self.hidden_channels
        if state is None:
            # h = 0: only the input half of the kernel contributes; c = 0: the forget gate is unused.
            gates = conv2d(x, self.conv.weight[:, : x.shape[1]], self.conv.bias, padding=1)
            sig = torch.sigmoid(gates[:, : 3 * hidden])
            cell = sig[:, :hidden] * torch.tanh(gates[:, 3 * hidden :])
        else:
            h, c = state
            gates = conv_layer(self.conv, torch.cat([x, h.to(x.dtype)], dim=1))
            sig = torch.sigmoid(gates[:, : 3 * hidden])
            cell = torch.addcmul(sig[:, hidden : 2 * hidden] * c, sig[:, :hidden], torch.tanh(gates[:, 3 * hidden :]))
        return sig[:, 2 * hidden :] * torch.tanh(cell), cell


class Deconv(nn.Module):
    """Transposed conv 3x3, stride 2, padding 1, output padding 1 (doubles H and W), then GN and ReLU."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.ConvTranspose2d(in_channels, out_channels, 3, stride=2, padding=1, output_padding=1, bias=True)
        self.gn = group_norm(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.gn(self.conv(x)))


class RecurrentRegularization(nn.Module):
    """Aggregated cost slice ``(B,32,H,W)`` + states -> score ``(B,H,W)`` + new states (H, W multiples of 4)."""

    def __init__(self) -> None:
        super().__init__()
        self.cell_list = nn.ModuleList(ConvLSTMCell(i, h) for i, h in CELL_SHAPES)
        (_, h0), (_, h1), (_, h2), (in3, h3), (in4, h4) = CELL_SHAPES
        # Each upsampling fills the input channels of its cell that the skip (h1, h0) leaves.
        self.deconv_0 = Deconv(h2, in3 - h1)
        self.deconv_1 = Deconv(h3, in4 - h0)
        self.conv_0 = nn.Conv2d(h4, 1, kernel_size=3, padding=1, bias=True)

    def forward(
        self, cost: torch.Tensor, states: list[CellState] | None = None
    ) -> tuple[torch.Tensor, list[CellState]]:
        """One hypothesis. ``states=None`` starts all cells at zero. The input to the stack is ``-cost``."""
        old = states if states is not None else [None] * len(self.cell_list)
        cells = self.cell_list
        s0 = cells[0](-cost, old[0])
        s1 = cells[1](F.max_pool2d(s0[0], 2), old[1])
        s2 = cells[2](F.max_pool2d(s1[0], 2), old[2])
        s3 = cells[3](torch.cat([self.deconv_0(s2[0]), s1[0]], dim=1), old[3])
        s4 = cells[4](torch.cat([self.deconv_1(s3[0]), s0[0]], dim=1), old[4])
        score = conv_layer(self.conv_0, s4[0]).squeeze(1)
        return score, [s0, s1, s2, s3, s4]
