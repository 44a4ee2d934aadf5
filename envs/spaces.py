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


@dataclass(frozen=True)
class AntSpaces:
    """MuJoCo ant (HAC's ant tasks): S = qpos (15) + qvel (14); G = torso ``(x, y)``; V = torso
    ``(x, y, z, vx, vy)``; A = the 8 joint controls."""

    state: Box
    goal: Box
    subgoal: Box
    action: Box
    goal_threshold: torch.Tensor  # (2,)
    subgoal_threshold: torch.Tensor  # (5,)
    standing_qpos: torch.Tensor  # (15,) the ant at rest (its x, y ignored)
    step_reach: float  # how far (m) one primitive action can move the torso, at most

    NQ = 15  # qpos entries; qvel follows in the state

    def f_state_to_goal(self, s: torch.Tensor) -> torch.Tensor:
        """``(..., 29) -> (..., 2)``: torso x, y."""
        return s[..., :2]

    def f_goal_to_state(self, g: torch.Tensor) -> torch.Tensor:
        """``(..., 2) -> (..., 29)``: the ant standing at rest at ``g``."""
        q = self.standing_qpos.expand(*g.shape[:-1], self.NQ)
        q = torch.cat([g, q[..., 2:]], -1)
        return torch.cat([q, torch.zeros(*g.shape[:-1], self.state.dim - self.NQ, dtype=g.dtype, device=g.device)], -1)

    def f_state_to_subgoal(self, s: torch.Tensor) -> torch.Tensor:
        """``(..., 29) -> (..., 5)``: torso x, y, z and its x, y velocities."""
        return torch.cat([s[..., :3], s[..., self.NQ:self.NQ + 2]], -1)

    def f_subgoal_to_goal(self, v: torch.Tensor) -> torch.Tensor:
        """``(..., 5) -> (..., 2)``"""
        return v[..., :2]

    def f_goal_to_subgoal(self, g: torch.Tensor) -> torch.Tensor:
        """``(..., 2) -> (..., 5)``: standing height, at rest."""
        z = self.standing_qpos[2].expand(*g.shape[:-1], 1).to(g.dtype)
        return torch.cat([g, z, torch.zeros(*g.shape[:-1], 2, dtype=g.dtype, device=g.device)], -1)

    def f_subgoal_to_state(self, v: torch.Tensor) -> torch.Tensor:
        """``(..., 5) -> (..., 29)``: the standing pose at that height, moving at that velocity."""
        s = self.f_goal_to_state(v[..., :2])
        return torch.cat([s[..., :2], v[..., 2:3], s[..., 3:self.NQ], v[..., 3:5], s[..., self.NQ + 2:]], -1)

    def subgoal_reach(self, steps: int) -> torch.Tensor:
        """``(5,)``: how far ``steps`` actions can move x, y (the whole box for z and velocities)."""
        full = self.subgoal.high - self.subgoal.low
        xy = torch.full((2,), self.step_reach * steps, device=full.device)
        return torch.cat([torch.minimum(xy, full[:2]), full[2:]])

    def to(self, device) -> AntSpaces:
        return AntSpaces(self.state.to(device), self.goal.to(device), self.subgoal.to(device), self.action.to(device),
                         self.goal_threshold.to(device), self.subgoal_threshold.to(device),
                         self.standing_qpos.to(device), self.step_reach)
