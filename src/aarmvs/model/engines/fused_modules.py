"""The fused engine's forms of the network's inference modules, over pixel-major ``(H*W, C)`` buffers.

:class:`FastReweighting` is :class:`~aarmvs.model.aggregation.ViewReweighting` and
:class:`FusedRecurrence` is :class:`~aarmvs.model.regularization.RecurrentRegularization`, computed with
the same operations in another memory layout (``tests/model/engines/test_engines.py`` holds them equal).
Both are built from the modules' named parts and check the structure they fold when built: a network
they cannot follow raises :class:`~aarmvs.errors.AarmvsError` instead of computing something else.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from aarmvs.errors import AarmvsError
from aarmvs.model.engines.compiled import as_array
from aarmvs.model.aggregation import ViewReweighting
from aarmvs.model.engines.convolution import Convolution
from aarmvs.model.engines.pixel_major import (
    nchw_view,
    pixel_group_norm,
    pixel_view,
    planar_group_norm,
)
from aarmvs.model.regularization import ConvLSTMCell, Deconv, RecurrentRegularization


def _require(condition: bool, what: str) -> None:
    if not condition:
        raise AarmvsError(f"the fused inference engine cannot follow this network: {what} (use engine='reference')")


def _is_conv(layer: nn.Module, kernel: int) -> bool:
    return type(layer) is nn.Conv2d and layer.kernel_size == (kernel, kernel) and layer.stride == (1, 1) and layer.bias is not None


def _check_recurrence(module: RecurrentRegularization) -> None:
    """The U-shape the fused recurrence computes: five cells, two upsamplings with skips, a 3x3 score conv."""
    cells = list(module.cell_list)
    _require(len(cells) == 5 and all(type(c) is ConvLSTMCell for c in cells), "the regulariser must have five ConvLSTM cells")
    _require(all(_is_conv(c.conv, 3) and c.conv.padding == (1, 1) for c in cells), "cell convolutions must be 3x3, padding 1")
    inputs = [c.conv.in_channels - c.hidden_channels for c in cells]
    hidden = [c.hidden_channels for c in cells]
    up0, up1 = module.deconv_0.conv, module.deconv_1.conv
    _require(type(module.deconv_0) is Deconv and type(module.deconv_1) is Deconv, "upsampling must be Deconv layers")
    _require(inputs[1] == hidden[0] and inputs[2] == hidden[1], "cells 1 and 2 must read the pooled h of cells 0 and 1")
    _require(up0.in_channels == hidden[2] and inputs[3] == up0.out_channels + hidden[1], "cell 3 must read [deconv_0(h2), h1]")
    _require(up1.in_channels == hidden[3] and inputs[4] == up1.out_channels + hidden[0], "cell 4 must read [deconv_1(h3), h0]")
    _require(_is_conv(module.conv_0, 3) and module.conv_0.in_channels == hidden[4] and module.conv_0.out_channels == 1,
             "the score conv must be 3x3 from the last cell's h to one channel")


class FastReweighting:
    """Inference-only :class:`ViewReweighting` on one pixel-major cost map ``(H*W, 32)``.

    The 3x3 convolution runs channels-last on the map as it lies in memory, in ``dtype`` (float32 or
    bfloat16). Its 4-channel output is then made planar ``(4, H*W)``, and everything after it (three
    GroupNorms, three 1x1 convolutions as ``(4, 4) @ (4, H*W)`` products, the sigmoid) runs along
    whole planes, in float32: pixel rows of 4 values do not vectorise (the planar tail is about 2x
    faster), bfloat16 element-wise kernels are slower than float32 ones on the CPU, and the weights
    scale every view's cost. Parameters are converted once.
    """

    def __init__(self, module: ViewReweighting, dtype: torch.dtype, device: torch.device,
                 kernels: ModuleType | None = None) -> None:
        residual = module.residual
        _require(_is_conv(module.conv, 3) and module.conv.padding == (1, 1), "the reweighting conv must be 3x3, padding 1")
        for conv in (residual.inner_conv, residual.outer_conv, module.head):
            _require(_is_conv(conv, 1), "the reweighting residual block and head must be 1x1 convolutions")
        _require(module.head.out_channels == 1 and isinstance(module.reweight_network[-1], nn.Sigmoid),
                 "the reweighting head must give one sigmoid channel")
        precise = torch.promote_types(dtype, torch.float32)
        as_type = lambda p, to=precise: p.detach().to(device, to)  # noqa: E731
        self.conv = Convolution(module.conv.weight, module.conv.bias, dtype, device, padding=1)
        norms = (module.norm, residual.inner_norm, residual.outer_norm)
        self.norms = [(n.num_groups, as_type(n.weight), as_type(n.bias), n.eps) for n in norms]
        linears = (residual.inner_conv, residual.outer_conv, module.head)
        self.linears = [(as_type(c.weight.flatten(1)), as_type(c.bias).unsqueeze(1)) for c in linears]
        self.precise = precise
        self.kernels = kernels
        self.scratch: np.ndarray | None = None
        if kernels is not None:
            _require(len({(n.num_groups, n.eps) for n in norms}) == 1, "the reweighting GroupNorms must share groups and eps")
            _require(module.conv.out_channels == 4, "the compiled reweighting tail takes a 4-channel conv")
            self.packed = self._packed_parameters()
            # float32: the 3x3 conv as a matrix product with every tap's weights (bfloat16 keeps oneDNN's conv).
            weight = module.conv.weight.detach()
            self.tap_weight = (weight.permute(1, 2, 3, 0).reshape(weight.shape[1], -1).to(device, dtype).contiguous()
                               if dtype == torch.float32 else None)
            self.tap_bias = module.conv.bias.detach().float().contiguous().numpy()
            self.taps: torch.Tensor | None = None

    def _packed_parameters(self) -> tuple:
        """The tail's parameters as the compiled :func:`~.numba_kernels.reweight_factor` takes them."""
        (first, first_bias), (second, second_bias), (last, last_bias) = self.linears
        norms = torch.stack([torch.stack([weight, bias]) for _, weight, bias, _ in self.norms]).float().numpy()
        groups, eps = self.norms[0][0], self.norms[0][3]
        weights = torch.stack([first, second]).float().contiguous().numpy()
        biases = torch.stack([first_bias[:, 0], second_bias[:, 0]]).float().contiguous().numpy()
        return norms, float(eps), int(groups), weights, biases, last[0].float().contiguous().numpy(), np.float32(last_bias[0, 0])

    def accumulate(self, cost: torch.Tensor, cost_low: torch.Tensor | None, total: torch.Tensor, first: bool,
                   height: int, width: int, mean_into: tuple[torch.Tensor, int] | None = None) -> None:
        """``total (+)= (1 + w(cost)) * cost`` for pixel-major float32 ``total`` and ``cost`` (``cost_low``: the
        cost in the convolution dtype when that is not float32; the compiled kernels also take ``cost`` in
        bfloat16, the one copy the bf16 sweep keeps, and sum in float32). The compiled kernels take
        ``mean_into = (buffer, views)`` for the last view and write ``-total / views`` into the first
        columns of ``buffer`` instead (the eager caller divides afterwards)."""
        conv_input = cost if cost_low is None else cost_low
        if self.kernels is None:
            factor = self.weights(conv_input, height, width).add_(1.0)
            torch.mul(factor, cost, out=total) if first else total.addcmul_(factor, cost)
            return
        pixels = conv_input.shape[0]
        if self.scratch is None or self.scratch.shape[2] != pixels:  # reused: no page faults per view
            self.scratch = np.empty((4, 4, pixels), np.float32)
        planar = self.scratch[0]
        if conv_input.dtype == torch.bfloat16:
            self.kernels.planar_from_pixels(as_array(pixel_view(self.conv(nchw_view(conv_input, height, width)))), planar)
        else:
            if self.taps is None or self.taps.shape[0] != pixels:
                self.taps = torch.empty(pixels, self.tap_weight.shape[1], dtype=self.tap_weight.dtype)
            taps = torch.mm(conv_input, self.tap_weight, out=self.taps)
            self.kernels.shifted_tap_sums(taps.numpy(), self.tap_bias, width, planar)
        self.kernels.reweight_factor(self.scratch, *self.packed)
        buffer, views = mean_into if mean_into is not None else (cost[:0], 1)  # an empty target in the buffer's dtype
        self.kernels.accumulate_weighted(self.scratch[1, 0], as_array(cost), total.numpy(), first, np.float32(-views),
                                         as_array(buffer))

    def weights(self, cost: torch.Tensor, height: int, width: int) -> torch.Tensor:
        """Attention ``(H*W, 1)`` in (0, 1), float32 or wider, of a pixel-major cost ``(H*W, 32)`` in ``dtype``."""
        conv = self.conv(nchw_view(cost, height, width))
        hidden = conv[0].to(self.precise).contiguous().view(conv.shape[1], -1)  # planar (4, H*W)
        (first, first_bias), (second, second_bias), (last, last_bias) = self.linears
        hidden = planar_group_norm(hidden, *self.norms[0]).relu_()
        stem = planar_group_norm(torch.addmm(first_bias, first, hidden), *self.norms[1]).relu_()
        stem = planar_group_norm(torch.addmm(second_bias, second, stem), *self.norms[2])
        return torch.addmm(last_bias, last, stem.add_(hidden).relu_()).sigmoid_().view(-1, 1)


class FusedCell:
    """One ConvLSTM cell over a preallocated channels-last input buffer ``[inputs..., h]``.

    ``buffer`` is ``(H*W, Cin + Ch)`` pixel-major: the caller writes the cell input into the first
    ``Cin`` columns, the cell keeps its own ``h`` in the last ``Ch`` (and copies it to ``mirrors``,
    column slices of other buffers that take it as a skip input).

    Gate arithmetic: element-wise kernels on column slices of the pixel-major gates are several times
    slower than on whole rows, so one ``sigmoid`` covers all four gates, with the candidate gate
    taken as ``tanh(z) = 2 sigmoid(2 z) - 1`` (its kernel rows and bias are doubled once here).
    """

    def __init__(self, cell: ConvLSTMCell, height: int, width: int, dtype: torch.dtype, device: torch.device,
                 kernels: ModuleType | None = None) -> None:
        self.height, self.width, self.hidden = height, width, cell.hidden_channels
        self.kernels = kernels
        channels = cell.conv.in_channels
        doubling = torch.ones(4 * self.hidden, dtype=cell.conv.weight.dtype, device=cell.conv.weight.device)
        doubling[3 * self.hidden :] = 2.0
        self.conv = Convolution(cell.conv.weight.detach() * doubling.view(-1, 1, 1, 1), cell.conv.bias.detach() * doubling,
                                dtype, device, padding=1)
        self.buffer = torch.zeros(height * width, channels, dtype=dtype, device=device)
        # The cell state stays in at least float32 (it accumulates over all hypotheses).
        self.cell = torch.zeros(height * width, self.hidden, dtype=torch.promote_types(dtype, torch.float32), device=device)
        #: ``(cell, column)``: the cells whose buffers take this cell's ``h`` as a skip input at ``column``.
        self.mirrors: list[tuple[FusedCell, int]] = []
        #: The cell whose input columns take the 2x2 max-pool of this cell's ``h`` (compiled kernels: in
        #: the same pass as the update).
        self.pool_target: FusedCell | None = None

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
        gates = pixel_view(self.conv(nchw_view(self.buffer, self.height, self.width)))
        if self.kernels is not None:
            mirror, column = (self.mirrors[0][0].buffer, self.mirrors[0][1]) if self.mirrors else (self.buffer[:0], 0)
            _require(len(self.mirrors) <= 1, "a cell's h may feed one skip")
            pooled = self.pool_target.buffer if self.pool_target is not None else self.buffer[:0]
            self.kernels.lstm_update(as_array(gates), self.cell.numpy(), as_array(self.buffer), self.buffer.shape[1] - hidden,
                                     as_array(mirror), column, self.width, as_array(pooled))
            return self.h
        cell = self.cell
        # Low-precision convolutions: the gate arithmetic still runs in the cell state's precision.
        gates = gates.to(cell.dtype).sigmoid_()
        candidate = gates[:, 3 * hidden :].mul_(2.0).sub_(1.0)
        cell.mul_(gates[:, hidden : 2 * hidden]).addcmul_(gates[:, :hidden], candidate)
        h = self.h
        torch.mul(gates[:, 2 * hidden : 3 * hidden], torch.tanh(cell), out=h)
        for other, column in self.mirrors:
            other.buffer[:, column : column + hidden].copy_(h)
        return h


def max_pool_into(source: torch.Tensor, height: int, width: int, target: torch.Tensor) -> None:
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
                 device: torch.device, kernels: ModuleType | None = None) -> None:
        self.height, self.width, self.dtype, self.kernels = height, width, dtype, kernels
        sizes = [(height, width), (height // 2, width // 2), (height // 4, width // 4), (height // 2, width // 2), (height, width)]
        _check_recurrence(module)
        self.cells = [FusedCell(cell, h, w, dtype, device, kernels) for cell, (h, w) in zip(module.cell_list, sizes)]
        c0, c1, c2, c3, c4 = self.cells
        # Skips: cell3 reads cat[deconv_0(h2), h1], cell4 reads cat[deconv_1(h3), h0].
        self.upsampled = (module.deconv_0.conv.out_channels, module.deconv_1.conv.out_channels)
        c1.mirrors.append((c3, self.upsampled[0]))
        c0.mirrors.append((c4, self.upsampled[1]))
        c0.pool_target, c1.pool_target = c1, c2
        self.deconvs = [self._deconv_params(module.deconv_0, dtype, device), self._deconv_params(module.deconv_1, dtype, device)]
        # The score convolution (8 -> 1, a tiny share of the FLOPs) runs in float32 or wider: a bfloat16
        # score would round the softmax logits to 8 bits (95.9% of bf16 winners within one hypothesis of
        # float32 against 98.9% with it in float32; docs/performance.md).
        precise = torch.promote_types(dtype, torch.float32)
        self.output_weight = module.conv_0.weight.detach().to(device, precise).contiguous(memory_format=torch.channels_last)
        self.output_bias = module.conv_0.bias.detach().to(device, precise)
        #: ``(9, Ch)``: the score conv's weight per tap (row ``3 dy + dx``), for the compiled kernels, and
        #: their buffers: a dense float32 copy of the last cell's ``h`` and the planar tap products.
        self.output_taps = module.conv_0.weight.detach()[0].reshape(-1, 9).t().to(device, precise).contiguous()
        self.hidden_out: torch.Tensor | None = None
        self.score_taps: torch.Tensor | None = None

    @staticmethod
    def _deconv_params(deconv: Deconv, dtype: torch.dtype, device: torch.device) -> tuple:
        as_type = lambda p: p.detach().to(device, dtype)  # noqa: E731
        convolution = Convolution(deconv.conv.weight, deconv.conv.bias, dtype, device, transposed=True, stride=2,
                                  padding=1, output_padding=1)
        return (convolution, deconv.gn.num_groups, as_type(deconv.gn.weight), as_type(deconv.gn.bias), deconv.gn.eps)

    @property
    def cost_input(self) -> torch.Tensor:
        """``(H*W, 32)`` columns of the first cell's buffer: write minus the aggregated cost here."""
        return self.cells[0].inputs

    def _deconv_into(self, which: int, source: torch.Tensor, size: tuple[int, int], target: FusedCell) -> None:
        """``relu(GN(deconv(source)))`` into the first columns of ``target``'s buffer."""
        convolution, groups, gn_weight, gn_bias, eps = self.deconvs[which]
        # The h columns are copied out once: the transposed convolution wants a dense channels-last input.
        dense = nchw_view(source.contiguous(), *size)
        up = pixel_view(convolution(dense))
        if self.kernels is None:
            out = target.buffer[:, : up.shape[1]]
            pixel_group_norm(up, groups, gn_weight, gn_bias, eps, out=out).clamp_(min=0)
            return
        self.kernels.group_norm_relu_into(as_array(up), groups, gn_weight.float().numpy(), gn_bias.float().numpy(), eps,
                                          as_array(target.buffer))

    def _pool_into(self, source: FusedCell, target: FusedCell) -> None:
        """2x2 max-pool of ``source``'s ``h`` into ``target``'s input columns (the compiled cell update
        pools as it goes)."""
        if self.kernels is None:
            max_pool_into(source.h, source.height, source.width, target.inputs)

    def step(self) -> torch.Tensor:
        """One hypothesis through the five cells; returns the score ``(H, W)``."""
        c0, c1, c2, c3, c4 = self.cells
        height, width = self.height, self.width
        c0.step()
        self._pool_into(c0, c1)
        c1.step()
        self._pool_into(c1, c2)
        h2 = c2.step()
        self._deconv_into(0, h2, (height // 4, width // 4), c3)
        h3 = c3.step()
        self._deconv_into(1, h3, (height // 2, width // 2), c4)
        h4 = c4.step()
        if self.kernels is not None:  # the 8 -> 1 conv as a matrix product and a sum of shifted products
            if self.hidden_out is None or self.hidden_out.shape[0] != h4.shape[0]:  # reused: no allocation per step
                self.hidden_out = torch.empty(h4.shape, dtype=torch.float32)
                self.score_taps = torch.empty(9, h4.shape[0], dtype=torch.float32)
            # A dense float32 copy (torch's strided bfloat16 conversion is several times slower).
            self.kernels.as_float32_into(as_array(h4), self.hidden_out.numpy())
            taps = torch.mm(self.output_taps, self.hidden_out.t(), out=self.score_taps)  # (9, H*W), planar
            score = torch.empty(height, width, dtype=taps.dtype)
            self.kernels.score_from_taps(taps.numpy(), np.float32(self.output_bias[0]), width, score.view(-1).numpy())
            return score
        h4 = h4.to(self.output_weight.dtype)
        score = F.conv2d(nchw_view(h4, height, width), self.output_weight, self.output_bias, padding=1)
        return score.view(height, width)
