"""Modulated deformable convolution against plain convolutions and autograd."""

import functools

import pytest
import torch
import torch.nn.functional as F

from aarmvs.model.deform_conv import (
    SAMPLINGS,
    ModulatedDeformConv2d,
    modulated_deform_conv3x3,
    to_torchvision_offsets,
    torchvision_available,
    torchvision_deform_conv3x3,
)


def random_inputs(batch=2, channels=3, out_channels=4, height=7, width=9, dtype=torch.float32, seed=0):
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, channels, height, width, generator=generator, dtype=dtype)
    weight = torch.randn(out_channels, channels, 3, 3, generator=generator, dtype=dtype)
    bias = torch.randn(out_channels, generator=generator, dtype=dtype)
    return x, weight, bias


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_new_block_is_half_a_plain_conv(sampling):
    """Zero-initialised offsets and modulation sigmoid(0) = 0.5: exactly half the conv (plus the bias)."""
    block = ModulatedDeformConv2d(3, 4, sampling=sampling)
    x, _, _ = random_inputs()
    expected = 0.5 * F.conv2d(x, block.conv.weight, None, padding=1) + block.conv.bias.view(1, -1, 1, 1)
    torch.testing.assert_close(block(x), expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("sampling", SAMPLINGS)
@pytest.mark.parametrize("shift_rows, shift_cols", [(1, 0), (0, -2), (2, 1)])
def test_integer_offsets_equal_a_shifted_conv(shift_rows, shift_cols, sampling):
    x, weight, bias = random_inputs()
    batch, _, height, width = x.shape
    offset = torch.cat([torch.full((batch, 9, height, width), float(shift_rows)),
                        torch.full((batch, 9, height, width), float(shift_cols))], dim=1)
    mask = torch.ones(batch, 9, height, width)
    result = modulated_deform_conv3x3(x, offset, mask, weight, bias, sampling=sampling)
    # Sampling x at p + tap + shift == a valid conv over the zero-padded image's window moved by shift.
    pad = 3
    padded = F.pad(x, (pad, pad, pad, pad))
    top, left = pad + shift_rows - 1, pad + shift_cols - 1
    expected = F.conv2d(padded[:, :, top : top + height + 2, left : left + width + 2], weight, bias)
    torch.testing.assert_close(result, expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_offset_layout_is_rows_then_columns_for_row_major_taps(sampling):
    """Only the centre tap (index 4) on, moved by one row: y(p) = w * x(p + (1, 0))."""
    x = torch.arange(20.0).view(1, 1, 4, 5)
    weight = torch.zeros(1, 1, 3, 3)
    weight[0, 0, 1, 1] = 1.0
    offset = torch.zeros(1, 18, 4, 5)
    offset[:, 4] = 1.0  # row offset of tap 4
    result = modulated_deform_conv3x3(x, offset, torch.ones(1, 9, 4, 5), weight, None, sampling=sampling)
    expected = torch.cat([x[:, :, 1:], torch.zeros(1, 1, 1, 5)], dim=2)
    torch.testing.assert_close(result, expected)
    offset = torch.zeros(1, 18, 4, 5)
    offset[:, 9 + 4] = 1.0  # column offset of tap 4
    result = modulated_deform_conv3x3(x, offset, torch.ones(1, 9, 4, 5), weight, None, sampling=sampling)
    expected = torch.cat([x[:, :, :, 1:], torch.zeros(1, 1, 4, 1)], dim=3)
    torch.testing.assert_close(result, expected)


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_fractional_offsets_interpolate_bilinearly(sampling):
    x = torch.arange(20.0).view(1, 1, 4, 5)  # linear in rows and columns: bilinear is exact inside
    weight = torch.zeros(1, 1, 3, 3)
    weight[0, 0, 1, 1] = 1.0
    offset = torch.zeros(1, 18, 4, 5)
    offset[:, 4], offset[:, 13] = 0.25, 0.5
    mask = torch.full((1, 9, 4, 5), 0.5)
    result = modulated_deform_conv3x3(x, offset, mask, weight, None, sampling=sampling)
    expected = 0.5 * (x + 0.25 * 5 + 0.5)
    torch.testing.assert_close(result[..., :3, :4], expected[..., :3, :4])


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_gradcheck_in_double_precision(sampling):
    x, weight, bias = random_inputs(batch=1, channels=2, out_channels=2, height=4, width=5, dtype=torch.float64)
    generator = torch.Generator().manual_seed(1)
    # Keep fractional parts away from 0 so that bilinear kinks do not fall inside the finite differences.
    offset = (torch.rand(1, 18, 4, 5, generator=generator, dtype=torch.float64) * 0.6 + 0.2) * torch.sign(
        torch.randn(1, 18, 4, 5, generator=generator, dtype=torch.float64))
    mask = torch.rand(1, 9, 4, 5, generator=generator, dtype=torch.float64)
    inputs = tuple(t.clone().requires_grad_(True) for t in (x, offset, mask, weight, bias))
    function = functools.partial(modulated_deform_conv3x3, sampling=sampling)
    # fast_mode checks random projections of the Jacobian (the per-op overhead of the gather path makes
    # the full finite-difference Jacobian take ~10 s).
    assert torch.autograd.gradcheck(function, inputs, eps=1e-6, atol=1e-5, fast_mode=True)


def test_torchvision_offset_conversion_interleaves_rows_and_columns():
    offset = torch.arange(18.0).view(1, 18, 1, 1)
    converted = to_torchvision_offsets(offset).flatten().tolist()
    assert converted[:4] == [0.0, 9.0, 1.0, 10.0] and converted[-2:] == [8.0, 17.0]


@pytest.mark.skipif(not torchvision_available(), reason="torchvision does not import beside this torch build")
def test_torchvision_path_equals_plain_path():
    x, weight, bias = random_inputs(batch=2, channels=3, out_channels=4, height=8, width=10)
    generator = torch.Generator().manual_seed(2)
    offset = 2.0 * torch.randn(2, 18, 8, 10, generator=generator)
    mask = torch.rand(2, 9, 8, 10, generator=generator)
    torch.testing.assert_close(
        torchvision_deform_conv3x3(x, offset, mask, weight, bias), modulated_deform_conv3x3(x, offset, mask, weight, bias),
        atol=1e-4, rtol=1e-4,
    )


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_row_blocks_give_the_same_result(sampling):
    x, weight, bias = random_inputs(batch=2, channels=3, out_channels=4, height=11, width=6)
    generator = torch.Generator().manual_seed(3)
    offset = 1.5 * torch.randn(2, 18, 11, 6, generator=generator)
    mask = torch.rand(2, 9, 11, 6, generator=generator)
    whole = modulated_deform_conv3x3(x, offset, mask, weight, bias, sampling=sampling)
    blocked = modulated_deform_conv3x3(
        x, offset, mask, weight, bias, max_tap_elements=2 * 3 * 9 * 6 * 4, sampling=sampling  # 4 rows
    )
    torch.testing.assert_close(blocked, whole, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("scale", [0.7, 3.0, 12.0])
def test_samplings_agree_in_double_precision_also_far_outside_the_image(scale):
    """The authors' clamping only moves samples onto the zero border: same function as grid_sample."""
    x, weight, bias = random_inputs(batch=2, channels=3, out_channels=4, height=9, width=7, dtype=torch.float64)
    generator = torch.Generator().manual_seed(4)
    offset = scale * torch.randn(2, 18, 9, 7, generator=generator, dtype=torch.float64)
    mask = torch.rand(2, 9, 9, 7, generator=generator, dtype=torch.float64)
    results = [modulated_deform_conv3x3(x, offset, mask, weight, bias, sampling=name) for name in SAMPLINGS]
    torch.testing.assert_close(results[0], results[1], atol=1e-12, rtol=1e-12)


def test_unknown_sampling_is_rejected():
    x, weight, bias = random_inputs()
    offset, mask = torch.zeros(2, 18, 7, 9), torch.ones(2, 9, 7, 9)
    with pytest.raises(ValueError, match="sampling"):
        modulated_deform_conv3x3(x, offset, mask, weight, bias, sampling="nearest")
    with pytest.raises(ValueError, match="sampling"):
        ModulatedDeformConv2d(3, 4, sampling="nearest")
