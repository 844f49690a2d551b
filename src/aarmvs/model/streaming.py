"""Online (streaming) softmax over depth hypotheses with a running winner-take-all.

Scores arrive one hypothesis at a time. Keeping the running maximum ``m`` (which is also the winner's
score), the running sum ``s = sum_k exp(score_k - m)`` and the winner's index gives, after the last
hypothesis, the winner-take-all index and its softmax probability ``exp(score_win - m) / s = 1 / s``
without ever holding all ``D`` scores: O(H*W) memory for any ``D``.
"""

from __future__ import annotations

import torch


class OnlineSoftmaxArgmax:
    """Accumulates ``(B,H,W)`` score slices; :meth:`result` gives ``(index long, probability)``.

    Ties keep the first hypothesis (as ``torch.argmax``). State is kept in at least float32.
    """

    def __init__(self) -> None:
        self.count = 0
        self.running_max: torch.Tensor | None = None
        self.running_sum: torch.Tensor | None = None
        self.index: torch.Tensor | None = None

    def update(self, score: torch.Tensor) -> None:
        """Adds the scores of the next hypothesis (index ``self.count``)."""
        score = score.detach().to(torch.promote_types(score.dtype, torch.float32))
        if self.running_max is None:
            self.running_max = score.clone()
            self.running_sum = torch.ones_like(score)
            self.index = torch.zeros(score.shape, dtype=torch.long, device=score.device)
        else:
            better = score > self.running_max
            new_max = torch.maximum(self.running_max, score)
            # One of the two exponents is exp(0) = 1; the other is exp(-|difference|) <= 1: no overflow.
            self.running_sum = self.running_sum * torch.exp(self.running_max - new_max) + torch.exp(score - new_max)
            self.running_max = new_max
            self.index = torch.where(better, self.count, self.index)
        self.count += 1

    def result(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(winner index (B,H,W) long, softmax probability of the winner (B,H,W))``."""
        if self.running_sum is None:
            raise ValueError("no scores were added")
        return self.index, self.running_sum.reciprocal()


def depth_at_index(depth_values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """The hypothesis depth at each pixel's index ``(B,H,W)``, for ``depth_values (B,D)`` or ``(B,D,H,W)``."""
    if depth_values.dim() == 2:
        return torch.gather(depth_values, 1, index.flatten(1)).view_as(index).to(depth_values.dtype)
    return torch.gather(depth_values, 1, index.unsqueeze(1)).squeeze(1)
