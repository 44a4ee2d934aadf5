"""Small builders shared by tests."""

import torch
from torch import nn

from envs.point_maze import PointMazeEnv
from hac.agent import HACAgent
from hac.layer import HACLayer
from hac.loss import LossConfig


def make_agent(k: int, H: int, env: PointMazeEnv | None = None, **layer_kwargs) -> HACAgent:
    sp = (env or PointMazeEnv(num_envs=1, seed=0)).spaces
    layers = [HACLayer(i, sp.state, sp.goal if i == k - 1 else sp.subgoal, sp.action if i == 0 else sp.subgoal, H,
                       LossConfig(), buffer_size=10_000, **layer_kwargs) for i in range(k)]
    return HACAgent(layers, sp, H)


class StepToward(nn.Module):
    """Scripted actor: ``s + clamp(g - s, -reach, reach)`` (offset=True, a subgoal) or the clamped
    difference itself (a primitive action)."""

    def __init__(self, reach: float, offset: bool):
        super().__init__()
        self.reach, self.offset = reach, offset

    def forward(self, s, g):
        d = (g - s).clamp(-self.reach, self.reach)
        return s + d if self.offset else d


class ScriptedLayer(nn.Module):
    """A layer whose ``pi`` and ``Q`` are given functions (for planner unit tests)."""

    def __init__(self, index, goal_box, action_box, H, pi, q):
        super().__init__()
        self.index, self.goal_box, self.action_box, self.H = index, goal_box, action_box, H
        self._pi, self._q = pi, q
        self.buffer = None

    def pi(self, s, g):
        return self._pi(s, g)

    def Q(self, s, g, a, reduce="mean", cap=None):
        return self._q(s, g, a)


def plane_agent(k: int, H: int, env: PointMazeEnv, q0=None) -> HACAgent:
    """Scripted hierarchy on an open plane (walls ignored): layer i steps straight toward its goal
    by at most ``H**i`` (layer 0: 1) per coordinate; ``Q_i = -min(H, 1 + |a' - g| / H**i)`` with
    ``a'`` where the action lands, 0 on reaching. ``q0(s, g, a)`` overrides layer 0's critic."""
    sp = env.spaces
    layers = []
    for i in range(k):
        span = float(H**i)

        def pi(s, g, i=i, span=span):
            d = (g - s).clamp(-span, span)
            return d if i == 0 else s + d

        def q(s, g, a, i=i, span=span):
            land = s + a if i == 0 else a
            d = (land - g).norm(dim=-1)
            val = -torch.clamp(1 + d / span, max=float(H))
            return torch.where(((land - g).abs() < 0.5).all(-1), torch.zeros_like(val), val)

        if i == 0 and q0 is not None:
            q = q0
        gb = sp.goal if i == k - 1 else sp.subgoal
        ab = sp.action if i == 0 else sp.subgoal
        layers.append(ScriptedLayer(i, gb, ab, H, pi, q))
    return HACAgent(layers, sp, H)
