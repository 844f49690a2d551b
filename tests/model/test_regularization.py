"""ConvLSTM cell against the paper's equations and the recurrent regulariser's shapes and recurrence."""

import torch
import torch.nn.functional as F

from aarmvs.model.regularization import ConvLSTMCell, RecurrentRegularization


def by_hand(cell: ConvLSTMCell, x, h, c):
    """Paper Sec. 3.3: [w, x, y, z] = conv(cat[v_in, v_prev]); i, f, o = sigmoid; g = tanh."""
    out = F.conv2d(torch.cat([x, h], 1), cell.conv.weight, cell.conv.bias, padding=1)
    w, xg, y, z = out.split(cell.hidden_channels, dim=1)
    i, f, o, g = torch.sigmoid(w), torch.sigmoid(xg), torch.sigmoid(y), torch.tanh(z)
    memory = c * f + i * g
    return o * torch.tanh(memory), memory


def test_convlstm_cell_matches_the_equations():
    torch.manual_seed(0)
    cell = ConvLSTMCell(5, 3)
    x, h, c = torch.randn(2, 5, 6, 7), torch.randn(2, 3, 6, 7), torch.randn(2, 3, 6, 7)
    expected_h, expected_c = by_hand(cell, x, h, c)
    got_h, got_c = cell(x, (h, c))
    torch.testing.assert_close(got_h, expected_h)
    torch.testing.assert_close(got_c, expected_c)


def test_convlstm_zero_state_shortcut_equals_explicit_zeros():
    torch.manual_seed(1)
    cell = ConvLSTMCell(4, 2)
    x = torch.randn(1, 4, 5, 5)
    zeros = torch.zeros(1, 2, 5, 5)
    for got, expected in zip(cell(x, None), by_hand(cell, x, zeros, zeros)):
        torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-5)


def test_regulariser_shapes_and_state_carry_over():
    torch.manual_seed(2)
    net = RecurrentRegularization().eval()
    cost = torch.rand(2, 32, 12, 16)
    score, states = net(cost)
    assert score.shape == (2, 12, 16)
    hidden_shapes = [tuple(h.shape[1:]) for h, _ in states]
    assert hidden_shapes == [(16, 12, 16), (16, 6, 8), (16, 3, 4), (16, 6, 8), (8, 12, 16)]
    again, _ = net(cost, states)
    fresh, _ = net(cost)
    assert not torch.allclose(again, score)  # the states matter
    torch.testing.assert_close(fresh, score)  # and start at zero
