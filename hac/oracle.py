"""An exact oracle HAC agent for a grid maze: Q and policies from the geodesic distance.

Every planner can be tested with it and no training at all, so a planner bug never hides behind a
training problem. It has the trained agent's interface (``HACAgent``: ``pi(i, s, g)``,
``Q(i, s, g, a)``, the space mappings, per-layer replay buffers) and the values a perfectly
trained layer would have:

- layer i's action moves the agent along the shortest path: layer 0 by one step of length
  ``step``; a subgoal of layer i > 0 lies ``reach_fraction * H^i`` steps along the path (what
  layer i-1 reaches in its window of H^i primitive steps);
- ``Q_i(s, g, a)`` is minus the number of layer-i actions to the goal after ``a`` (0 when ``a``
  reaches the goal, capped at H): ``-min(H, 1 + d(s', g) / (step * H^i))`` with ``s'`` where ``a``
  leads (layer 0: the env's own motion; layer i > 0: the subgoal, or ``-H`` when it is beyond what
  layer i-1 reaches, as a subgoal-testing penalty teaches a trained layer).

Any env with a wall grid, the cell maps ``to_cells`` / ``from_cells`` (G <-> cells) and space
mappings whose first two coordinates of S, G and V are the position works, in G's units (cells for
the point maze, metres for the ant). Layer 0's motion is the point maze's own (``move``, so the
executor really reaches the goals); on an env whose motion it cannot script (the ant's joints) layer
0 is ideal: ``pi_0`` returns zero controls and ``Q_0`` scores the best step along the path, a scripted
critic for planning tests, not an agent to execute.

Paths keep ``corner_margin`` (in cells) away from wall corners so that following them never grazes a wall.
``Q(s, g, pi(s, g))``, what the planners ask, reuses what ``pi``'s walk computed for ``g`` (the same
values, about half the geodesic work).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from envs import keys
from envs.geodesic import GeodesicDistance, WalkGoals
from envs.grid_maze import move
from envs.spaces import reached
from hac.agent import HACAgent


class OracleLayer(nn.Module):
    """Layer ``i`` of the oracle (see the module docstring). ``motion(positions, actions)``: the
    env's layer-0 motion in G (None: ideal steps along the path); ``geo``: a ``_GeoInG``."""

    def __init__(self, index: int, k: int, H: int, spaces, geo: _GeoInG, step: float, reach_fraction: float, motion=None):
        super().__init__()
        self.index, self.H, self.spaces = index, H, spaces
        self.goal_box = spaces.goal if index == k - 1 else spaces.subgoal
        self.action_box = spaces.action if index == 0 else spaces.subgoal
        self.threshold = (spaces.goal_threshold if index == k - 1 else spaces.subgoal_threshold)[:2]
        self.geo, self.step, self.motion = geo, step, motion
        self.span = step * H**index  # path length one action of this layer covers
        self.reach = reach_fraction * self.span
        self.buffer: TensorDictReplayBuffer | None = None

    def _flat(self, *xs: torch.Tensor):
        lead = [x.shape[:-1] for x in xs]
        if all(sh == lead[0] for sh in lead) and len(lead[0]) == 1:  # the planners' case: (N, d) each, nothing to broadcast
            return lead[0], list(xs)
        shape = torch.broadcast_shapes(*lead)
        return shape, [x.expand(*shape, x.shape[-1]).reshape(-1, x.shape[-1]) for x in xs]

    def pi(self, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        shape, (s2, g2) = self._flat(s[..., :2], g[..., :2])
        sc, gc = s2.cpu(), g2.cpu()
        if self.index == 0 and self.motion is None:  # no gait to script: zero controls (Q_0 scores the ideal step)
            return torch.zeros(*shape, self.action_box.dim, device=s.device)
        w, goals = self.geo.walk(sc, gc, self.walk_length, info=True)
        a = self._action(w, sc)
        out = a.to(s.device).reshape(*shape, a.shape[-1])
        # inference tensors keep no version counter to check: nothing to remember under torch.inference_mode
        plain = not (s.is_inference() or g.is_inference() or out.is_inference())
        self._memo = _Memo(s, g, out, (s._version, g._version, out._version), goals) if plain else None
        return out

    @property
    def walk_length(self) -> float:
        """How far along the path (G's units) this layer's policy walks: one step at layer 0, ``reach`` above."""
        return self.step if self.index == 0 else self.reach

    def _action(self, w: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
        """The action that leads from positions ``s2`` toward ``w``, the walk's end ``walk_length`` along the path:
        layer 0 one full step (around a corner rather than stopping at it), above a subgoal in V at ``w``."""
        if self.index == 0:
            return (w - s2).clamp(-1.0, 1.0)
        return self.spaces.f_goal_to_subgoal(w)  # (the identity on the point maze)

    def _score(self, d: torch.Tensor, landing: torch.Tensor, g2: torch.Tensor, feasible: torch.Tensor) -> torch.Tensor:
        """Q from the path length ``d`` left after the action (landing at ``landing``), flat ``(N,)``."""
        return _path_score(d, landing, g2, feasible, self.span, self.threshold, self.H)

    def _recall(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor) -> _Memo | None:
        """What ``pi(s, g)`` computed, if ``a`` is the very action it returned for these very ``s, g``
        (unchanged since, as far as the version counters see: a write through ``.data`` or ``.numpy()`` is
        not seen): ``Q(s, g, pi(s, g))``, the planners' distance, then needs no second walk."""
        m = getattr(self, "_memo", None)
        if m is None or m.s is not s or m.g is not g or m.a is not a or m.versions != (s._version, g._version, a._version):
            return None
        return m

    def Q(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, reduce: str | None = "mean",
          cap: float | None = None) -> torch.Tensor:
        """(``cap`` changes nothing: the oracle is one exact critic.)"""
        memo = self._recall(s, g, a)
        shape, (s2, g2, a2) = self._flat(s[..., :2], g[..., :2], a)
        if memo is not None and self.index > 0:
            # its own subgoal: walked at most `reach` along a path (feasible where one joins s and g); from there
            # to g with g's corner distances reused
            landing = a2[:, :2]
            d = self.geo.distance_to(landing, memo.goals).to(s.device)
            feasible = torch.from_numpy(memo.goals.joined).to(s.device)
        elif self.index == 0:
            if self.motion is None:
                landing, goals = self.geo.walk(s2.cpu(), g2.cpu(), self.walk_length, info=True)
                landing, d = landing.to(s.device), self.geo.distance_to(landing, goals).to(s.device)
            else:
                landing = self.motion(s2.cpu(), a2.cpu()).to(s.device)
                d = self.geo.distance_to(landing, memo.goals).to(s.device) if memo is not None else self.geo(landing, g2)
            feasible = torch.ones(len(s2), dtype=torch.bool, device=s.device)
        else:
            landing = a2[:, :2]
            to_v, d = self.geo(torch.cat([s2, landing]), torch.cat([landing, g2])).split(len(s2))
            feasible = to_v <= self.reach * (1 + 1e-3) + 1e-3
        q = self._score(d, landing, g2, feasible).reshape(shape)
        return q.unsqueeze(0) if reduce is None else q


class _Memo(NamedTuple):
    """An oracle layer's last ``pi`` call: its inputs and action (with their version counters) and the
    walk's goals, with their corner distances (``_GeoInG.distance_to``)."""

    s: torch.Tensor
    g: torch.Tensor
    a: torch.Tensor
    versions: tuple[int, int, int]
    goals: WalkGoals


class _GeoInG:
    """The maze's geodesic paths (``GeodesicDistance`` on cells) read in G's units: distances,
    next waypoints and walks of ``(N, 2)`` positions in G."""

    def __init__(self, paths: GeodesicDistance, to_cells, from_cells):
        self.paths, self.to_cells, self.from_cells = paths, to_cells, from_cells
        o = torch.zeros(2)
        self.scale = float((from_cells(o + torch.tensor([0.0, 1.0])) - from_cells(o)).norm())  # G units per cell

    def __call__(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        d = self.paths(self.to_cells(p.cpu().float()), self.to_cells(q.cpu().float())) * self.scale
        return d.to(p.device)

    def next_waypoint(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        return self.from_cells(self.paths.next_waypoint(self.to_cells(p), self.to_cells(q)))

    def walk(self, p: torch.Tensor, q: torch.Tensor, length: float, info: bool = False):
        """``GeodesicDistance.walk`` in G; ``info=True``: also the goals handle for ``distance_to``."""
        out = self.paths.walk(self.to_cells(p), self.to_cells(q), length / self.scale, info)
        return (self.from_cells(out[0]), out[1]) if info else self.from_cells(out)

    def distance_to(self, p: torch.Tensor, goals: WalkGoals) -> torch.Tensor:
        """``d(p, q)`` in G units to the goals of an earlier ``walk(..., info=True)``, float32 as ``__call__``
        rounds it (to float32 first, then scaled)."""
        return self.paths.distance_to(self.to_cells(p.cpu().float()), goals).float() * self.scale


class OracleAgent(HACAgent):
    """``k`` oracle layers over a grid-maze env (its walls, cell maps, spaces and, for the point
    maze, motion; see the module docstring).

    ``buffer_states`` fills each layer's replay buffer with that many states (``f_{G->S}`` of
    positions drawn uniformly over free space: what a well-explored buffer holds), for planners
    that build on the buffer.
    """

    def __init__(self, env, k: int, H: int, corner_margin: float = 0.15, reach_fraction: float = 0.8,
                 buffer_states: int = 2000, seed: int = 0):
        if k < 1:
            raise ValueError(f"layers must be >= 1, got {k}")
        if H < 1:
            raise ValueError(f"H must be >= 1, got {H}")
        walls = env.walls.cpu()
        paths = GeodesicDistance(walls, corner_margin=corner_margin)
        geo = _GeoInG(paths, env.to_cells, env.from_cells)
        if hasattr(env, "n_substeps"):  # the point maze: layer 0 moves as the env does
            step = float(env.spaces.action.high.min())
            motion = functools.partial(_point_motion, walls, env.n_substeps)
        else:  # e.g. the ant: an ideal layer 0 that covers the env's top speed per action
            step, motion = float(env.spaces.step_reach), None
        layers = [OracleLayer(i, k, H, env.spaces, geo, step, reach_fraction, motion) for i in range(k)]
        super().__init__(layers, env.spaces, H)
        self.paths = paths
        self.executable = motion is not None  # its actions move the env (False: a scripted critic for planning only)
        if buffer_states > 0:
            pos = env.sample_free(buffer_states, torch.Generator().manual_seed(seed)).cpu()
            states = env.spaces.f_goal_to_state(pos.to(env.spaces.goal.low.device))
            for layer in layers:
                layer.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(buffer_states, device=states.device),
                                                      batch_size=min(256, buffer_states))
                layer.buffer.extend(TensorDict({keys.T_STATE: states}, batch_size=[buffer_states]))

    def pi_and_Q(self, parts, reduce: str | None = "mean"):
        """``HACAgent.pi_and_Q`` in one walk: the rows of every part walk together (each as far as its layer's
        policy does), and where their actions land is measured to their goals in one visibility test. The
        values are those of ``pi`` then ``Q``, part by part, bit for bit (``tests/test_oracle.py``)."""
        if len(parts) < 2:
            return super().pi_and_Q(parts, reduce)
        layers = [self.layers[i] for i, _, _ in parts]
        flat = [layer._flat(s[..., :2], g[..., :2]) for layer, (_, s, g) in zip(layers, parts)]
        sizes = [len(s2) for _, (s2, _) in flat]
        s_all = torch.cat([s2.cpu() for _, (s2, _) in flat])
        g_all = torch.cat([g2.cpu() for _, (_, g2) in flat])
        length = torch.cat([torch.full((n,), layer.walk_length, dtype=torch.float64) for layer, n in zip(layers, sizes)])
        w, goals = layers[0].geo.walk(s_all, g_all, length, info=True)
        rows = torch.cumsum(torch.tensor([0, *sizes]), 0).tolist()
        acts, landings, feasible = [], [], []
        for layer, (shape, (s2, _)), (_, s, _), lo, hi in zip(layers, flat, parts, rows, rows[1:]):
            if layer.index == 0 and layer.motion is None:  # zero controls; Q_0 scores the ideal step, the walk's end
                acts.append(torch.zeros(*shape, layer.action_box.dim, device=s.device))
                landings.append(w[lo:hi])
            else:
                a = layer._action(w[lo:hi], s_all[lo:hi])
                acts.append(a.to(s.device).reshape(*shape, a.shape[-1]))
                a2 = acts[-1].reshape(-1, a.shape[-1])
                landings.append(layer.motion(s2.cpu(), a2.cpu()) if layer.index == 0 else a2[:, :2].cpu())
            feasible.append(torch.from_numpy(goals.joined[lo:hi]) if layer.index > 0 else torch.ones(hi - lo, dtype=torch.bool))
        landing = torch.cat(landings)
        d = layers[0].geo.distance_to(landing, goals)
        out = []
        if all(s.device.type == "cpu" for _, s, _ in parts):
            # every row scored at once, with its own layer's span and goal threshold (OracleLayer._score's values: a
            # float32 division by a tensor of spans gives the bits of the division by the Python number on the CPU)
            span = torch.cat([torch.full((n,), layer.span) for layer, n in zip(layers, sizes)])
            threshold = torch.cat([layer.threshold.cpu().expand(n, -1) for layer, n in zip(layers, sizes)])
            q = _path_score(d, landing, g_all, torch.cat(feasible), span, threshold, self.H)
            scores = [q[lo:hi] for lo, hi in zip(rows, rows[1:])]
        else:  # part by part on its device, as Q does (CUDA divides by a Python number as a multiply by its reciprocal)
            scores = [layer._score(d[lo:hi].to(s.device), landing[lo:hi].to(s.device), g2, ok.to(s.device))
                      for layer, (_, (_, g2)), (_, s, _), ok, lo, hi in zip(layers, flat, parts, feasible, rows, rows[1:])]
        for (shape, _), (_, s, _), a, qp in zip(flat, parts, acts, scores):
            qp = qp.to(s.device).reshape(shape)
            out.append((qp.unsqueeze(0) if reduce is None else qp, a))
        return out


def _path_score(d: torch.Tensor, landing: torch.Tensor, g2: torch.Tensor, feasible: torch.Tensor,
                span: float | torch.Tensor, threshold: torch.Tensor, H: int) -> torch.Tensor:
    """Q in [-H, 0] from the path length ``d`` left after an action that lands at ``landing``: ``-(1 + d / span)``,
    0 where the landing reaches ``g2`` (within ``threshold``), -H where the action is infeasible or no path is left."""
    q = -torch.clamp(1.0 + d / span, max=float(H))
    q = torch.where(reached(landing, g2, threshold), torch.zeros_like(q), q)
    return torch.where(feasible & torch.isfinite(d), q, torch.full_like(q, -float(H)))


def _point_motion(walls: torch.Tensor, n_substeps: int, p: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    return move(walls, p, a.clamp(-1.0, 1.0), n_substeps, mostly_free=True)  # (a step along a path: it rarely meets a wall)
