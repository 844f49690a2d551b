"""Gradient checkpointing over chunks of depth hypotheses for the recurrent regulariser.

Backpropagating through the ConvLSTM sweep keeps the activations of all ``D`` slices. Checkpointing
the sweep in chunks of ``k`` hypotheses keeps only the recurrent state at chunk boundaries plus one
chunk's activations during the backward pass (recomputed), trading ~one extra forward for memory
roughly ``D / k`` times smaller in the regulariser.

:func:`checkpointed_recurrence` is generic: it runs ``step(start, stop, *state) -> (output, *state)``
over ``[0, num_steps)`` in chunks. Batch-norm running statistics are frozen during the recomputation
so that a checkpointed step updates them exactly once, like an ordinary one.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator, Sequence

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

ChunkStep = Callable[..., Sequence[torch.Tensor]]


@contextlib.contextmanager
def frozen_batch_norm_statistics(modules: Sequence[nn.Module]) -> Iterator[None]:
    """Within the block, batch-norm layers normalise as usual but do not update running statistics."""
    norms = [m for module in modules for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = [(m.momentum, None if m.num_batches_tracked is None else m.num_batches_tracked.clone()) for m in norms]
    for norm in norms:
        norm.momentum = 0.0  # running = (1 - 0) * running + 0 * batch: unchanged
    try:
        yield
    finally:
        for norm, (momentum, tracked) in zip(norms, saved):
            norm.momentum = momentum
            if tracked is not None:
                norm.num_batches_tracked.copy_(tracked)


def checkpointed_recurrence(step: ChunkStep, num_steps: int, chunk: int, state: Sequence[torch.Tensor],
                            modules: Sequence[nn.Module] = ()) -> torch.Tensor:
    """Runs ``step`` over ``[0, num_steps)`` in chunks of ``chunk``, each under gradient checkpointing.

    ``step(start, stop, *state)`` returns ``(output, *new_state)``, where ``output`` has the chunk on
    dim 1 (e.g. ``(B, stop - start, H, W)`` logits); the outputs are concatenated on dim 1.
    ``modules`` are searched for batch norms to freeze during recomputation. With ``chunk <= 0`` or
    ``chunk >= num_steps`` it runs plainly (no checkpointing).
    """
    if chunk <= 0 or chunk >= num_steps or not torch.is_grad_enabled():
        output, *_ = step(0, num_steps, *state)
        return output

    def contexts():
        return contextlib.nullcontext(), frozen_batch_norm_statistics(modules)

    outputs = []
    state = tuple(state)
    for start in range(0, num_steps, chunk):
        stop = min(start + chunk, num_steps)

        def run_chunk(*carried, _start=start, _stop=stop):
            return tuple(step(_start, _stop, *carried))

        output, *state = checkpoint(run_chunk, *state, use_reentrant=False, context_fn=contexts)
        outputs.append(output)
    return torch.cat(outputs, dim=1)


def chunked_log_probabilities(network: nn.Module, images: torch.Tensor, projections: torch.Tensor,
                              depth_values: torch.Tensor, chunk: int) -> torch.Tensor:
    """``(B, D, H, W)`` log-probabilities equal to ``network.log_probabilities``, with the recurrent
    sweep checkpointed in chunks of ``chunk`` hypotheses (the features are computed once, normally).

    Uses the network's pieces: ``extract_features``, its plane-sweep helper (``_Sweep``:
    ``costs(depth)``), ``omega`` and ``cost_regularization(cost, states) -> (score, states)``; the five
    ConvLSTM states ``(h, c)`` are carried between chunks as ten tensors.
    """
    from aarmvs.model import network as network_module
    from aarmvs.model.aggregation import aggregate_costs

    network_module._check_inputs(images, projections, depth_values)
    features = network.extract_features(images)
    sweep = network_module._Sweep(features, projections)

    def step(start: int, stop: int, *flat_states: torch.Tensor):
        states = None if not flat_states else [tuple(flat_states[i:i + 2]) for i in range(0, len(flat_states), 2)]
        scores = []
        for d in range(start, stop):
            cost = aggregate_costs(sweep.costs(depth_values[:, d]), network.omega)
            score, states = network.cost_regularization(cost, states)
            scores.append(score)
        return (torch.stack(scores, dim=1), *[tensor for state in states for tensor in state])

    scores = checkpointed_recurrence(step, depth_values.shape[1], chunk, (), modules=(network,))
    return torch.log_softmax(scores.float(), dim=1)
