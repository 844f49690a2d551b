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

from aarmvs.model.layers import group_norm, nchw_view, pixel_group_norm, pixel_view

CellState = tuple[torch.Tensor, torch.Tensor]
# (input channels, hidden channels) of the five cells.
CELL_SHAPES = ((32, 16), (16, 16), (16, 16), (32, 16), (32, 8))


class ConvLSTMCell(nn.Module):
    """``[i, f, o, g] = split(conv3x3(cat[x, h]))``; ``c' = sig(f) c + sig(i) tanh(g)``; ``h' = sig(o) tanh(c')``."""

    def __init__(self, input_channels: int, hidden_channels: int) -> None:
        super().__init__()
        self.hidden_channels = hidden_channels
        self.conv = nn.Conv2d(input_channels + hidden_channels, 4 * hidden_channels, kernel_size=3, padding=1, bias=True)

    def zero_state(self, x: torch.Tensor) -> CellState:
        shape = (x.shape[0], self.hidden_channels, x.shape[2], x.shape[3])
        zeros = torch.zeros(shape, dtype=x.dtype, device=x.device)
        return zeros, zeros

    def forward(self, x: torch.Tensor, state: CellState | None) -> CellState:
        """One step; ``state=None`` means zero ``h`` and ``c`` (the first hypothesis)."""
        hidden = self.hidden_channels
        if state is None:
            # h = 0: only the input half of the kernel contributes; c = 0: the forget gate is unused.
            gates = F.conv2d(x, self.conv.weight[:, : x.shape[1]], self.conv.bias, padding=1)
            sig = torch.sigmoid(gates[:, : 3 * hidden])
            cell = sig[:, :hidden] * torch.tanh(gates[:, 3 * hidden :])
        else:
            h, c = state
            gates = self.conv(torch.cat([x, h.to(x.dtype)], dim=1))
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
        self.deconv_0 = Deconv(16, 16)
        self.deconv_1 = Deconv(16, 16)
        self.conv_0 = nn.Conv2d(8, 1, kernel_size=3, padding=1, bias=True)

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
        score = self.conv_0(s4[0]).squeeze(1)
        return score, [s0, s1, s2, s3, s4]


# Fused inference recurrence ------------------------------------------------------------------------
class _FusedCell:
    """One ConvLSTM cell over a preallocated channels-last input buffer ``[inputs..., h]``.

    ``buffer`` is ``(H*W, Cin + Ch)`` pixel-major: the caller writes the cell input into the first
    ``Cin`` columns, the cell keeps its own ``h`` in the last ``Ch`` (and copies it to ``mirrors``,
    column slices of other buffers that take it as a skip input).

    Gate arithmetic: element-wise kernels on column slices of the pixel-major gates are several times
    slower than on whole rows, so one ``sigmoid`` covers all four gates, with the candidate gate
    taken as ``tanh(z) = 2 sigmoid(2 z) - 1`` (its kernel rows and bias are doubled once here).
    """

    def __init__(self, cell: ConvLSTMCell, height: int, width: int, dtype: torch.dtype, device: torch.device) -> None:
        self.height, self.width, self.hidden = height, width, cell.hidden_channels
        channels = cell.conv.in_channels
        doubling = torch.ones(4 * self.hidden, dtype=cell.conv.weight.dtype, device=cell.conv.weight.device)
        doubling[3 * self.hidden :] = 2.0
        weight = cell.conv.weight.detach() * doubling.view(-1, 1, 1, 1)
        self.weight = weight.to(device, dtype).contiguous(memory_format=torch.channels_last)
        self.bias = (cell.conv.bias.detach() * doubling).to(device, dtype)
        self.buffer = torch.zeros(height * width, channels, dtype=dtype, device=device)
        # The cell state stays in at least float32 (it accumulates over all hypotheses).
        self.cell = torch.zeros(height * width, self.hidden, dtype=torch.promote_types(dtype, torch.float32), device=device)
        self.mirrors: list[torch.Tensor] = []

    @property
    def inputs(self) -> torch.Tensor:
        """The input columns ``(H*W, Cin)`` of the buffer (write the cell input here)."""
        return self.buffer[:, : self.buffer.shape[1] - self.hidden]

    @property
    def h(self) -> torch.Tensor:
        """The current hidden state ``(H*W, Ch)`` (a column slice of the buffer)."""
        return self.buffer[:, self.buffer.shape[1] - self.hidden :]

    def step(self) -> torch.Tensor:
        """Advances the cell by one hypothesis; returns the new ``h`` (a view of the buffer)."""
        hidden = self.hidden
        gates = pixel_view(F.conv2d(nchw_view(self.buffer, self.height, self.width), self.weight, self.bias, padding=1))
        cell = self.cell
        # Low-precision convolutions: the gate arithmetic still runs in the cell state's precision.
        gates = gates.to(cell.dtype).sigmoid_()
        candidate = gates[:, 3 * hidden :].mul_(2.0).sub_(1.0)
        cell.mul_(gates[:, hidden : 2 * hidden]).addcmul_(gates[:, :hidden], candidate)
        h = self.h
        torch.mul(gates[:, 2 * hidden : 3 * hidden], torch.tanh(cell), out=h)
        for mirror in self.mirrors:
            mirror.copy_(h)
        return h


def _max_pool_into(source: torch.Tensor, height: int, width: int, target: torch.Tensor) -> None:
    """2x2 max-pool of pixel-major ``source (H*W, C)`` into pixel-major ``target (H*W/4, C)``.

    Three element-wise maxima over the strided corner views (several times faster on the CPU than
    ``amax`` over the window dimensions or ``max_pool2d`` plus a copy).
    """
    quads = source.unflatten(0, (height // 2, 2, width // 2, 2))
    pooled = target.view(height // 2, width // 2, source.shape[1])
    torch.maximum(quads[:, 0, :, 0], quads[:, 0, :, 1], out=pooled)
    pooled.copy_(torch.maximum(pooled, torch.maximum(quads[:, 1, :, 0], quads[:, 1, :, 1])))


class FusedRecurrence:
    """Inference-only :class:`RecurrentRegularization` over preallocated channels-last buffers.

    Write ``-cost`` (``(H*W, 32)`` pixel-major) into :attr:`cost_input`, call :meth:`step`, get the
    score ``(H, W)``. Equivalent to the module (same operations; convolution rounding may differ in
    the last bits because channels-last convolutions sum in another order). States start at zero.
    """

    def __init__(self, module: RecurrentRegularization, height: int, width: int, dtype: torch.dtype,
                 device: torch.device) -> None:
        self.height, self.width, self.dtype = height, width, dtype
        sizes = [(height, width), (height // 2, width // 2), (height // 4, width // 4), (height // 2, width // 2), (height, width)]
        self.cells = [_FusedCell(cell, h, w, dtype, device) for cell, (h, w) in zip(module.cell_list, sizes)]
        c0, c1, _, c3, c4 = self.cells
        # Skips: cell3 reads cat[deconv_0(h2), h1], cell4 reads cat[deconv_1(h3), h0].
        c1.mirrors.append(c3.inputs[:, 16:])
        c0.mirrors.append(c4.inputs[:, 16:])
        self.deconvs = [self._deconv_params(module.deconv_0, dtype, device), self._deconv_params(module.deconv_1, dtype, device)]
        # The score convolution (8 -> 1, a tiny share of the FLOPs) runs in float32 or wider: a bfloat16
        # score would round the softmax logits to 8 bits (95.9% of bf16 winners within one hypothesis of
        # float32 against 98.9% with it in float32; docs/performance.md).
        precise = torch.promote_types(dtype, torch.float32)
        self.output_weight = module.conv_0.weight.detach().to(device, precise).contiguous(memory_format=torch.channels_last)
        self.output_bias = module.conv_0.bias.detach().to(device, precise)

    @staticmethod
    def _deconv_params(deconv: Deconv, dtype: torch.dtype, device: torch.device) -> tuple:
        as_type = lambda p: p.detach().to(device, dtype)  # noqa: E731
        weight = as_type(deconv.conv.weight).contiguous(memory_format=torch.channels_last)
        return (weight, as_type(deconv.conv.bias), deconv.gn.num_groups,
                as_type(deconv.gn.weight), as_type(deconv.gn.bias), deconv.gn.eps)

    @property
    def cost_input(self) -> torch.Tensor:
        """``(H*W, 32)`` columns of the first cell's buffer: write minus the aggregated cost here."""
        return self.cells[0].inputs

    def _deconv_into(self, which: int, source: torch.Tensor, size: tuple[int, int], target: torch.Tensor) -> None:
        weight, bias, groups, gn_weight, gn_bias, eps = self.deconvs[which]
        # The h columns are copied out once: the transposed convolution wants a dense channels-last input.
        dense = nchw_view(source.contiguous(), *size)
        up = pixel_view(F.conv_transpose2d(dense, weight, bias, stride=2, padding=1, output_padding=1))
        pixel_group_norm(up, groups, gn_weight, gn_bias, eps, out=target).clamp_(min=0)

    def step(self) -> torch.Tensor:
        """One hypothesis through the five cells; returns the score ``(H, W)``."""
        c0, c1, c2, c3, c4 = self.cells
        height, width = self.height, self.width
        h0 = c0.step()
        _max_pool_into(h0, height, width, c1.inputs)
        h1 = c1.step()
        _max_pool_into(h1, height // 2, width // 2, c2.inputs)
        h2 = c2.step()
        self._deconv_into(0, h2, (height // 4, width // 4), c3.inputs[:, :16])
        h3 = c3.step()
        self._deconv_into(1, h3, (height // 2, width // 2), c4.inputs[:, :16])
        h4 = c4.step()
        h4 = h4.to(self.output_weight.dtype)
        score = F.conv2d(nchw_view(h4, height, width), self.output_weight, self.output_bias, padding=1)
        return score.view(height, width)
