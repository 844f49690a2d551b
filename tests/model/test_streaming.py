"""Online softmax and running winner-take-all against the full softmax."""

import pytest
import torch

from aarmvs.model.streaming import OnlineSoftmaxArgmax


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
