"""The float32 route of a bfloat16 convolution computes what a bfloat16 convolution computes."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from aarmvs.model.engines.convolution import Convolution, emulates_bf16


def _rounded(values: torch.Tensor) -> torch.Tensor:
    return values.bfloat16().contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize(("transposed", "float32_route"), [(False, True), (True, True), (False, False)],
                         ids=["float32-route", "transposed-float32-route", "torch-bfloat16"])
def test_bfloat16_convolution_rounds_the_exact_sums_once(transposed: bool, float32_route: bool) -> None:
    """Against the float64 convolution of the same bfloat16 inputs and weights, rounded to bfloat16 once:
    the same value but where float32 sums in another order cross a rounding boundary (at most one unit
    in the last place, on few elements). Weights left in float32 differ on 41% of the elements, and so
    does torch's generic bfloat16 transposed convolution (28% here: it adds partial sums in bfloat16), which
    the float32 route therefore replaces too."""
    generator = torch.Generator().manual_seed(0)
    channels, outputs = 48, 64
    inputs = _rounded(torch.randn(1, channels, 24, 32, generator=generator))
    shape = (channels, outputs, 3, 3) if transposed else (outputs, channels, 3, 3)
    weight, bias = torch.randn(shape, generator=generator) / 20, torch.randn(outputs, generator=generator)
    options = dict(stride=2, padding=1, output_padding=1) if transposed else dict(padding=1)
    convolution = Convolution(weight, bias, torch.bfloat16, torch.device("cpu"), transposed, float32_route, **options)
    function = F.conv_transpose2d if transposed else F.conv2d
    exact = function(inputs.double(), weight.bfloat16().double(), bias.bfloat16().double(), **options)
    out = convolution(inputs)
    assert out.dtype == torch.bfloat16 and out.is_contiguous(memory_format=torch.channels_last)
    differs = out.double() != exact.bfloat16().double()
    one_unit = torch.ldexp(torch.ones_like(exact), torch.frexp(exact).exponent - 8) + 1e-5
    assert float(differs.double().mean()) <= 0.01
    assert bool(((out.double() - exact).abs() <= one_unit).all())


def test_float32_stays_float32() -> None:
    weight, bias = torch.randn(4, 8, 3, 3), torch.randn(4)
    convolution = Convolution(weight, bias, torch.float32, torch.device("cpu"), padding=1)
    inputs = torch.randn(1, 8, 6, 6)
    assert not convolution.float32_route and not emulates_bf16(torch.float32, torch.device("cpu"))
    torch.testing.assert_close(convolution(inputs), F.conv2d(inputs, weight, bias, padding=1))
