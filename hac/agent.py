"""The k-layer hierarchy (paper section IV-B): the interface planners and the policy use."""

from __future__ import annotations

import torch
from torch import nn

from hac.layer import HACLayer


class HACAgent(nn.Module):
    """``k`` HAC layers plus the env's space mappings.

    Layer 0 maps (s, v) to primitive actions; layer i > 0 proposes subgoals in V for layer i-1;
    the top layer's goals are in G. ``pi(i, s, g)`` and ``Q(i, s, g, a)`` are batched calls.
    """

    def __init__(self, layers: list[HACLayer], spaces, H: int):
        super().__init__()
        if len(layers) < 1:
            raise ValueError(f"layers must be >= 1, got {len(layers)}")
        self.layers = nn.ModuleList(layers)
        self.spaces = spaces
        self.H = H

    @property
    def k(self) -> int:
        return len(self.layers)

    def goal_threshold(self, i: int) -> torch.Tensor:
        """Threshold of layer i's goal test: G's for the top layer, V's below."""
        return self.spaces.goal_threshold if i == self.k - 1 else self.spaces.subgoal_threshold

    def achieved(self, i: int, s: torch.Tensor) -> torch.Tensor:
        """State ``s (..., dim S)`` projected into layer i's goal space."""
        return self.spaces.f_state_to_goal(s) if i == self.k - 1 else self.spaces.f_state_to_subgoal(s)

    def pi(self, i: int, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return self.layers[i].pi(s, g)

    def Q(self, i: int, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, reduce: str | None = "mean") -> torch.Tensor:
        return self.layers[i].Q(s, g, a, reduce)
