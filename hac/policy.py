"""The whole hierarchy as one stateful TorchRL policy over a batched env.

HAC's recursion (layer i runs up to H actions toward its goal, each action of layer i > 0 being a
full run of layer i-1 toward that subgoal) is flattened into per-step bookkeeping carried in the
TensorDict: for each layer its goal, current action, attempt index and subgoal-test flag. At each
step, bottom-up, a layer's action is *complete* when the layer below finished its window (layer
0's action is always complete after one env step); a layer's window is *finished* when its H-th
action completed or its goal, or any higher layer's goal, was reached. Then, top-down, every layer
whose action completed picks a new one.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite, Unbounded

from envs import keys
from envs.spaces import reached
from hac.agent import HACAgent


class Exploration(NamedTuple):
    """Per-layer exploration while training (Levy et al.): a uniform random action with
    probability ``random_prob``, else the policy plus Gaussian noise of ``noise`` x half-range (a
    SAC layer's Gaussian actor instead samples its own action; ``noise`` is unused there).
    ``random_prob`` and ``noise`` are one value for every layer or a tuple, one per layer (layer 0 first).
    ``in_reach``: a relative subgoal layer explores in its own range, ``f_{S->V}(s) +- reach`` within the box
    (``Actor.bounds``): its random subgoals uniform there and its noise a fraction of the reach, where
    otherwise they span the whole box (the ant reacher's layer 1: 2.4 m of reach in an 8 m half box)."""

    random_prob: float | tuple[float, ...] = 0.2
    noise: float | tuple[float, ...] = 0.1
    lambda_test: float = 0.3  # probability that a layer > 0 tests its subgoal
    in_reach: bool = False

    def of(self, i: int) -> tuple[float, float]:
        """Layer i's ``(random_prob, noise)``."""
        return tuple(float(x[i]) if isinstance(x, tuple | list) else float(x) for x in (self.random_prob, self.noise))


class HierarchicalPolicy(TensorDictModuleBase):
    """``td -> td`` writing ``action`` and each layer's state (see ``keys.layer_key``).

    ``explore=False`` gives the test-time policy: no noise, no subgoal testing.
    """

    def __init__(self, agent: HACAgent, exploration: Exploration = Exploration(), explore: bool = True,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.agent = agent
        self.exploration = exploration
        self.explore = explore
        self.generator = generator
        k = agent.k
        carried = [keys.layer_key(f, i) for f in keys.CARRIED_FIELDS for i in range(k)]
        self.in_keys = [keys.OBS, keys.DESIRED_GOAL, keys.IS_INIT, *carried]
        self.out_keys = [keys.ACTION, *carried, *[keys.layer_key("new", i) for i in range(k)],
                         *[(keys.NEXT, *c) for c in carried]]

    def state_spec(self, batch_size: torch.Size) -> Composite:
        """Specs of the carried per-layer state, for a ``TensorDictPrimer``."""
        a, b = self.agent, tuple(batch_size)
        spec = {}
        for i, layer in enumerate(a.layers):
            spec[keys.layer_key("goal", i)] = Unbounded(shape=(*b, layer.goal_box.dim))
            spec[keys.layer_key("act", i)] = Unbounded(shape=(*b, layer.action_box.dim))
            spec[keys.layer_key("attempt", i)] = Unbounded(shape=b, dtype=torch.int64)
            spec[keys.layer_key("test", i)] = Unbounded(shape=b, dtype=torch.bool)
        return Composite(spec, shape=b)

    def _rand(self, shape, device) -> torch.Tensor:
        return torch.rand(shape, generator=self.generator, device=device)

    def _choose(self, i: int, s: torch.Tensor, g: torch.Tensor, inherited_test: torch.Tensor):
        """Layer i's action and its subgoal-test flag, ``(B, dim a), (B,)``."""
        layer = self.agent.layers[i]
        greedy = layer.pi(s, g)
        no_test = torch.zeros_like(inherited_test)
        if not self.explore:
            return greedy, no_test
        box, ex, B = layer.action_box, self.exploration, s.shape[0]
        random_prob, noise = ex.of(i)
        eps = torch.randn(greedy.shape, generator=self.generator, device=s.device)
        actor = getattr(layer, "actor", None)  # (scripted layers have none)
        if ex.in_reach and hasattr(actor, "bounds"):  # the actor's own range; otherwise, and for scripted layers, the box
            (low, high), spread = actor.bounds(s), actor.spread
        else:
            low, high, spread = box.low, box.high, box.half_range
        if getattr(actor, "gaussian", False):  # a SAC layer samples its own Gaussian
            noisy = actor.sample(s, g, eps)[0]
        else:
            noisy = torch.maximum(torch.minimum(greedy + eps * noise * spread, high), low)
        uniform = low + self._rand(greedy.shape, s.device) * (high - low)
        use_random = (self._rand((B,), s.device) < random_prob).unsqueeze(-1)
        action = torch.where(inherited_test.unsqueeze(-1), greedy, torch.where(use_random, uniform, noisy))
        if i == 0:
            return action, no_test
        return action, inherited_test | (self._rand((B,), s.device) < ex.lambda_test)

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        agent, H, k = self.agent, self.agent.H, self.agent.k
        s = td.get(keys.OBS)
        B = s.shape[0]
        init = td.get(keys.IS_INIT).reshape(B)
        prev = {f: [td.get(keys.layer_key(f, i)) for i in range(k)] for f in keys.CARRIED_FIELDS}

        # bottom-up: which actions completed and which windows finished at this step
        up = torch.zeros(B, dtype=torch.bool, device=s.device)
        reached_above = [None] * k
        for i in reversed(range(k)):
            up = up | reached(agent.achieved(i, s), prev["goal"][i], agent.goal_threshold(i))
            reached_above[i] = up
        completed, finished = [], []
        c = torch.ones(B, dtype=torch.bool, device=s.device)
        for i in range(k):
            completed.append(c | init)
            finished.append(init | (c & ((prev["attempt"][i] + 1 >= H) | reached_above[i])))
            c = finished[i]

        # top-down: new goals, then new actions where the previous one completed
        above_act, above_test = None, torch.zeros(B, dtype=torch.bool, device=s.device)
        for i in reversed(range(k)):
            if i == k - 1:
                goal = td.get(keys.DESIRED_GOAL)
            else:
                goal = torch.where(finished[i].unsqueeze(-1), above_act, prev["goal"][i])
            attempt = torch.where(finished[i], 0, torch.where(completed[i], prev["attempt"][i] + 1, prev["attempt"][i]))
            act, test = prev["act"][i], prev["test"][i]
            if bool(completed[i].any()):
                new_act, new_test = self._choose(i, s, goal, above_test)
                act = torch.where(completed[i].unsqueeze(-1), new_act, act)
                test = torch.where(completed[i], new_test, test)
            for field, value in (("goal", goal), ("act", act), ("attempt", attempt), ("test", test)):
                td.set(keys.layer_key(field, i), value)
                td.set((keys.NEXT, *keys.layer_key(field, i)), value)
            td.set(keys.layer_key("new", i), completed[i])
            above_act, above_test = act, test
        td.set(keys.ACTION, above_act)
        return td
