"""Online (streaming) softmax over depth hypotheses with a running winner-take-all.

Scores arrive one hypothesis at a time. Keeping the running maximum ``m`` (which is also the winner's
score), the running sum ``s = sum_k exp(score_k - m)`` and the winner's index gives, after the last
hypothesis, the winner-take-all index and its softmax probability ``exp(score_win - m) / s = 1 / s``
without ever holding all ``D`` scores: O(H*W) memory for any ``D``.

**Sub-hypothesis refinement** (``refine``, not in the paper). The winner's depth is quantised to the
hypothesis spacing; the scores of its two neighbours ``w - 1`` and ``w + 1`` locate the peak between
hypotheses. The stream keeps, per pixel, the previous slice's score (which becomes the left neighbour
when a new winner arrives) and the score of the slice right after the current winner, so the state
stays O(H*W). The result is an offset in ``[-1/2, 1/2]`` hypotheses from the winner (0 at the first or
last hypothesis for ``parabola``, where a neighbour is missing):

- ``parabola``: the vertex of the parabola through the log-probabilities (scores) of ``w-1, w, w+1``
  in index space, ``(s[w-1] - s[w+1]) / (2 (s[w-1] - 2 s[w] + s[w+1]))``;
- ``window``: the expectation of the index over the softmax restricted to ``w-1, w, w+1``,
  ``(p[w+1] - p[w-1]) / (p[w-1] + p[w] + p[w+1])``;
- ``none``: 0, the authors' winner-take-all (no neighbour is tracked).

With a refinement the stream also gives the **window probability** ``p[w-1] + p[w] + p[w+1]``
(:meth:`OnlineSoftmaxArgmax.window_probability`): the probability mass around the refined depth. The
winner's own probability halves where the true depth falls midway between two hypotheses (two
neighbours share the mass), so on slanted surfaces it bands along iso-depth lines; the window's sum
does not (MVSNet sums four neighbours for the same reason).

:func:`depth_at` maps ``(hypotheses, index, offset)`` to depth, interpolating between neighbouring
hypotheses in depth or, for sweeps uniform in inverse depth, in inverse depth.
"""

from __future__ import annotations

from types import ModuleType
from typing import get_args

import torch

from aarmvs.model.network_config import Refinement

REFINEMENTS: tuple[str, ...] = get_args(Refinement)


class OnlineSoftmaxArgmax:
    """Accumulates ``(B,H,W)`` score slices; :meth:`result` gives ``(index long, probability)``.

    Ties keep the first hypothesis (as ``torch.argmax``). State is kept in at least float32. With
    ``refine`` other than ``"none"`` the winner's neighbours are tracked too and :meth:`offset` gives
    the sub-hypothesis offset. ``kernels`` (the fused engine's compiled CPU kernels, or None) updates
    float32 CPU state in one pass instead of a dozen tensor operations.
    """

    def __init__(self, refine: Refinement = "none", kernels: ModuleType | None = None) -> None:
        if refine not in REFINEMENTS:
            raise ValueError(f"refine must be one of {', '.join(REFINEMENTS)}, got {refine!r}")
        self.refine = refine
        self.kernels = kernels
        self.count = 0
        self.running_max: torch.Tensor | None = None
        self.running_sum: torch.Tensor | None = None
        self.index: torch.Tensor | None = None
        # Refinement state: the previous slice, the winner's neighbours, "the winner is the last slice".
        self.previous: torch.Tensor | None = None
        self.left: torch.Tensor | None = None
        self.right: torch.Tensor | None = None
        self.right_pending: torch.Tensor | None = None

    def update(self, score: torch.Tensor) -> None:
        """Adds the scores of the next hypothesis (index ``self.count``)."""
        score = score.detach().to(torch.promote_types(score.dtype, torch.float32))
        if self.running_max is None:
            self.running_max = score.clone()
            self.running_sum = torch.ones_like(score)
            self.index = torch.zeros(score.shape, dtype=torch.long, device=score.device)
            better = torch.ones(score.shape, dtype=torch.bool, device=score.device)
        elif self.kernels is not None and score.dtype == torch.float32 and score.device.type == "cpu":
            self._compiled_update(score.contiguous())
            return
        else:
            better = score > self.running_max
            new_max = torch.maximum(self.running_max, score)
            # One of the two exponents is exp(0) = 1; the other is exp(-|difference|) <= 1: no overflow.
            self.running_sum = self.running_sum * torch.exp(self.running_max - new_max) + torch.exp(score - new_max)
            self.running_max = new_max
            self.index = torch.where(better, self.count, self.index)
        if self.refine != "none":
            self._track_neighbours(score, better)
        self.count += 1

    def _compiled_update(self, score: torch.Tensor) -> None:
        """:meth:`update` after the first slice, in place, in one compiled pass over the pixels."""
        refine = self.refine != "none"
        state = (self.previous, self.left, self.right) if refine else (score[:0],) * 3
        pending = self.right_pending if refine else torch.zeros(0, dtype=torch.bool)
        self.kernels.softmax_argmax_update(score.view(-1).numpy(), self.count, self.running_max.view(-1).numpy(),
                                           self.running_sum.view(-1).numpy(), self.index.view(-1).numpy(),
                                           *(t.view(-1).numpy() for t in state), pending.view(-1).numpy())
        self.count += 1

    def _track_neighbours(self, score: torch.Tensor, better: torch.Tensor) -> None:
        """Records the left neighbour of a new winner and the right neighbour of the last one."""
        missing = torch.full_like(score, -torch.inf)
        if self.previous is None:
            self.left, self.right, self.right_pending = missing.clone(), missing.clone(), better
        else:
            self.right = torch.where(self.right_pending, score, self.right)
            self.left = torch.where(better, self.previous, self.left)
            self.right = torch.where(better, missing, self.right)
            self.right_pending = better
        self.previous = score.clone() if self.previous is None else score  # owned: updated in place

    def result(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(winner index (B,H,W) long, softmax probability of the winner (B,H,W))``."""
        if self.running_sum is None:
            raise ValueError("no scores were added")
        return self.index, self.running_sum.reciprocal()

    def window_probability(self) -> torch.Tensor | None:
        """The softmax probability summed over the winner and its two neighbours ``(B,H,W)``: the mass
        around the refined depth, which does not halve where the true depth falls between two
        hypotheses (None for ``refine="none"``, which tracks no neighbour)."""
        if self.running_sum is None:
            raise ValueError("no scores were added")
        if self.refine == "none":
            return None
        return window_probability(self.left, self.running_max, self.right, self.running_sum)

    def offset(self) -> torch.Tensor | None:
        """The sub-hypothesis offset ``(B,H,W)`` in ``[-1/2, 1/2]``; None for ``refine="none"``."""
        if self.running_max is None:
            raise ValueError("no scores were added")
        if self.refine == "none":
            return None
        return sub_hypothesis_offset(self.left, self.running_max, self.right, self.refine)


def window_probability(left: torch.Tensor, centre: torch.Tensor, right: torch.Tensor,
                       running_sum: torch.Tensor) -> torch.Tensor:
    """``p[w-1] + p[w] + p[w+1]`` from the scores of ``w-1, w, w+1`` (``-inf``: no neighbour) and the
    softmax's running sum taken relative to the winner's score."""
    return (1.0 + torch.exp(left - centre) + torch.exp(right - centre)) / running_sum


def sub_hypothesis_offset(left: torch.Tensor, centre: torch.Tensor, right: torch.Tensor,
                          refine: Refinement) -> torch.Tensor:
    """The peak's offset from the winner from the scores of ``w-1, w, w+1`` (``-inf``: no neighbour)."""
    left_gap, right_gap = left - centre, right - centre  # <= 0: the centre is the maximum
    if refine == "window":
        left_p, right_p = torch.exp(left_gap), torch.exp(right_gap)
        return (right_p - left_p) / (1.0 + left_p + right_p)
    if refine != "parabola":
        raise ValueError(f"refine must be parabola or window here, got {refine!r}")
    curvature = left_gap + right_gap  # s[w-1] - 2 s[w] + s[w+1] <= 0
    usable = torch.isfinite(curvature) & (curvature < 0)
    vertex = 0.5 * (left_gap - right_gap) / torch.where(usable, curvature, torch.ones_like(curvature))
    return torch.where(usable, vertex.clamp(-0.5, 0.5), torch.zeros_like(vertex))


def is_inverse_sweep(depth_values: torch.Tensor) -> bool:
    """True when the hypotheses ``(B,D[,H,W])`` are closer to uniform in inverse depth than in depth."""
    if depth_values.shape[1] < 3:
        return False
    values = depth_values.double()
    return _step_spread(values.reciprocal()) < _step_spread(values)


def _step_spread(values: torch.Tensor) -> float:
    """How far the steps along dim 1 are from constant (relative to their mean size)."""
    steps = values.diff(dim=1)
    mean = steps.mean(dim=1, keepdim=True)
    return float(((steps - mean).abs().amax() / mean.abs().amin().clamp_min(1e-300)))


def depth_at(depth_values: torch.Tensor, index: torch.Tensor, offset: torch.Tensor | None = None) -> torch.Tensor:
    """The depth at hypothesis ``index + offset`` ``(B,H,W)`` of ``depth_values (B,D)`` or ``(B,D,H,W)``.

    Without an offset (or where it is 0) this is exactly the hypothesis at ``index``. Otherwise the
    depth is interpolated linearly between the winner and the neighbour on the offset's side, in inverse
    depth when the sweep is uniform in inverse depth (:func:`is_inverse_sweep`), else in depth.
    """
    chosen = depth_at_index(depth_values, index)
    if offset is None:
        return chosen
    count = depth_values.shape[1]
    neighbour_index = torch.where(offset >= 0, index + 1, index - 1).clamp_(0, count - 1)
    neighbour = depth_at_index(depth_values, neighbour_index)
    step = offset.abs().to(chosen.dtype)
    if is_inverse_sweep(depth_values):
        inverse = torch.lerp(chosen.reciprocal(), neighbour.reciprocal(), step)
        refined = inverse.reciprocal()
    else:
        refined = torch.lerp(chosen, neighbour, step)
    return torch.where(offset == 0, chosen, refined)


def depth_at_index(depth_values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """The hypothesis depth at each pixel's index ``(B,H,W)``, for ``depth_values (B,D)`` or ``(B,D,H,W)``."""
    if depth_values.dim() == 2:
        return torch.gather(depth_values, 1, index.flatten(1)).view_as(index).to(depth_values.dtype)
    return torch.gather(depth_values, 1, index.unsqueeze(1)).squeeze(1)
