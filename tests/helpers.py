"""Small builders shared by tests."""

from torch import nn

from envs.four_rooms import PointMazeEnv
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
