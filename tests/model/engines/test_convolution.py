"""The float32 route of a bfloat16 convolution computes what a bfloat16 convolution computes; the shifted
products of a float64 convolution compute what ``F.conv2d`` computes."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from aarmvs.model.engines.convolution import FEW_OUTPUTS, Convolution, conv2d, conv_layer, emulates_bf16, shifted_route_applies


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


@pytest.mark.parametrize(("batch", "channels", "outputs", "height", "width", "channels_last"), [
    (1, 48, 64, 30, 40, False),  # one product per kernel row (a ConvLSTM cell)
    (2, 32, 4, 24, 32, False),  # few outputs: one product of all taps, shifted planes added (the reweighting)
    (2, 40, 32, 17, 9, True),  # channels-last, odd sizes
    (1, 8, 1, 5, 7, True),
], ids=["cell", "few-outputs", "channels-last", "one-output"])
def test_float64_shifted_products_equal_conv2d(batch, channels, outputs, height, width, channels_last) -> None:
    generator = torch.Generator().manual_seed(1)
    inputs = torch.randn(batch, channels, height, width, generator=generator, dtype=torch.float64)
    if channels_last:
        inputs = inputs.contiguous(memory_format=torch.channels_last)
    weight = torch.randn(outputs, channels, 3, 3, generator=generator, dtype=torch.float64)
    bias = torch.randn(outputs, generator=generator, dtype=torch.float64)
    assert shifted_route_applies(inputs, weight, padding=1)
    expected = F.conv2d(inputs, weight, bias, padding=1)
    memory_format = torch.channels_last if channels_last else torch.contiguous_format  # as F.conv2d's
    assert expected.is_contiguous(memory_format=memory_format)
    for out in (conv2d(inputs, weight, bias, padding=1), conv2d(inputs, weight, None, padding=(1, 1)) + bias[:, None, None]):
        assert out.shape == expected.shape and out.is_contiguous(memory_format=memory_format)
        assert float((out - expected).abs().max() / expected.abs().max()) <= 1e-12
    assert (outputs <= FEW_OUTPUTS) == (outputs in (1, 4))  # both routes are among the shapes


def test_float64_shifted_products_have_the_gradients_of_conv2d() -> None:
    generator = torch.Generator().manual_seed(2)
    layer = torch.nn.Conv2d(6, 12, 3, padding=1).double()
    inputs = torch.randn(2, 6, 7, 5, generator=generator, dtype=torch.float64, requires_grad=True)
    gradients = []
    for convolve in (layer, lambda x: conv_layer(layer, x)):
        layer.zero_grad()
        inputs.grad = None
        (convolve(inputs) ** 2).sum().backward()
        gradients.append([inputs.grad.clone(), layer.weight.grad.clone(), layer.bias.grad.clone()])
    for got, expected in zip(gradients[1], gradients[0]):
        torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)


def test_other_convolutions_go_to_conv2d() -> None:
    """float32, strided, unpadded, grouped, 1x1 and dilated convolutions are ``F.conv2d``'s own, and a layer
    padding other than with zeros is the layer's own, bit for bit."""
    generator = torch.Generator().manual_seed(3)
    inputs = torch.randn(1, 8, 12, 10, generator=generator, dtype=torch.float64)
    weight = torch.randn(8, 8, 3, 3, generator=generator, dtype=torch.float64)
    cases = [(inputs.float(), weight.float(), dict(padding=1)), (inputs, weight, dict(padding=1, stride=2)),
             (inputs, weight, dict(padding=0)), (inputs, weight[:, :4], dict(padding=1, groups=2)),
             (inputs, weight[:, :, :1, :1], dict(padding=1)), (inputs, weight, dict(padding=2, dilation=2))]
    for x, w, options in cases:
        assert not shifted_route_applies(x, w, **options)
        assert torch.equal(conv2d(x, w, None, **options), F.conv2d(x, w, None, **options))
    reflecting = torch.nn.Conv2d(8, 8, 3, padding=1, padding_mode="reflect").double()  # its own padding
    assert torch.equal(conv_layer(reflecting, inputs), reflecting(inputs))
