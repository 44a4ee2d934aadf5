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

    def __init__(self, layers: list[HACLayer], spaces, H: int, top_goal_space: str = "goal"):
        super().__init__()
        if len(layers) < 1:
            raise ValueError(f"layers must be >= 1, got {len(layers)}")
        if top_goal_space not in ("goal", "subgoal"):
            raise ValueError(f"top_goal_space must be 'goal' or 'subgoal', got {top_goal_space!r}")
        self.layers = nn.ModuleList(layers)
        self.spaces = spaces
        self.H = H
        self.top_goal_space = top_goal_space

    @property
    def k(self) -> int:
        return len(self.layers)

    @property
    def device(self) -> torch.device:
        """Where the layers' networks and replay buffers live (``device`` in the config)."""
        return self.layers[0].actor.a_c.device

    def goal_in_g(self, i: int) -> bool:
        """Whether layer i's goals are in G (the top layer's) rather than V."""
        return i == self.k - 1 and self.top_goal_space == "goal"

    def goal_threshold(self, i: int) -> torch.Tensor:
        """Threshold of layer i's goal test: G's for the top layer, V's below."""
        return self.spaces.goal_threshold if self.goal_in_g(i) else self.spaces.subgoal_threshold

    def achieved(self, i: int, s: torch.Tensor) -> torch.Tensor:
        """State ``s (..., dim S)`` projected into layer i's goal space."""
        return self.spaces.f_state_to_goal(s) if self.goal_in_g(i) else self.spaces.f_state_to_subgoal(s)

    def to_layer_goal(self, i: int, g: torch.Tensor) -> torch.Tensor:
        """A goal ``g (..., dim G)`` as layer i's goal (``f_{G->V}`` below the top)."""
        return g if self.goal_in_g(i) else self.spaces.f_goal_to_subgoal(g)

    def sub(self, m: int) -> HACAgent:
        """Layers 0..m as a hierarchy of their own (layer m at the top, its goals in V unless m is the top)."""
        if not 0 <= m < self.k:
            raise ValueError(f"layer index must be in [0, {self.k - 1}], got {m}")
        if m == self.k - 1:
            return self
        return HACAgent(list(self.layers[: m + 1]), self.spaces, self.H, top_goal_space="subgoal")

    def pi(self, i: int, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return self.layers[i].pi(s, g)

    def check_reduce(self, reduce: str | None) -> None:
        """A ValueError, before any network pass, when a layer's critic cannot give ``reduce`` (a planner's
        ``ensemble_reduce``: ``q<level>`` needs a distributional critic; ``HACLayer.reduce_level``). A layer
        without critics to reduce (the oracle's, a test's scripted one) takes any."""
        for layer in self.layers:
            if hasattr(layer, "reduce_level"):
                layer.reduce_level(reduce)

    def Q(self, i: int, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, reduce: str | None = "mean",
          cap: float | None = None) -> torch.Tensor:
        """Layer i's ``Q``; ``cap``: only distances ``-Q < cap`` need be exact (``HACLayer.Q``)."""
        return self.layers[i].Q(s, g, a, reduce) if cap is None else self.layers[i].Q(s, g, a, reduce, cap=cap)

    def pi_and_Q(self, parts, reduce: str | None = "mean") -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``(Q_i(s, g, pi_i(s, g)), pi_i(s, g))`` for each ``(i, s, g)`` of ``parts``: what one round of a
        planner's asks needs, several layers at once. Here one pass per layer in turn; an agent that answers
        several layers in one call (the oracle: one walk) overrides it."""
        out = []
        for i, s, g in parts:
            a = self.pi(i, s, g)
            out.append((self.Q(i, s, g, a, reduce), a))
        return out
