"""The reference engine: the sweep computed module by module (training, float64, ``engine="reference"``).

Per hypothesis all ``N-1`` source feature maps are warped in one ``grid_sample``, their costs
reweighted in one batched call (:func:`~aarmvs.model.aggregation.aggregate_costs`) and the recurrent
stack advanced once. Autograd flows through it; training's gradient checkpointing
(:mod:`aarmvs.training.memory`) drives :meth:`ReferenceSweep.step` with explicit states.
"""

from __future__ import annotations

import torch
import torch.nn as nn

from aarmvs.geometry.warp import SweepGeometry, plane_sweep_geometry, warp_with_geometry
from aarmvs.model.aggregation import aggregate_costs, matching_costs
from aarmvs.model.regularization import CellState


class PlaneSweep:
    """Everything a hypothesis needs: reference features, stacked sources and their geometry.

    Built once per reference view from features ``(B,V,C,H,W)`` and projections ``(B,V,4,4)``.
    """

    def __init__(self, features: torch.Tensor, projections: torch.Tensor) -> None:
        batch, views, channels, height, width = features.shape
        self.batch, self.sources = batch, views - 1
        # Sampling in at least float32 (also under bf16 autocast), float64 for a double model; the
        # sources are converted once here rather than at every hypothesis.
        dtype = torch.promote_types(features.dtype, torch.float32)
        self.reference = features[:, 0]
        self.source_features = features[:, 1:].reshape(batch * self.sources, channels, height, width).to(dtype)
        ref_proj = projections[:, :1].expand(batch, self.sources, 4, 4).reshape(-1, 4, 4)
        src_proj = projections[:, 1:].reshape(-1, 4, 4)
        self.geometry: SweepGeometry = plane_sweep_geometry(src_proj, ref_proj, height, width, dtype=dtype)

    def costs(self, depth: torch.Tensor) -> torch.Tensor:
        """Per-view costs ``(B, N-1, C, H, W)`` at reference depth ``(B,)`` or ``(B,H,W)``."""
        depth = depth.repeat_interleave(self.sources, dim=0)
        warped = warp_with_geometry(self.source_features, self.geometry, depth)
        return matching_costs(self.reference, warped.view(self.batch, self.sources, *warped.shape[1:]))


class ReferenceSweep:
    """The reference engine over one batch of reference views; :meth:`score` runs the next hypothesis.

    ``omega`` is the reweighting net (None: the costs are averaged), ``regularization`` the recurrent stack.
    """

    #: Tensor operations only (the fused engine's compiled CPU kernels do not apply).
    kernels = None

    def __init__(self, omega: nn.Module | None, regularization: nn.Module, features: torch.Tensor,
                 projections: torch.Tensor) -> None:
        self.omega, self.regularization = omega, regularization
        self.plane_sweep = PlaneSweep(features, projections)
        self.states: list[CellState] | None = None

    def step(self, depth: torch.Tensor, states: list[CellState] | None) -> tuple[torch.Tensor, list[CellState]]:
        """One hypothesis at depth ``(B,)`` or ``(B,H,W)``: ``(score (B,H,W), new states)``; ``None`` = zero states."""
        cost = aggregate_costs(self.plane_sweep.costs(depth), self.omega)
        return self.regularization(cost, states)

    def score(self, depth: torch.Tensor) -> torch.Tensor:
        """Score ``(B, H, W)`` of the next hypothesis (the states are carried from the previous one)."""
        score, self.states = self.step(depth, self.states)
        return score
