"""Online softmax and running winner-take-all against the full softmax."""

import math

import pytest
import torch

from aarmvs.model.streaming import OnlineSoftmaxArgmax, depth_at, is_inverse_sweep


@pytest.mark.parametrize("scale", [1.0, 30.0, 1e4])
def test_online_softmax_equals_full_softmax(scale):
    generator = torch.Generator().manual_seed(0)
    scores = scale * torch.randn(2, 40, 5, 6, generator=generator)
    scores[0, 7, 0, 0] = 1e30 if scale > 1e3 else scores[0, 7, 0, 0]  # an extreme winner
    accumulator = OnlineSoftmaxArgmax()
    for d in range(scores.shape[1]):
        accumulator.update(scores[:, d])
    index, probability = accumulator.result()
    full = torch.softmax(scores.double(), dim=1)
    expected_probability, expected_index = full.max(dim=1)
    assert torch.equal(index, expected_index)
    torch.testing.assert_close(probability.double(), expected_probability, atol=1e-6, rtol=1e-5)
    assert torch.isfinite(probability).all()


def test_ties_keep_the_first_hypothesis_and_split_probability():
    accumulator = OnlineSoftmaxArgmax()
    for score in (1.0, 3.0, 3.0, 2.0):
        accumulator.update(torch.full((1, 1, 1), score))
    index, probability = accumulator.result()
    expected = torch.softmax(torch.tensor([1.0, 3.0, 3.0, 2.0]), 0)[1]
    assert index.item() == 1
    assert probability.item() == pytest.approx(expected.item(), rel=1e-6)


def test_bfloat16_scores_accumulate_in_float32():
    accumulator = OnlineSoftmaxArgmax()
    for value in (0.5, 1.5):
        accumulator.update(torch.full((1, 2, 2), value, dtype=torch.bfloat16))
    _, probability = accumulator.result()
    assert probability.dtype == torch.float32


def test_result_before_update_raises():
    with pytest.raises(ValueError):
        OnlineSoftmaxArgmax().result()


# Sub-hypothesis refinement ---------------------------------------------------------------------------
def _stream(scores: torch.Tensor, refine: str) -> OnlineSoftmaxArgmax:
    accumulator = OnlineSoftmaxArgmax(refine)
    for d in range(scores.shape[1]):
        accumulator.update(scores[:, d])
    return accumulator


@pytest.mark.parametrize("refine", ["parabola", "window"])
def test_streamed_offsets_equal_the_formula_on_all_scores(refine):
    generator = torch.Generator().manual_seed(1)
    scores = 4.0 * torch.randn(2, 25, 6, 7, generator=generator)
    scores[0, 0, 0, 0] = 50.0  # winner at the first hypothesis
    scores[0, -1, 0, 1] = 50.0  # winner at the last
    scores[1, 5:8, 2, 2] = 50.0  # a three-way tie: the first of them wins, its right neighbour ties
    accumulator = _stream(scores, refine)
    index, probability = accumulator.result()
    torch.testing.assert_close(probability, torch.softmax(scores, 1).amax(1))
    padded = torch.nn.functional.pad(scores, (0, 0, 0, 0, 1, 1), value=-math.inf)
    winner = index.unsqueeze(1)
    left, centre, right = (padded.gather(1, winner + k).squeeze(1) for k in (0, 1, 2))
    gap_left, gap_right = left - centre, right - centre
    if refine == "parabola":
        curvature = gap_left + gap_right
        expected = torch.where(torch.isfinite(curvature) & (curvature < 0),
                               0.5 * (gap_left - gap_right) / curvature, torch.zeros_like(curvature))
    else:
        expected = (gap_right.exp() - gap_left.exp()) / (1 + gap_left.exp() + gap_right.exp())
    offset = accumulator.offset()
    torch.testing.assert_close(offset, expected)
    assert offset.abs().max() <= 0.5
    assert index[1, 2, 2] == 5 and offset[1, 2, 2] == pytest.approx(0.5)  # halfway to the tied neighbour
    if refine == "parabola":
        assert offset[0, 0, 0] == 0 and offset[0, 0, 1] == 0  # no neighbour on one side: no refinement


def test_parabola_finds_the_vertex_of_sampled_parabolas():
    hypotheses = torch.arange(20.0)
    peaks = torch.tensor([3.0, 7.3, 11.5, 14.62, 16.9]).view(1, 5, 1)
    scores = -0.8 * (hypotheses.view(1, 1, -1) - peaks) ** 2  # (1, 5, D): five pixels
    accumulator = _stream(scores.permute(0, 2, 1).unsqueeze(-1), "parabola")
    index, _ = accumulator.result()
    refined = index.double() + accumulator.offset().double()
    torch.testing.assert_close(refined.view(-1), peaks.view(-1).double(), atol=1e-4, rtol=0)


def test_window_is_zero_for_symmetric_neighbours_and_none_tracks_nothing():
    scores = torch.tensor([0.0, 1.0, 5.0, 1.0, 0.0]).view(1, 5, 1, 1)
    assert _stream(scores, "window").offset().item() == pytest.approx(0.0, abs=1e-7)
    plain = _stream(scores, "none")
    assert plain.offset() is None and plain.previous is None
    with pytest.raises(ValueError, match="refine"):
        OnlineSoftmaxArgmax("cubic")


def test_depth_at_interpolates_in_the_sweeps_own_spacing():
    linear = torch.linspace(400.0, 800.0, 9, dtype=torch.float64).view(1, 9)  # 50 per step
    index = torch.tensor([[[0, 4, 4, 8]]])
    offset = torch.tensor([[[0.25, -0.5, 0.0, -0.2]]], dtype=torch.float64)
    torch.testing.assert_close(depth_at(linear, index, offset), torch.tensor([[[412.5, 575.0, 600.0, 790.0]]],
                                                                            dtype=torch.float64))
    assert torch.equal(depth_at(linear, index), linear[0][index])
    inverse = 1.0 / torch.linspace(1 / 400.0, 1 / 800.0, 9, dtype=torch.float64).view(1, 9)
    assert is_inverse_sweep(inverse) and not is_inverse_sweep(linear)
    refined = depth_at(inverse, index, offset)
    positions = torch.tensor([0.25, 3.5, 4.0, 7.8], dtype=torch.float64)
    expected_inverse = 1 / 400.0 + (1 / 800.0 - 1 / 400.0) / 8 * positions
    torch.testing.assert_close(refined.view(-1), 1.0 / expected_inverse)


def test_depth_at_with_per_pixel_hypotheses():
    base = torch.linspace(1.0, 2.0, 5).view(1, 5, 1, 1)
    per_pixel = base * torch.tensor([[1.0, 3.0]]).view(1, 1, 1, 2)  # (1, D, 1, 2)
    index = torch.tensor([[[1, 3]]])
    offset = torch.tensor([[[0.5, -0.5]]])
    torch.testing.assert_close(depth_at(per_pixel, index, offset), torch.tensor([[[1.375, 3 * 1.625]]]))


# Window probability ---------------------------------------------------------------------------------
@pytest.mark.parametrize("refine", ["parabola", "window"])
def test_window_probability_is_the_softmax_mass_of_the_winner_and_its_neighbours(refine):
    generator = torch.Generator().manual_seed(2)
    scores = 3.0 * torch.randn(2, 30, 5, 6, generator=generator)
    scores[0, 0, 0, 0] = 40.0  # winner at the first hypothesis: no left neighbour
    scores[0, -1, 0, 1] = 40.0  # at the last: no right neighbour
    accumulator = _stream(scores, refine)
    index, _ = accumulator.result()
    probabilities = torch.nn.functional.pad(torch.softmax(scores, 1), (0, 0, 0, 0, 1, 1))
    winner = index.unsqueeze(1)
    expected = sum(probabilities.gather(1, winner + k).squeeze(1) for k in (0, 1, 2))
    torch.testing.assert_close(accumulator.window_probability(), expected)
    assert _stream(scores, "none").window_probability() is None


def test_window_probability_does_not_halve_between_hypotheses():
    """A peak midway between two hypotheses halves the winner's probability, not the window's."""
    hypotheses = torch.arange(40.0)
    peaks = torch.tensor([20.0, 20.25, 20.5]).view(1, 3, 1)
    scores = -4.0 * (hypotheses.view(1, 1, -1) - peaks) ** 2
    accumulator = _stream(scores.permute(0, 2, 1).unsqueeze(-1), "parabola")
    _, winner = accumulator.result()
    window = accumulator.window_probability().view(-1)
    assert winner.view(-1)[2] < 0.55 * winner.view(-1)[0]
    assert window.min() > 0.99 * window.max()
