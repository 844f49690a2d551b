"""Gradient checkpointing over depth chunks gives the same log-probabilities and gradients as the
plain training forward."""

from __future__ import annotations

import pytest
import torch

from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.network import AARMVSNet
from aarmvs.training.memory import checkpointed_recurrence, chunked_log_probabilities


def _inputs(batch: int = 1, views: int = 2, height: int = 16, width: int = 20, depths: int = 7):
    generator = torch.Generator().manual_seed(0)
    images = torch.randn(batch, views, 3, height, width, generator=generator)
    projections = torch.eye(4).repeat(batch, views, 1, 1)
    projections[..., :3, :3] = torch.tensor([[20.0, 0, width / 2], [0, 20.0, height / 2], [0, 0, 1]])
    for view in range(1, views):  # sideways baselines: the sweep really moves the sources
        projections[:, view, 0, 3] = 20.0 * 30.0 * view
    depth_values = torch.linspace(300.0, 900.0, depths).repeat(batch, 1)
    return images, projections, depth_values


def _gradients(model: torch.nn.Module, log_probs: torch.Tensor) -> dict[str, torch.Tensor]:
    model.zero_grad(set_to_none=True)
    weights = torch.linspace(-1.0, 1.0, log_probs.shape[1])[None, :, None, None]
    (log_probs * weights).sum().backward()
    return {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}


@pytest.mark.slow
@pytest.mark.parametrize("chunk", [2, 3])
def test_chunked_sweep_matches_the_plain_training_forward(chunk: int) -> None:
    torch.manual_seed(0)
    model = AARMVSNet(NetworkConfig(intra_view_aa=False)).train()
    images, projections, depth_values = _inputs()
    plain = model.log_probabilities(images, projections, depth_values)
    plain_grads = _gradients(model, plain)
    chunked = chunked_log_probabilities(model, images, projections, depth_values, chunk)
    chunked_grads = _gradients(model, chunked)
    torch.testing.assert_close(chunked, plain, rtol=1e-5, atol=1e-5)
    assert plain_grads.keys() == chunked_grads.keys() and len(plain_grads) > 10
    for name in plain_grads:
        torch.testing.assert_close(chunked_grads[name], plain_grads[name], rtol=1e-4, atol=1e-6, msg=name)


def test_checkpointed_recurrence_equals_the_plain_recurrence_and_its_gradients() -> None:
    torch.manual_seed(0)
    weight = torch.nn.Parameter(torch.randn(3, 3))
    inputs = torch.randn(5, 4, 3)

    def step(start: int, stop: int, *state: torch.Tensor):
        h = state[0] if state else torch.zeros(4, 3)
        outputs = []
        for k in range(start, stop):
            h = torch.tanh(inputs[k] @ weight + h)
            outputs.append(h)
        return torch.stack(outputs, dim=1), h

    plain = checkpointed_recurrence(step, 5, 0, ())
    plain.sum().backward()
    plain_grad = weight.grad.clone()
    weight.grad = None
    checkpointed = checkpointed_recurrence(step, 5, 2, ())  # chunks of 2, 2, 1
    checkpointed.sum().backward()
    assert checkpointed.shape == (4, 5, 3)
    torch.testing.assert_close(checkpointed, plain)
    torch.testing.assert_close(weight.grad, plain_grad)
