"""An exact oracle HAC agent for the point maze: Q and policies from the geodesic distance.

Every planner can be tested with it and no training at all, so a planner bug never hides behind a
training problem. It has the trained agent's interface (``HACAgent``: ``pi(i, s, g)``,
``Q(i, s, g, a)``, the space mappings, per-layer replay buffers) and the values a perfectly
trained layer would have:

- layer i's action moves the point along the shortest path: layer 0 by one step of length
  ``step`` (the env's action bound); a subgoal of layer i > 0 lies ``reach_fraction * H^i`` steps
  along the path (what layer i-1 reaches in its window of H^i primitive steps);
- ``Q_i(s, g, a)`` is minus the number of layer-i actions to the goal after ``a`` (0 when ``a``
  reaches the goal, capped at H): ``-min(H, 1 + d(s', g) / (step * H^i))`` with ``s'`` where ``a``
  leads (layer 0: the env's own collision-free motion; layer i > 0: the subgoal, or ``-H`` when
  it is beyond what layer i-1 reaches, as a subgoal-testing penalty teaches a trained layer).

Paths keep ``corner_margin`` away from wall corners so that following them never grazes a wall.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from envs.geodesic import GeodesicDistance
from envs.grid_maze import move, sample_free
from envs.spaces import reached
from hac import keys
from hac.agent import HACAgent


class OracleLayer(nn.Module):
    """Layer ``i`` of the oracle (see the module docstring)."""

    def __init__(self, index: int, k: int, H: int, spaces, walls: torch.Tensor, paths: GeodesicDistance,
                 step: float, reach_fraction: float, n_substeps: int):
        super().__init__()
        self.index, self.H = index, H
        self.goal_box = spaces.goal if index == k - 1 else spaces.subgoal
        self.action_box = spaces.action if index == 0 else spaces.subgoal
        self.threshold = spaces.goal_threshold if index == k - 1 else spaces.subgoal_threshold
        self.walls, self.paths, self.step, self.n_substeps = walls, paths, step, n_substeps
        self.span = step * H**index  # path length one action of this layer covers
        self.reach = reach_fraction * self.span
        self.buffer: TensorDictReplayBuffer | None = None

    def _dist(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        shape = p.shape[:-1]
        d = self.paths(p.reshape(-1, 2).cpu(), q.reshape(-1, 2).cpu())
        return d.to(p.device).reshape(shape)

    def _flat(self, *xs: torch.Tensor):
        shape = torch.broadcast_shapes(*(x.shape[:-1] for x in xs))
        return shape, [x.expand(*shape, x.shape[-1]).reshape(-1, x.shape[-1]) for x in xs]

    def pi(self, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        shape, (s2, g2) = self._flat(s[..., :2], g[..., :2])
        sc, gc = s2.cpu(), g2.cpu()
        if self.index == 0:
            w = self.paths.next_waypoint(sc, gc)
            d = w - sc
            n = d.norm(dim=-1, keepdim=True)
            a = d * torch.clamp(self.step / n.clamp(min=1e-12), max=1.0)
            a = a.clamp(-1.0, 1.0)
        else:
            a = self.paths.walk(sc, gc, self.reach)
        return a.to(s.device).reshape(*shape, 2)

    def Q(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, reduce: str | None = "mean") -> torch.Tensor:
        shape, (s2, g2, a2) = self._flat(s[..., :2], g[..., :2], a)
        if self.index == 0:
            landing = move(self.walls, s2.cpu(), a2.cpu().clamp(-1.0, 1.0), self.n_substeps).to(s.device)
            d = self._dist(landing, g2)
            feasible = torch.ones(len(s2), dtype=torch.bool, device=s.device)
        else:
            landing = a2
            to_v, d = self._dist(torch.cat([s2, a2]), torch.cat([a2, g2])).split(len(s2))
            feasible = to_v <= self.reach * (1 + 1e-3) + 1e-3
        q = -torch.clamp(1.0 + d / self.span, max=float(self.H))
        q = torch.where(reached(landing, g2, self.threshold), torch.zeros_like(q), q)
        q = torch.where(feasible & torch.isfinite(d), q, torch.full_like(q, -float(self.H)))
        q = q.reshape(shape)
        return q.unsqueeze(0) if reduce is None else q


class OracleAgent(HACAgent):
    """``k`` oracle layers over a point maze env (a ``PointMazeEnv``: its walls, spaces and motion).

    ``buffer_states`` fills each layer's replay buffer with that many states drawn uniformly over
    free space (what a well-explored buffer holds), for planners that build on the buffer.
    """

    def __init__(self, env, k: int, H: int, corner_margin: float = 0.15, reach_fraction: float = 0.8,
                 buffer_states: int = 2000, seed: int = 0):
        if k < 1:
            raise ValueError(f"layers must be >= 1, got {k}")
        if H < 1:
            raise ValueError(f"H must be >= 1, got {H}")
        walls = env.walls.cpu()
        paths = GeodesicDistance(walls, corner_margin=corner_margin)
        step = float(env.spaces.action.high.min())
        layers = [OracleLayer(i, k, H, env.spaces, walls, paths, step, reach_fraction, env.n_substeps) for i in range(k)]
        super().__init__(layers, env.spaces, H)
        self.paths = paths
        if buffer_states > 0:
            states = sample_free(walls, buffer_states, torch.Generator().manual_seed(seed)).to(env.device)
            for layer in layers:
                layer.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(buffer_states, device=env.device),
                                                      batch_size=min(256, buffer_states))
                layer.buffer.extend(TensorDict({keys.T_STATE: states}, batch_size=[buffer_states]))
