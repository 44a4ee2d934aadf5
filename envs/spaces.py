"""The space mappings the paper names (section V-A), one object per environment.

S: states (observations), G: goals, V: subgoals, A: primitive actions. Every mapping is a pure
function on tensors with a leading batch shape ``(...)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Box:
    """Axis-aligned bounds of a space, ``low``/``high`` of shape ``(dim,)``."""

    low: torch.Tensor
    high: torch.Tensor

    @property
    def dim(self) -> int:
        return int(self.low.shape[-1])

    @property
    def center(self) -> torch.Tensor:
        return (self.high + self.low) / 2

    @property
    def half_range(self) -> torch.Tensor:
        return (self.high - self.low) / 2

    def to(self, device) -> Box:
        return Box(self.low.to(device), self.high.to(device))


def reached(achieved: torch.Tensor, target: torch.Tensor, threshold: torch.Tensor) -> torch.Tensor:
    """HAC's goal test: ``|achieved - target| < threshold`` on every dimension. ``(..., d) -> (...)``."""
    return ((achieved - target).abs() < threshold).all(-1)


@dataclass(frozen=True)
class PointMazeSpaces:
    """Point maze: state = goal = subgoal = position ``(row, col)``; actions are velocities."""

    state: Box
    goal: Box
    subgoal: Box
    action: Box
    goal_threshold: torch.Tensor  # (dim G,)
    subgoal_threshold: torch.Tensor  # (dim V,)

    def f_state_to_goal(self, s: torch.Tensor) -> torch.Tensor:
        """``(..., dim S) -> (..., dim G)``"""
        return s[..., :2]

    def f_goal_to_state(self, g: torch.Tensor) -> torch.Tensor:
        """``(..., dim G) -> (..., dim S)``: the position is the whole state."""
        return g

    def f_state_to_subgoal(self, s: torch.Tensor) -> torch.Tensor:
        """``(..., dim S) -> (..., dim V)``"""
        return s[..., :2]

    def f_subgoal_to_goal(self, v: torch.Tensor) -> torch.Tensor:
        """``(..., dim V) -> (..., dim G)``"""
        return v

    def f_goal_to_subgoal(self, g: torch.Tensor) -> torch.Tensor:
        """``(..., dim G) -> (..., dim V)``"""
        return g

    def f_subgoal_to_state(self, v: torch.Tensor) -> torch.Tensor:
        """``(..., dim V) -> (..., dim S)``"""
        return v

    def subgoal_reach(self, steps: int) -> torch.Tensor:
        """``(dim V,)``: how far, per subgoal dimension, ``steps`` primitive actions can move the state."""
        return self.action.high * steps

    def to(self, device) -> PointMazeSpaces:
        return PointMazeSpaces(
            self.state.to(device), self.goal.to(device), self.subgoal.to(device), self.action.to(device),
            self.goal_threshold.to(device), self.subgoal_threshold.to(device),
        )
