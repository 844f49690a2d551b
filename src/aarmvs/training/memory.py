"""Gradient checkpointing over chunks of depth hypotheses for the recurrent regulariser.

Backpropagating through the ConvLSTM sweep keeps the activations of all ``D`` slices. Checkpointing
the sweep in chunks of ``k`` hypotheses keeps only the recurrent state at chunk boundaries plus one
chunk's activations during the backward pass (recomputed), trading ~one extra forward for memory
roughly ``D / k`` times smaller in the regulariser.

:func:`checkpointed_recurrence` is generic: it runs ``step(start, stop, *state) -> (output, *state)``
over ``[0, num_steps)`` in chunks. The network has only GroupNorms (no running statistics), so the
recomputation changes no module state.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch.utils.checkpoint import checkpoint

from aarmvs.model.engines.reference import ReferenceSweep
from aarmvs.model.network import AARMVSNet, check_inputs

ChunkStep = Callable[..., Sequence[torch.Tensor]]


def checkpointed_recurrence(step: ChunkStep, num_steps: int, chunk: int, state: Sequence[torch.Tensor]) -> torch.Tensor:
    """Runs ``step`` over ``[0, num_steps)`` in chunks of ``chunk``, each under gradient checkpointing.

    ``step(start, stop, *state)`` returns ``(output, *new_state)``, where ``output`` has the chunk on
    dim 1 (e.g. ``(B, stop - start, H, W)`` logits); the outputs are concatenated on dim 1.
    With ``chunk <= 0`` or
    ``chunk >= num_steps`` it runs plainly (no checkpointing).
    """
    if chunk <= 0 or chunk >= num_steps or not torch.is_grad_enabled():
        output, *_ = step(0, num_steps, *state)
        return output

    outputs = []
    state = tuple(state)
    for start in range(0, num_steps, chunk):
        stop = min(start + chunk, num_steps)

        def run_chunk(*carried, _start=start, _stop=stop):
            return tuple(step(_start, _stop, *carried))

        output, *state = checkpoint(run_chunk, *state, use_reentrant=False)
        outputs.append(output)
    return torch.cat(outputs, dim=1)


def chunked_log_probabilities(network: AARMVSNet, images: torch.Tensor, projections: torch.Tensor,
                              depth_values: torch.Tensor, chunk: int) -> torch.Tensor:
    """``(B, D, H, W)`` log-probabilities equal to ``network.log_probabilities``, with the recurrent
    sweep checkpointed in chunks of ``chunk`` hypotheses (the features are computed once, normally).

    The reference engine's :meth:`~aarmvs.model.engines.reference.ReferenceSweep.step` runs each
    hypothesis; the five ConvLSTM states ``(h, c)`` are carried between chunks as ten tensors.
    """
    check_inputs(images, projections, depth_values)
    sweep = ReferenceSweep(network.omega, network.cost_regularization, network.extract_features(images), projections)

    def step(start: int, stop: int, *flat_states: torch.Tensor):
        states = None if not flat_states else [tuple(flat_states[i:i + 2]) for i in range(0, len(flat_states), 2)]
        scores = []
        for d in range(start, stop):
            score, states = sweep.step(depth_values[:, d], states)
            scores.append(score)
        return (torch.stack(scores, dim=1), *[tensor for state in states for tensor in state])

    scores = checkpointed_recurrence(step, depth_values.shape[1], chunk, ())
    return torch.log_softmax(scores.float(), dim=1)
