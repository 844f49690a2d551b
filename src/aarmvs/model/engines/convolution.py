"""The fused engine's convolutions in its dtype, with a float32 route for bfloat16 where torch has no
bfloat16 convolution kernel.

On CPUs without AVX-512 or AMX (AVX2 ones such as AMD Zen 1-3) torch runs a bfloat16 convolution
through its generic im2col path and a bfloat16 matrix product, several times slower than its float32
oneDNN convolution (cell 0 at 160x120: 374 against 50 CPU ms on an AMD EPYC 7551, Zen 1). There
:class:`Convolution` convolves the bfloat16 input with the bfloat16 weights in float32 and rounds the
output to bfloat16 once: a product of two bfloat16 numbers is exact in float32 and the native kernel
sums the products in float32 too, so both give the same outputs up to the order of the sums
(``tests/model/engines/test_convolution.py``). Elsewhere (float32, other devices, CPUs with bfloat16
convolutions) the convolution runs in its dtype as it is.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F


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
