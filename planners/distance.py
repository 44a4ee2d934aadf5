"""The learned distance (paper eq. 4): ``d_i(s, g) = -Q_i(s, g, pi_i(s, g))``, batched and counted.

Every planner asks the agent through this one object, so the statistics (Q and pi evaluations)
are counted the same way for all of them and nearest-node search is one batched forward pass.
"""

from __future__ import annotations

import torch

from planners.base import PlanStats

CPU_CHUNK = 4096  # rows a pass on a CPU: their activations stay in cache (a 386k-pair roadmap 1.3x faster than in 65536s)
_MAX_ACTIONS = 100_000  # actions_within's count past which a bound prunes nothing worth its test


def actions_within(d_max: float, gamma: float = 1.0) -> float:
    """The most of a layer's actions a pair can need and still read ``-Q < d_max`` from a perfect critic.
    HAC's Q of a pair n actions apart is ``-(1 + gamma + ... + gamma^(n-2))`` (0 on the reaching action; n - 1
    undiscounted), so with ``gamma < 1`` more actions fit below ``d_max`` than ``ceil(d_max)``: with 0.98,
    4 below 3 (2.94). ``inf`` when the discounted count never reaches ``d_max``."""
    if gamma < 1.0 and d_max >= 1.0 / (1.0 - gamma):
        return float("inf")
    n, q = 0, 0.0  # q: -Q of a pair n + 1 actions apart
    while q < d_max:
        n, q = n + 1, q + gamma ** n
        if n > _MAX_ACTIONS:
            return float("inf")
    return float(n)


class LearnedDistance:
    """Layer i's distance in its own actions, from the agent's policies and critics.

    ``reduce``: how a critic ensemble is combined (``min``: pessimistic, the largest distance; with a
    distributional critic ``"q0.9"``: the 0.9-quantile of the actions to go, see ``HACLayer.Q``).
    ``chunk``: rows a network pass at most (None: 4096 on a CPU, 65536 on a GPU).
    """

    def __init__(self, agent, reduce: str = "min", chunk: int | None = None):
        agent.check_reduce(reduce)  # a reduce the critics cannot give is refused here, when the planner is set up
        if chunk is None:
            chunk = CPU_CHUNK if agent.spaces.goal.low.device.type == "cpu" else 65_536
        self.agent, self.reduce, self.chunk = agent, reduce, chunk
        self.stats = PlanStats()

    def reset_stats(self) -> None:
        self.stats = PlanStats()

    @torch.no_grad()
    def pi(self, i: int, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        self.stats.pi_evals += int(s.shape[0])
        return self.agent.pi(i, s, g)

    @torch.no_grad()
    def Q(self, i: int, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, cap: float | None = None) -> torch.Tensor:
        self.stats.q_evals += int(s.shape[0])
        self.stats.passes += 1
        if cap is None:
            return self.agent.Q(i, s, g, a, reduce=self.reduce)
        return self.agent.Q(i, s, g, a, reduce=self.reduce, cap=cap)

    @torch.no_grad()
    def __call__(self, i: int, s: torch.Tensor, g: torch.Tensor, cap: float | None = None) -> torch.Tensor:
        """``(N, dim S), (N, dim goal_i) -> (N,)``: ``-Q_i(s, g, pi_i(s, g))`` (chunked). ``cap``: only
        distances below it need be exact, the others read ``>= cap`` (a pessimistic ensemble then asks its
        critics one at a time, each on the rows still below: ``HACLayer.Q``)."""
        out = []
        for j in range(0, s.shape[0], self.chunk):
            sj, gj = s[j : j + self.chunk], g[j : j + self.chunk]
            out.append(-self.Q(i, sj, gj, self.pi(i, sj, gj), cap))
        return torch.cat(out) if out else torch.zeros(0, device=s.device)

    @torch.no_grad()
    def with_actions(self, i: int, s: torch.Tensor, g: torch.Tensor, count: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """``(N, dim S), (N, dim goal_i) -> (N,), (N, dim action_i)``: the distances and the actions
        ``pi_i(s, g)`` they were scored with (a caller that then acts on one of them needs no second pass),
        chunked. ``count=False``: not added to ``stats`` (a caller that counts per query, HAC-RRT's batches)."""
        pi, Q = (self.pi, self.Q) if count else (self.agent.pi, lambda *a: self.agent.Q(*a, reduce=self.reduce))
        d, acts = [], []
        for j in range(0, s.shape[0], self.chunk):
            sj, gj = s[j : j + self.chunk], g[j : j + self.chunk]
            a = pi(i, sj, gj)
            d.append(-Q(i, sj, gj, a))
            acts.append(a)
        if not d:
            return torch.zeros(0, device=s.device), torch.zeros(0, device=s.device)
        return torch.cat(d), torch.cat(acts)

    @torch.no_grad()
    def with_actions_layers(self, parts: list[tuple[int, torch.Tensor, torch.Tensor]], count: bool = True):
        """``with_actions`` for several ``(i, s, g)`` at once, a list of ``(d, a)``: one agent call
        (``HACAgent.pi_and_Q``: the oracle answers all layers with one walk) when the rows fit one chunk.
        Counted as one pass per part."""
        if len(parts) == 1 or sum(s.shape[0] for _, s, _ in parts) > self.chunk or any(s.shape[0] == 0 for _, s, _ in parts):
            return [self.with_actions(i, s, g, count) for i, s, g in parts]
        out = self.agent.pi_and_Q(parts, reduce=self.reduce)
        if count:
            for _, s, _ in parts:
                self.stats.q_evals += int(s.shape[0])
                self.stats.pi_evals += int(s.shape[0])
                self.stats.passes += 1
        return [(-q, a) for q, a in out]

    def reach_bound(self, i: int, d_max: float) -> torch.Tensor:
        """``(dim goal_i,)``: how far apart, per dimension of layer i's goals, a state and a goal can lie and
        still read ``-Q_i < d_max`` from a perfect critic: ``actions_within`` of the layer's actions (with its
        discount), each moving the state at most ``spaces.subgoal_reach(H^i)``, then the layer's goal threshold."""
        agent = self.agent
        gamma = float(getattr(getattr(agent.layers[i], "loss_cfg", None), "gamma", 1.0))  # (the oracle: undiscounted)
        thr = agent.goal_threshold(i)
        reach = agent.spaces.subgoal_reach(agent.H**i)[: thr.shape[-1]].to(thr.device)  # in V; G is V's leading dimensions
        return actions_within(d_max, gamma) * reach + thr

    def within(self, i: int, states: torch.Tensor, goals: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
        """``(N,)`` bool: which pairs ``states (N, dim S)``, layer-i goals ``goals (N, dim goal_i)`` lie within
        ``bound`` (``reach_bound``) on every dimension."""
        return ((self.agent.achieved(i, states) - goals).abs() <= bound).all(-1)

    def to_many(self, i: int, states: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Distances from every state ``(M, dim S)`` to one goal ``(dim goal_i,)``: ``(M,)``."""
        return self(i, states, goal.expand(states.shape[0], -1))

    def from_one(self, i: int, state: torch.Tensor, goals: torch.Tensor, cap: float | None = None) -> torch.Tensor:
        """Distances from one state ``(dim S,)`` to every goal ``(M, dim goal_i)``: ``(M,)`` (``cap``: as in ``__call__``)."""
        return self(i, state.expand(goals.shape[0], -1), goals, cap)

    def pairwise(self, i: int, states: torch.Tensor, goals: torch.Tensor, cap: float | None = None) -> torch.Tensor:
        """``D[u, w] = d_i(states[u], goals[w])``, ``(M, N)``, one batched pass per chunk of rows (``cap``: as
        in ``__call__``)."""
        M, N = states.shape[0], goals.shape[0]
        rows = max(1, self.chunk // max(N, 1))
        out = []
        for u in range(0, M, rows):
            su = states[u : u + rows]
            s = su.unsqueeze(1).expand(-1, N, -1).reshape(-1, states.shape[-1])
            g = goals.unsqueeze(0).expand(su.shape[0], -1, -1).reshape(-1, goals.shape[-1])
            out.append(self(i, s, g, cap).reshape(su.shape[0], N))
        return torch.cat(out) if out else torch.zeros(0, N, device=states.device)

    def nearest(self, i: int, states: torch.Tensor, goal: torch.Tensor, tie_tol: float | None = 1e-4,
                exclude: torch.Tensor | None = None) -> tuple[int, torch.Tensor]:
        """Paper Algorithm 3, batched: the index of the state nearest ``goal`` by layer i's
        distance, and all distances ``(M,)``.

        A layer's Q counts its own actions, so it is flat (0) over everything one action reaches:
        with ``tie_tol`` set, states within ``tie_tol`` of the best are told apart by the finer
        layers below (layer i-1's distance, then i-2's, ...), and remaining ties go to the highest
        index (in a tree: the newest node). ``tie_tol=None`` is the plain loop of Algorithm 3 (lowest index among exact ties).
        ``exclude (M,)`` bool: states never picked (their distance reads inf); at least one must be left.
        """
        d = self.to_many(i, states, goal)
        if exclude is not None:
            d = d.masked_fill(exclude, float("inf"))
        best = int(torch.argmin(d))
        if tie_tol is None:
            return best, d
        cand = torch.nonzero(d <= d[best] + tie_tol).reshape(-1)
        g = goal
        for lower in range(i - 1, -1, -1):
            if len(cand) <= 1:
                break
            if self.agent.goal_in_g(lower + 1):
                g = self.agent.spaces.f_goal_to_subgoal(g)
            dl = self.to_many(lower, states[cand], g)
            cand = cand[dl <= dl.min() + tie_tol]
        return int(cand[-1]), d
