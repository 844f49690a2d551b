"""The masked cross-entropy against a hand computation and in its edge cases."""

import math

import pytest
import torch

from aarmvs.model.loss import masked_cross_entropy, nearest_hypothesis


def approx(value):
    return pytest.approx(value, rel=1e-6)


def test_loss_matches_hand_computation():
    depth_values = torch.tensor([[1.0, 2.0, 4.0]])
    logits = torch.tensor([[[[0.0, 1.0]], [[2.0, 0.5]], [[1.0, 3.0]]]])  # (1, D=3, H=1, W=2)
    log_probs = torch.log_softmax(logits, dim=1)
    depth_gt = torch.tensor([[[2.9, 3.2]]])  # nearest: 2.0 (index 1) and 4.0 (index 2)
    mask = torch.tensor([[[True, True]]])
    loss = masked_cross_entropy(log_probs, depth_gt, mask, depth_values)

    def nll(column, target):
        values = [float(logits[0, d, 0, column]) for d in range(3)]
        return -(values[target] - math.log(sum(math.exp(v) for v in values)))

    assert loss.item() == approx((nll(0, 1) + nll(1, 2)) / 2)


def test_mask_and_out_of_range_pixels_are_ignored():
    depth_values = torch.tensor([[1.0, 2.0, 3.0]])
    log_probs = torch.log_softmax(torch.randn(1, 3, 1, 4), dim=1)
    depth_gt = torch.tensor([[[2.0, 0.5, 3.5, float("nan")]]])
    mask = torch.tensor([[[True, True, True, True]]])
    loss = masked_cross_entropy(log_probs, depth_gt, mask, depth_values)
    assert loss.item() == approx(-log_probs[0, 1, 0, 0].item())
    masked = masked_cross_entropy(log_probs, depth_gt, torch.zeros_like(mask), depth_values)
    assert masked.item() == 0.0


def test_no_valid_pixel_gives_zero_with_a_gradient_and_no_nan():
    logits = torch.randn(1, 3, 2, 2, requires_grad=True)
    log_probs = torch.log_softmax(logits, dim=1)
    log_probs = torch.where(torch.arange(3).view(1, 3, 1, 1) == 0, torch.tensor(float("-inf")), log_probs)
    loss = masked_cross_entropy(log_probs, torch.full((1, 2, 2), 1.0), torch.zeros(1, 2, 2, dtype=torch.bool),
                                torch.tensor([[1.0, 2.0, 3.0]]))
    loss.backward()
    assert loss.item() == 0.0
    assert torch.isfinite(logits.grad).all()


def test_nearest_hypothesis_is_nearest_in_depth_for_inverse_spacing():
    depth_values = 1.0 / torch.linspace(1.0, 0.1, 5).view(1, 5)  # 1, 1.29, 1.82, 3.08, 10
    depth_gt = torch.tensor([[[2.4, 2.5, 7.0]]])
    assert nearest_hypothesis(depth_gt, depth_values).tolist() == [[[2, 3, 4]]]


def test_per_pixel_hypotheses():
    depth_values = torch.tensor([1.0, 2.0, 3.0]).view(1, 3, 1, 1).expand(1, 3, 1, 2) + torch.tensor([0.0, 10.0]).view(1, 1, 1, 2)
    log_probs = torch.log_softmax(torch.randn(1, 3, 1, 2), dim=1)
    depth_gt = torch.tensor([[[3.0, 11.1]]])
    loss = masked_cross_entropy(log_probs, depth_gt, torch.ones(1, 1, 2, dtype=torch.bool), depth_values)
    assert loss.item() == approx(-(log_probs[0, 2, 0, 0] + log_probs[0, 0, 0, 1]).item() / 2)
