"""Learning-rate schedules, as a pure function of the epoch (so resuming needs no scheduler state).

- ``exponential`` (the paper): ``lr * gamma ** epoch``, gamma 0.9.
- ``cosine`` (the authors' code, ``CosineAnnealingLR(T_max=epochs, eta_min=lr_min)``):
  ``lr_min + (lr - lr_min) * (1 + cos(pi * epoch / epochs)) / 2``. The authors call ``step()`` once
  before their first epoch, so their epoch ``e`` runs at our epoch ``e + 1``'s rate; we start at ``lr``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class LearningRateSchedule:
    """The learning rate of each epoch."""

    kind: str = "exponential"
    lr: float = 1e-3
    gamma: float = 0.9
    lr_min: float = 2e-6
    epochs: int = 6

    def at(self, epoch: int) -> float:
        """The learning rate for (0-based) ``epoch``."""
        if self.kind == "exponential":
            return self.lr * self.gamma ** epoch
        if self.kind == "cosine":
            progress = min(epoch, self.epochs) / max(self.epochs, 1)
            return self.lr_min + (self.lr - self.lr_min) * (1.0 + math.cos(math.pi * progress)) / 2.0
        raise ValueError(f"unknown schedule {self.kind!r}")

    def apply(self, optimizer: torch.optim.Optimizer, epoch: int) -> float:
        """Sets every parameter group's learning rate for ``epoch``; returns it."""
        rate = self.at(epoch)
        for group in optimizer.param_groups:
            group["lr"] = rate
        return rate

    @classmethod
    def from_config(cls, config) -> "LearningRateSchedule":
        """The schedule of a ``TrainConfig``."""
        return cls(config.schedule, config.lr, config.lr_gamma, config.lr_min, config.epochs)
