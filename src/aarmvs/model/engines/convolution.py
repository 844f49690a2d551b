"""The engines' convolutions: the fused engine's in its dtype, with a float32 route for bfloat16 where
torch has no bfloat16 convolution kernel; float64 ones (the reference engine's) as shifted matrix products.

On CPUs without AVX-512 or AMX (AVX2 ones such as AMD Zen 1-3) torch runs a bfloat16 convolution
through its generic im2col path and a bfloat16 matrix product, several times slower than its float32
oneDNN convolution (cell 0 at 160x120: 374 against 50 CPU ms on an AMD EPYC 7551, Zen 1). There
:class:`Convolution` convolves the bfloat16 input with the bfloat16 weights in float32 and rounds the
output to bfloat16 once: a product of two bfloat16 numbers is exact in float32 and the native kernel
sums the products in float32 too, so both give the same outputs up to the order of the sums
(``tests/model/engines/test_convolution.py``). Elsewhere (float32, other devices, CPUs with bfloat16
convolutions) the convolution runs in its dtype as it is.

torch has no oneDNN float64 convolution either: it runs ``im2col`` and a float64 matrix product
(``aten::_slow_conv2d_forward``). The module-by-module reference engine runs float64 (the exact
computation that float32 results are checked against) and spends most of its time there, so
:func:`conv2d` computes a float64 3x3, stride-1, padding-1 convolution on the CPU
(:func:`shifted_conv3x3`) as matrix products of the tap weights with shifted slices of the once-padded,
flattened input, without the nine-fold ``im2col`` copy. On an AMD EPYC 7551 (Zen 1, one thread,
``benchmarks/bench_convolution.py``, CPU ms) it is 1.3x faster than ``F.conv2d`` for cell 0 (64 outputs
from 48 channels at 160x120), 1.6x for cell 4 (32 from 40), 5x for the reweighting convolution (4 from 32,
two views) and on par (0.95-1.05x) for the cells at 80x60; equal to ``F.conv2d`` within float64
rounding (``tests/model/engines/test_convolution.py``). The float64 forward of one tiny reference view
(``tests/model/test_reference.py``) takes 24-25 CPU s with it against 30-33 without (two runs each, same
CPU, loaded). Every other convolution goes to ``F.conv2d``.
"""

from __future__ import annotations

import functools

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.modules.utils import _pair

#: Output channels up to which :func:`shifted_conv3x3` multiplies all nine taps' weights in one product
#: and adds the nine shifted planes of it (products with so few rows run far below the CPU's peak),
#: rather than accumulating one product per kernel row.
FEW_OUTPUTS = 8


@functools.lru_cache(maxsize=1)
def cpu_has_bf16_convolution() -> bool:
    """Whether torch's oneDNN convolutions take bfloat16 on this CPU (AVX-512 BW/VL/DQ or AMX)."""
    check = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    try:
        return torch.backends.mkldnn.is_available() and (check is None or bool(check()))
    except RuntimeError:
        return True


def emulates_bf16(dtype: torch.dtype, device: torch.device) -> bool:
    """Whether a ``dtype`` convolution on ``device`` runs in float32 (bfloat16 on a CPU without its kernels)."""
    return dtype == torch.bfloat16 and device.type == "cpu" and not cpu_has_bf16_convolution()


class Convolution:
    """``conv2d`` (or ``conv_transpose2d`` with ``transposed``) with fixed parameters in ``dtype``, channels-last
    weights; its output is in ``dtype``, channels-last for a channels-last input.

    ``float32_route``: compute a bfloat16 convolution in float32 from the bfloat16-rounded weights and
    input (default: where this CPU has no bfloat16 kernel, :func:`emulates_bf16`)."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, dtype: torch.dtype, device: torch.device,
                 transposed: bool = False, float32_route: bool | None = None, **options: int) -> None:
        self.dtype = dtype
        self.float32_route = emulates_bf16(dtype, device) if float32_route is None else float32_route
        compute = torch.float32 if self.float32_route else dtype
        # Rounded to the run's dtype first: the float32 route multiplies the same bfloat16 weights.
        self.weight = weight.detach().to(device, dtype).to(compute).contiguous(memory_format=torch.channels_last)
        self.bias = bias.detach().to(device, dtype).to(compute)
        self.function = F.conv_transpose2d if transposed else F.conv2d
        self.options = options

    def __call__(self, inputs: torch.Tensor) -> torch.Tensor:
        if not self.float32_route:
            return self.function(inputs, self.weight, self.bias, **self.options)
        return self.function(inputs.float(), self.weight, self.bias, **self.options).to(self.dtype)


def shifted_route_applies(inputs: torch.Tensor, weight: torch.Tensor, stride: int | tuple[int, int] = 1,
                          padding: int | tuple[int, int] | str = 0, dilation: int | tuple[int, int] = 1,
                          groups: int = 1) -> bool:
    """Whether :func:`conv2d` computes this convolution with :func:`shifted_conv3x3`: float64 on the CPU,
    a 3x3 kernel, stride 1, padding 1, no dilation or groups, a batch ``(N, C, H, W)``."""
    return (inputs.dtype == torch.float64 and inputs.device.type == "cpu" and inputs.dim() == 4
            and weight.dtype == torch.float64 and tuple(weight.shape[2:]) == (3, 3) and groups == 1
            and not isinstance(padding, str) and _pair(padding) == (1, 1) and _pair(stride) == (1, 1)
            and _pair(dilation) == (1, 1))


def shifted_conv3x3(inputs: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """``F.conv2d(inputs, weight, bias, padding=1)`` for a 3x3 ``weight``, as matrix products.

    The input is padded once (one extra row at the bottom, so that every shifted slice stays in range)
    and flattened to ``(C, (H+3) (W+2))``; the output is computed over the padded width, where tap
    ``(ky, kx)`` of output column ``p`` reads input column ``p + ky (W+2) + kx``, and the two extra
    columns are dropped. With many output channels the input is stacked with its one- and two-column
    shifts into ``(3 C, ...)`` once and three products, one per kernel row ``ky`` (``(O, 3 C)`` weights
    with the stack shifted by ``ky`` rows), accumulate into the output: a third of the output passes
    of nine ``(O, C)`` products. With few
    outputs (:data:`FEW_OUTPUTS`) one ``(9 O, C)`` product gives every tap and its nine shifted planes
    are added. Differentiable; the output has the input's memory format.
    """
    batch, channels, height, width = inputs.shape
    outputs, row = weight.shape[0], width + 2
    length = height * row
    span = length + 2 * row  # the columns the three kernel rows read
    padded = F.pad(inputs, (1, 1, 1, 2)).reshape(batch, channels, -1)
    start = (bias if bias is not None else weight.new_zeros(outputs))[:, None].expand(outputs, length)
    few = outputs <= FEW_OUTPUTS
    # Few outputs: (9 O, C), tap ky * 3 + kx. Else per kernel row ky: (O, 3 C), columns kx * C + c.
    taps = weight.permute(2, 3, 0, 1).reshape(9 * outputs, channels) if few else \
        weight.permute(2, 0, 3, 1).reshape(3, outputs, 3 * channels)
    items = []
    for item in padded:
        if few:
            planes = torch.mm(taps, item).view(9, outputs, -1)
            out = start + planes[0, :, :length]
            for tap in range(1, 9):
                offset = tap // 3 * row + tap % 3
                out = out.add_(planes[tap, :, offset : offset + length])
        else:
            stacked = torch.cat([item[:, shift : shift + span] for shift in range(3)])
            out = torch.addmm(start, taps[0], stacked[:, :length])
            for ky in (1, 2):
                out = out.addmm_(taps[ky], stacked[:, ky * row : ky * row + length])
        items.append(out)
    result = torch.stack(items).view(batch, outputs, height, row)[..., :width]
    return result.contiguous(memory_format=torch.channels_last if _is_channels_last(inputs) else torch.contiguous_format)


def _is_channels_last(inputs: torch.Tensor) -> bool:
    return inputs.is_contiguous(memory_format=torch.channels_last) and not inputs.is_contiguous()


def conv2d(inputs: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None,
           stride: int | tuple[int, int] = 1, padding: int | tuple[int, int] | str = 0,
           dilation: int | tuple[int, int] = 1, groups: int = 1) -> torch.Tensor:
    """``F.conv2d``, computed by :func:`shifted_conv3x3` where that is faster (:func:`shifted_route_applies`)."""
    if shifted_route_applies(inputs, weight, stride, padding, dilation, groups):
        return shifted_conv3x3(inputs, weight, bias)
    return F.conv2d(inputs, weight, bias, stride, padding, dilation, groups)


def conv_layer(layer: nn.Conv2d, inputs: torch.Tensor) -> torch.Tensor:
    """``layer(inputs)`` through :func:`conv2d` (a layer that pads other than with zeros runs as it is)."""
    if layer.padding_mode != "zeros":
        return layer(inputs)
    return conv2d(inputs, layer.weight, layer.bias, layer.stride, layer.padding, layer.dilation, layer.groups)
