"""HAC-RRT: the trained hierarchy as a rapidly-exploring random tree (paper section V, Algorithms 1-4).

- Algorithm 1: the tree starts at ``f_{S->G}(s0)``; ``Expand(k-1, g)`` runs until the goal is in
  the tree or the budget is spent.
- Algorithm 2 (``_expand``): for N steps layer i picks a goal (``_select_goal``), the node nearest
  it by its own Q (Algorithm 3, ``LearnedDistance.nearest``: one batched pass over all nodes), and
  a subgoal from its policy (Algorithm 4, ``_propose``); the subgoal passes the collision check
  ``-Q_{i-1}(s, v) < threshold_{i-1}`` and goes down to layer i-1, until the node layer m
  (``node_layer``: 1 in the paper), whose interpolated subgoal joins the tree.
- Algorithm 4: layer m's subgoal is moved to ``interp_dist`` from the node (in G's units: cells,
  metres for the ant) and / or to ``interp_frac`` of the way (the seed's code: a third), and layer
  m-1's threshold is scaled by the same fraction (``scale_threshold``; the seed's code does not).

Nothing here depends on the env: nodes are points of G, a node's state is ``f_{G->S}`` (for the ant,
standing at rest there), subgoals live in V and reach the tree through ``f_{V->G}``.

Options for the paper's own diagnosis (section VII, noisy and long plans), off by default:
``smooth`` (shortcut the found path with the reachability check of ``smooth_layer``, which then
executes the waypoints: layer 0 .. the top, whose goals are in G and whose check is ``-Q < H - 0.5``) and
``rewire`` (RRT*-style: each new node takes the cheapest reachable parent, and re-parents the
nodes it can reach more cheaply). ``interp_retries`` (ours): when layer m-1 rejects layer m's
interpolated subgoal, try again at half the distance along the same line, up to that many times.
The straight line from a node to a subgoal around a wall corner cuts the corner, and the
deterministic nearest-node choice then proposes the same rejected sample over and over.

``lazy`` (ours, after OMPL's LazyRRT; off): a node joins without the collision check, and when one reaches
the goal the unchecked edges of its path are checked in one ask; a failing edge kills its node and
everything below it (never picked or returned again) and the search goes on.

The search fixes (ours, off in the class, on in ``conf/planner/rrt.yaml``): ``connect`` (the node
layer's goal joins the tree when the layer below deems it reachable), ``block`` (a node whose
attempt toward a goal added nothing is not picked for it again). ``node_layer`` picks the layer
whose subgoals become nodes (1: the paper, ``planner=rrt_fine``; the top: ``planner=rrt``). Every node is scored
once per (layer, goal) (``_scores``): the nearest-node pass also yields the policy's proposal.
``ask_ahead`` (ours, on in ``rrt_fine.yaml``): a check's round also asks what the next step needs from another layer
(``_check``), so a node that joins costs one round of waiting on the networks instead of two.

A solve is a generator (``_search``) that yields each network pass it needs (an ``_Ask``: layer i's
distances and actions for a batch of (state, goal) pairs) and is sent the answer. ``solve`` answers
at once; ``solve_many`` runs B queries in lockstep, answering all their asks of one layer in one
pass, each query with its own generator forked from ``rng`` and its share of the wall time
(``SharedClock``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple

import torch

from envs import keys
from envs.spaces import reached
from planners.base import Budget, BudgetClock, Planner, PlannerData, PlanResult, PlanStats, SharedClock, Status
from planners.distance import LearnedDistance
from planners.tree import Tree


@dataclass
class RRTQuery:
    """One solve's state, passed explicitly through Algorithms 1-4 (nothing of a query lives on the planner)."""

    goal: torch.Tensor
    rng: torch.Generator
    clock: BudgetClock
    tree: Tree
    scores: dict = field(default_factory=dict)  # cache: (layer, goal) -> _Scores of the nodes so far
    found: int = -1  # the node that reached the goal
    blocked: set[int] = field(default_factory=set)  # nodes whose extension toward the query goal added nothing (``block``)
    rejected: list[torch.Tensor] = field(default_factory=list)  # node-layer samples the collision check turned down
    unchecked: dict[int, tuple[torch.Tensor, float]] = field(default_factory=dict)  # ``lazy``: node -> (its subgoal, threshold)
    ahead: dict = field(default_factory=dict)  # (layer, goal) -> {node: (d, a)}: scores asked before they were needed
    joins_ahead: dict = field(default_factory=dict)  # subgoal -> (targets, d): its would-be connect node's ``_ask_targets``
    dead: set[int] = field(default_factory=set)  # ``lazy``: nodes under an edge that failed its check, never picked again


@dataclass(eq=False)
class _Ask:
    """What a solve in progress needs: layer ``i``'s distances ``-Q_i(s, g, pi_i(s, g))`` and actions
    ``pi_i(s, g)`` for the pairs ``s (N, dim S)``, ``g (N, dim goal_i)``. The solve's generator yields
    it and is sent ``(d (N,), a (N, dim a_i))``. ``extra``: asks (of any layer) answered in the same
    round, scores asked before they are needed; each one's answer is left in its ``reply``."""

    i: int
    s: torch.Tensor
    g: torch.Tensor
    extra: tuple[_Ask, ...] = ()
    reply: tuple[torch.Tensor, torch.Tensor] | None = None

    def parts(self) -> tuple[_Ask, ...]:
        return (self, *self.extra)


_CACHED_GOALS = 32  # (layer, goal) score tables kept per query, least recently used dropped


class _Ahead(NamedTuple):
    """A score asked before it is needed: layer ``key[0]``'s distance ``d`` and action ``a`` from tree node
    ``node`` to the goal ``key[1]`` (a tuple), as ``_scores`` would ask them (``RRTQuery.ahead``)."""

    key: tuple
    node: int
    d: torch.Tensor
    a: torch.Tensor


@dataclass
class _Scores:
    """Layer i's distance from each of the first ``len(d)`` tree nodes to one goal, and its policy's
    action (the proposal) from each: nodes only join the tree, so a node is scored once per goal."""

    d: torch.Tensor
    a: torch.Tensor


class HACRRT(Planner):
    name = "rrt"

    def __init__(self, goal_bias: float = 0.5, random_goal_prob: float = 0.1, thresholds: list[float] | float | None = None,
                 interp_dist: float = 1.0, n_steps: int = 10, max_nodes: int = 20_000, smooth: bool = False,
                 smooth_layer: int | None = None, rewire: bool = False, ensemble_reduce: str = "min", interp_retries: int = 0,
                 tie_tol: float | None = 1e-4, interp_frac: float | None = None, scale_threshold: bool = True,
                 smooth_threshold: float | None = None, execute_layer: int | None = None, waypoint_steps: int | None = None,
                 support_radius: float | None = None, support_layer: int = 0, support_points: int = 20_000,
                 snap_to_support: bool = False, connect: bool = False, block: bool = False, node_layer: int = 1,
                 lazy: bool = False, ask_ahead: bool = False, threshold_margin: float = 0.5):
        super().__init__()
        for name, p in (("goal_bias", goal_bias), ("random_goal_prob", random_goal_prob)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {p}")
        if interp_dist is not None and interp_dist <= 0:
            raise ValueError(f"interp_dist must be > 0 (in G's units) or null (no cap), got {interp_dist}")
        if interp_frac is not None and not 0 < interp_frac <= 1:
            raise ValueError(f"interp_frac must be in (0, 1] or null, got {interp_frac}")
        if n_steps < 1:
            raise ValueError(f"n_steps (N, steps per layer) must be >= 1, got {n_steps}")
        if max_nodes < 2:
            raise ValueError(f"max_nodes must be >= 2, got {max_nodes}")
        if threshold_margin < 0:
            raise ValueError(f"threshold_margin must be >= 0 (null thresholds are H - threshold_margin), got {threshold_margin}")
        self.threshold_margin = float(threshold_margin)
        self.goal_bias, self.random_goal_prob = goal_bias, random_goal_prob
        self._thresholds_arg = thresholds
        self.interp_dist, self.n_steps, self.max_nodes = interp_dist, n_steps, max_nodes
        self.smooth, self.smooth_layer, self.rewire = smooth, smooth_layer, rewire
        if interp_retries < 0:
            raise ValueError(f"interp_retries must be >= 0, got {interp_retries}")
        if tie_tol is not None and tie_tol < 0:
            raise ValueError(f"tie_tol must be >= 0 or null (Algorithm 3's plain loop), got {tie_tol}")
        if smooth_threshold is not None and smooth_threshold <= 0:
            raise ValueError(f"smooth_threshold must be > 0 (it bounds -Q, in steps) or null, got {smooth_threshold}")
        self.interp_frac, self.scale_threshold, self.smooth_threshold = interp_frac, scale_threshold, smooth_threshold
        if waypoint_steps is not None and waypoint_steps < 1:
            raise ValueError(f"waypoint_steps must be >= 1 or null, got {waypoint_steps}")
        self.execute_layer, self.waypoint_steps = execute_layer, waypoint_steps
        if support_radius is not None and support_radius <= 0:
            raise ValueError(f"support_radius must be > 0 (in G's units) or null, got {support_radius}")
        if support_points < 1:
            raise ValueError(f"support_points must be >= 1, got {support_points}")
        self.support_radius, self.support_layer, self.support_points = support_radius, support_layer, support_points
        if snap_to_support and support_radius is None:
            raise ValueError("snap_to_support moves waypoints onto the buffer's states: set support_radius too")
        self.snap_to_support = snap_to_support
        self.connect, self.block = connect, block
        if lazy and rewire:
            raise ValueError("lazy defers the collision check that rewire (RRT*) relies on: set planner.lazy=false or planner.rewire=false")
        if lazy and interp_retries:
            raise ValueError(f"lazy adds a node without checking it, so there is no rejection to retry: set planner.interp_retries=0 "
                             f"(got {interp_retries}) or planner.lazy=false")
        self.lazy = lazy
        self.ask_ahead = ask_ahead
        self.node_layer = node_layer
        self._support: torch.Tensor | None = None
        self.ensemble_reduce, self.interp_retries, self.tie_tol = ensemble_reduce, interp_retries, tie_tol
        self.last_query: RRTQuery | None = None

    def setup(self, context) -> HACRRT:
        super().setup(context)
        agent = context.agent
        if agent.k < 2:
            raise ValueError("rrt needs a hierarchy of layers >= 2 (layer 1 proposes the samples, layer 0 checks them)")
        t = self._thresholds_arg
        if t is None:
            if self.threshold_margin >= agent.H:
                raise ValueError(f"threshold_margin must be below H={agent.H} (null thresholds are H - threshold_margin), "
                                 f"got {self.threshold_margin}")
            t = [agent.H - self.threshold_margin] * (agent.k - 1)
        elif isinstance(t, int | float):
            t = [float(t)] * (agent.k - 1)
        t = [float(x) for x in t]
        if len(t) != agent.k - 1:
            raise ValueError(f"thresholds needs one value per layer 0..k-2 ({agent.k - 1} values), got {len(t)}")
        if any(x <= 0 for x in t):
            raise ValueError(f"thresholds must be > 0 (they bound -Q, in steps), got {t}")
        # negative layers count from the top, as Python indices (-1: the top layer)
        if self.node_layer < 0:
            self.node_layer += agent.k
        if not 1 <= self.node_layer <= agent.k - 1:
            raise ValueError(f"node_layer must be in [1, {agent.k - 1}] (the layer whose subgoals join the tree; -1: the top), "
                             f"got {self.node_layer}")
        if self.smooth_layer is None:  # the layer whose check the tree's edges passed, which walks them
            self.smooth_layer = self.node_layer - 1
        self.smooth_layer = self.smooth_layer + agent.k if self.smooth_layer < 0 else self.smooth_layer
        if self.execute_layer is not None and self.execute_layer < 0:
            self.execute_layer += agent.k
        if self.execute_layer is not None and not 0 <= self.execute_layer <= agent.k - 1:
            raise ValueError(f"execute_layer must be in [0, {agent.k - 1}] or null, got {self.execute_layer}")
        if self.execute_layer is not None and self.execute_layer < self.node_layer - 1:
            raise ValueError(f"execute_layer={self.execute_layer} would walk hops of node_layer={self.node_layer} that only layer "
                             f"{self.node_layer - 1} is known to reach: set planner.execute_layer >= {self.node_layer - 1} or null")
        if self.node_layer != 1 and self.rewire:
            raise ValueError(f"rewire (RRT*) checks edges with layer 0: it needs node_layer=1, got node_layer={self.node_layer}")
        if not 0 <= self.smooth_layer <= agent.k - 1:
            raise ValueError(f"smooth_layer must be in [0, {agent.k - 1}], got {self.smooth_layer}")
        if self.smooth and self.smooth_layer < self.node_layer - 1:
            raise ValueError(f"smooth_layer={self.smooth_layer} would walk hops of node_layer={self.node_layer} that only layer "
                             f"{self.node_layer - 1} is known to reach: set planner.smooth_layer >= {self.node_layer - 1}")
        self.thresholds = t
        self.dist = LearnedDistance(agent, self.ensemble_reduce)
        self._support = self._support_points(agent) if self.support_radius is not None else None
        return self

    def _support_points(self, agent) -> torch.Tensor:
        """Where the agent has been: ``f_{S->G}`` of up to ``support_points`` states of layer
        ``support_layer``'s replay buffer (evenly strided, no draw), for ``support_radius``."""
        if not -agent.k <= self.support_layer < agent.k:
            raise ValueError(f"support_layer must be in [0, {agent.k - 1}], got {self.support_layer}")
        buf = getattr(agent.layers[self.support_layer], "buffer", None)
        n = len(buf) if buf is not None else 0
        if n == 0:
            raise ValueError(f"support_radius needs layer {self.support_layer}'s replay buffer, and it is empty "
                             "(train first, with train.save_buffers=true)")
        idx = torch.linspace(0, n - 1, min(n, self.support_points)).long()
        return self.context.spaces.f_state_to_goal(buf.storage[idx][keys.T_STATE].to(self.context.device))

    def clear_query(self) -> None:
        self.last_query: RRTQuery | None = None

    @property
    def tree(self) -> Tree | None:
        """The last query's tree (None after ``clear_query``)."""
        return self.last_query.tree if self.last_query is not None else None

    def planner_data(self) -> PlannerData:
        q = self.last_query
        if q is None:
            return super().planner_data()
        rejected = torch.stack(q.rejected) if q.rejected else torch.zeros(0, q.tree.nodes.shape[1])
        return PlannerData(q.tree.nodes.clone(), q.tree.edges(), rejected)

    def new_query(self, start: torch.Tensor, goal: torch.Tensor, budget: Budget, rng: torch.Generator) -> RRTQuery:
        """A query's state: a tree holding only the root, ``f_{S->G}(start)``."""
        sp, dev = self.context.spaces, self.context.device
        tree = Tree(sp.goal.dim, sp.state.dim, dev)
        tree.add(sp.f_state_to_goal(start), start, -1, 0.0)
        return RRTQuery(goal, rng, BudgetClock(budget), tree)

    # Algorithm 1 ----------------------------------------------------------------------------
    def solve(self, start, goal, *, budget: Budget, rng: torch.Generator) -> PlanResult:
        return self.solve_many(torch.as_tensor(start).reshape(1, -1), torch.as_tensor(goal).reshape(1, -1),
                               budget=budget, rng=rng)[0]

    def solve_many(self, starts, goals, *, budget: Budget, rng: torch.Generator, each=None) -> list[PlanResult]:
        """B queries in lockstep: each round, every query's search runs until it needs a network pass, and
        the passes of one layer are answered together. One query uses ``rng`` itself; B > 1 each draw
        from a generator seeded from it (the same seeds give ``solve`` the same plans). A batched query's
        budget and wall time count its own search's time and an equal share of each pass it asked in."""
        if len(starts) != len(goals):
            raise ValueError(f"solve_many needs one goal per start, got {len(starts)} starts and {len(goals)} goals")
        pairs = [self._check_query(s, g) for s, g in zip(starts, goals)]
        B, t0 = len(pairs), time.perf_counter()
        if B == 1:
            rngs = [rng]
        else:
            rngs = [torch.Generator().manual_seed(int(x)) for x in torch.randint(0, 2**62, (B,), generator=rng)]
        self.dist.reset_stats()
        queries = [self.new_query(s, g, budget, r) for (s, g), r in zip(pairs, rngs)]
        if B > 1:
            for q in queries:
                q.clock = SharedClock(budget)
        searches = [self._search(q) for q in queries]
        stats = [PlanStats() for _ in range(B)]
        asks: dict[int, _Ask] = {}

        def advance(b: int, reply) -> None:  # query b's search up to its next ask (its direct passes counted to it)
            before = (self.dist.stats.q_evals, self.dist.stats.pi_evals, self.dist.stats.passes)
            clock = queries[b].clock
            if B > 1:
                clock.start()
            try:
                ask = searches[b].send(reply)
            except StopIteration:
                ask = None
            if B > 1:
                clock.stop()
            st = stats[b]
            st.q_evals += self.dist.stats.q_evals - before[0]
            st.pi_evals += self.dist.stats.pi_evals - before[1]
            st.passes += self.dist.stats.passes - before[2]
            if ask is not None:
                asks[b] = ask
                rows = sum(p.s.shape[0] for p in ask.parts())
                st.q_evals += rows
                st.pi_evals += rows
                st.passes += len({p.i for p in ask.parts()})
                st.rounds += 1

        for b in range(B):
            advance(b, None)
        while asks:
            round_asks, asks = asks, {}
            t_pass = time.perf_counter()
            replies = self._answer_round(list(round_asks.values()), count=False)  # counted per query, at the ask
            if B > 1:
                share = (time.perf_counter() - t_pass) / len(round_asks)
                for b in round_asks:
                    queries[b].clock.spend(share)
            for b, reply in zip(list(round_asks), replies):
                advance(b, reply)
        plans = []
        for b, q in enumerate(queries):
            before = (self.dist.stats.q_evals, self.dist.stats.pi_evals, self.dist.stats.passes, time.perf_counter())
            plans.append(self._result(q, stats[b]))
            stats[b].q_evals += self.dist.stats.q_evals - before[0]
            stats[b].pi_evals += self.dist.stats.pi_evals - before[1]
            stats[b].passes += self.dist.stats.passes - before[2]
            if B > 1:
                q.clock.spend(time.perf_counter() - before[3])
        for b, (q, p) in enumerate(zip(queries, plans)):
            p.stats.wall_time = time.perf_counter() - t0 if B == 1 else q.clock.elapsed
            self.last_query = q
            if each is not None:
                each(b, p)
        return plans

    def answer(self, steps):
        """Run a search generator (``_search``, ``_expand``, ``_nearest`` ...) to its end, answering each
        ask at once; returns its value (for one query, and for tests of single steps)."""
        reply = None
        try:
            while True:
                reply = self._answer_round([steps.send(reply)])[0]
        except StopIteration as stop:
            return stop.value

    def _answer_round(self, asks: list[_Ask], count: bool = True) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """One round: every part of ``asks`` (each ask and its ``extra``) answered, the rows of one layer in one
        pass and all layers in one agent call (``LearnedDistance.with_actions_layers``). The extras' answers
        go to their ``reply``; returns each ask's own answer."""
        parts = [p for a in asks for p in a.parts()]
        layers = sorted({p.i for p in parts})
        groups = [[p for p in parts if p.i == i] for i in layers]
        answers = self.dist.with_actions_layers([(i, torch.cat([p.s for p in grp]), torch.cat([p.g for p in grp]))
                                                 for i, grp in zip(layers, groups)], count=count)
        for grp, (d, a) in zip(groups, answers):
            sizes = [p.s.shape[0] for p in grp]
            for p, dp, ap in zip(grp, d.split(sizes), a.split(sizes)):
                p.reply = (dp, ap)
        return [a.reply for a in asks]

    def _search(self, q: RRTQuery):
        """Algorithm 1's loop for one query (a generator of ``_Ask``)."""
        if bool(reached(q.tree.nodes[0], q.goal, self.context.spaces.goal_threshold)):
            q.found = 0
        while True:
            while q.found < 0 and not self._stop(q):
                yield from self._iterate(q)
            if q.found < 0 or (yield from self._validate(q)):
                return

    def _result(self, q: RRTQuery, stats: PlanStats) -> PlanResult:
        """The plan of a finished search."""
        agent = self.context.agent
        stats.iterations, stats.nodes = q.clock.iterations, self._size(q)
        if q.found >= 0:
            status, end = Status.EXACT, q.found
        else:
            alive = torch.nonzero(self._alive(q)).reshape(-1)
            end, _ = self.dist.nearest(agent.k - 1, q.tree.states[alive], q.goal)  # flat-Q ties told apart by the layers below
            end = self._checked_prefix(q, int(alive[end]))
            status = Status.APPROXIMATE if end > 0 else Status.FAILED
        points, cost = self._path(q, end)  # root .. end, then the goal
        if self.snap_to_support and len(points) > 2:  # each waypoint but the goal onto the nearest place the agent has been
            inner = points[1:-1]
            points = torch.cat([points[:1], self._support[torch.cdist(inner, self._support).argmin(-1)], points[-1:]])
        layer = self.node_layer - 1  # the tree's edges pass that layer's check
        if self.smooth:
            points = self._shortcut(points)
            layer = self.smooth_layer
        if self.execute_layer is not None:
            layer = self.execute_layer
        cost = cost if status is not Status.FAILED else float("inf")
        return PlanResult(status, points[1:], layer, cost, stats)

    def _iterate(self, q: RRTQuery):
        """One round of Algorithm 1's loop: the top layer's expansion toward the query goal."""
        yield from self._expand(q, self.context.agent.k - 1, q.goal)

    def _size(self, q: RRTQuery) -> int:
        return len(q.tree)

    def _path(self, q: RRTQuery, end: int) -> tuple[torch.Tensor, float]:
        """The waypoints root .. ``end`` then the goal ``(W, dim G)``, and the path's cost."""
        return torch.cat([q.tree.nodes[q.tree.path_to(end)], q.goal.unsqueeze(0)]), float(q.tree.costs()[end])

    def _stop(self, q: RRTQuery) -> bool:
        return q.found >= 0 or len(q.tree) >= self.max_nodes or q.clock.exhausted()

    # the lazy collision check (ours) ---------------------------------------------------------------
    def _validate(self, q: RRTQuery):
        """``lazy``: the edges on the path to ``q.found`` that no check has passed yet, checked in one ask
        (layer ``node_layer - 1``, each against the threshold it would have met when added). If one fails,
        its node and everything under it die (``q.dead``: never picked, extended or returned again) and the
        search goes on; True if the path holds (a generator of ``_Ask``)."""
        todo = [c for c in q.tree.path_to(q.found) if c in q.unchecked]
        if not todo:
            return True
        d, _ = yield _Ask(self.node_layer - 1, q.tree.states[q.tree.parent[todo]], torch.stack([q.unchecked[c][0] for c in todo]))
        return self._settle(q, todo, d)

    def _checked_prefix(self, q: RRTQuery, end: int) -> int:
        """``lazy``, an approximate plan: the last node of the path to ``end`` up to which every edge passes
        its check (the unchecked ones checked now, in one pass)."""
        path = q.tree.path_to(end)
        todo = [c for c in path if c in q.unchecked]
        if not todo:
            return end
        d, _ = self.dist.with_actions(self.node_layer - 1, q.tree.states[q.tree.parent[todo]],
                                      torch.stack([q.unchecked[c][0] for c in todo]))
        self._settle(q, todo, d)
        return next((path[n - 1] for n, c in enumerate(path) if c in q.dead), end)

    def _settle(self, q: RRTQuery, todo: list[int], d: torch.Tensor) -> bool:
        """The checks of the unchecked edges into the nodes ``todo`` came back as ``d``: a passing edge takes
        its real cost, a failing one kills its node's subtree (and ``q.found`` is reset). True if all passed."""
        bad = []
        for c, dc in zip(todo, d.tolist()):
            v, thr = q.unchecked.pop(c)
            if dc < thr:
                q.tree.set_parent(c, int(q.tree.parent[c]), dc)
            else:
                bad.append(c)
                q.rejected.append(self.context.spaces.f_subgoal_to_goal(v))
        if not bad:
            return True
        dead = torch.zeros(len(q.tree), dtype=torch.bool, device=q.tree.device)
        dead[bad + list(q.dead)] = True
        parent = q.tree.parent
        while True:  # every descendant of a dead node dies too
            more = dead | ((parent >= 0) & dead[parent.clamp(min=0)])
            if bool((more == dead).all()):
                break
            dead = more
        q.dead = set(torch.nonzero(dead).reshape(-1).tolist())
        q.found = -1
        return False

    def _alive(self, q: RRTQuery) -> torch.Tensor:
        """``(len(tree),)`` bool: the nodes not killed by a failed lazy check."""
        alive = torch.ones(len(q.tree), dtype=torch.bool, device=q.tree.device)
        if q.dead:
            alive[list(q.dead)] = False
        return alive

    # Algorithm 2 ----------------------------------------------------------------------------
    def _expand(self, q: RRTQuery, i: int, g: torch.Tensor):
        """N steps of layer i toward ``g``; returns how many nodes joined the tree (a generator of ``_Ask``).

        ``block`` (ours): a node whose attempt toward ``g`` added nothing is not picked again for
        ``g`` (in this call; for the query goal at the top, for the whole query), so a rejected
        proposal is not repeated: with a deterministic policy the same node and goal give the same
        subgoal. When every node is blocked the blocks are lifted."""
        agent = self.context.agent
        blocked: set[int] = q.blocked if (self.block and i == self.context.agent.k - 1 and g is q.goal) else set()
        added = 0
        for _ in range(self.n_steps):
            if self._stop(q):
                break
            q.clock.tick()
            g_star = self._select_goal(q, i, g)
            pursue = g_star is g
            if len(blocked | q.dead) >= len(q.tree):
                blocked.clear()
            j, s = yield from self._nearest(q, i, g_star, blocked if (pursue and self.block) else None)
            m = self.node_layer
            if self.block and i == m and pursue and bool(reached(agent.achieved(i, s), g_star, agent.goal_threshold(i))):
                break  # the node layer's goal is in the tree already: the steps left would add nothing
            size = len(q.tree)
            if not (i == m and self.connect and (yield from self._connect(q, j, s, g_star))):
                yield from self._attempt(q, i, j, s, g_star, g)
            grown = len(q.tree) - size
            added += grown
            if pursue and self.block and not grown:
                blocked.add(j)
            if (self.block and i == m and grown and not self.lazy  # (lazy: the new node is unchecked, it may die yet)
                    and bool(reached(agent.achieved(i, q.tree.states[-1]), g, agent.goal_threshold(i)))):
                break  # the goal just joined the tree (as the new node or by connect): the steps left would add nothing
        return added

    def _attempt(self, q: RRTQuery, i: int, j: int, s: torch.Tensor, g_star: torch.Tensor, g: torch.Tensor):
        """Layer i's proposal from node j toward ``g_star`` (Algorithm 4; ``g``: the goal of this expansion),
        its collision check by layer i-1, then layer i-1's expansion toward it (or, at the node layer, the new node)."""
        sp = self.context.spaces
        v, frac, gap = self._propose(i, s, g_star, (yield from self._scores(q, i, g_star)).a[j])  # pi from the nearest-node pass
        if self.lazy and i == self.node_layer:  # no check now: the node joins, its edge checked if a found path uses it
            if frac * gap > 1e-6:
                size = len(q.tree)
                thr = self.thresholds[i - 1] * (frac if self.scale_threshold else 1.0)
                self._add(q, sp.f_subgoal_to_goal(v), j, thr)  # the cost an edge that passes may have at most, until checked
                if len(q.tree) > size:
                    q.unchecked[size] = (v, thr)
                yield from self._added(q, size)
            return
        retries = self.interp_retries if i == self.node_layer else 0
        for attempt in range(retries + 1):
            if attempt:  # rejected: try half as far along the same line
                here = sp.f_state_to_subgoal(s)
                v, frac = here + (v - here) * 0.5, frac * 0.5
            thr = self.thresholds[i - 1] * (frac if self.scale_threshold else 1.0)
            d, ahead, to_targets = yield from self._check(q, i, j, s, v, g)
            if d >= thr:  # the collision check
                if i == self.node_layer:
                    q.rejected.append(sp.f_subgoal_to_goal(v))
                continue
            if i > self.node_layer:
                yield from self._expand(q, i - 1, v)
            elif frac * gap > 1e-6:  # (a node already on the subgoal adds nothing)
                size = len(q.tree)
                self._add(q, sp.f_subgoal_to_goal(v), j, d)
                if len(q.tree) > size:
                    self._keep_ahead(q, ahead, size)
                yield from self._added(q, size, to_targets)
            return

    def _check(self, q: RRTQuery, i: int, j: int, s: torch.Tensor, v: torch.Tensor, g: torch.Tensor):
        """The collision check of layer i's subgoal v from node j (state s): ``-Q_{i-1}(s, v)``, in the ask
        that also brings what comes next. Above the node layer, the check is the first pass of layer i-1's
        expansion toward v: every node scored toward v at once. At the node layer m, with ``connect``, the
        ask also scores the would-be node by layer m-1 toward this expansion's goal ``g`` (what the next
        step's connect check and tie-break ask of a new node) and toward the join targets (``_targets``:
        the query goal, which joins the tree from the new node when the check passes for it). Returns
        ``(d, ahead, to_targets)``: ahead the new node's ``_Ahead`` (its index still to be set) or None,
        to_targets its distances to the join targets or None (a generator of ``_Ask``). At layer m+1 with
        ``ask_ahead`` and ``connect``, the round also asks what ``_connect`` needs once v itself joins the
        tree (``_ask_join_ahead``).

        ``ask_ahead`` (ours): the same round also asks what the step after a passing check needs, a pass of
        another layer each: above the node layer, every node toward v by each layer below down to m-1 (the
        expansion's nearest-node tie-break and connect check); at the node layer, the would-be node toward
        ``g`` by layer m (the next step's nearest node and its proposal). What a node that joins was asked
        ahead is kept in ``q.ahead``."""
        m, sp = self.node_layer, self.context.spaces
        if i > m:
            # (what the expansion below reads: every layer's scores for a tie-break, m-1's for connect's check)
            below = [(k, v) for k in range(i - 2, m - 2, -1)
                     if self.ask_ahead and (self.tie_tol is not None or (self.connect and k == m - 1 and i - 1 == m))]
            join = self._ask_join_ahead(q, v) if self.ask_ahead and self.connect and i - 1 == m and not self.lazy else None
            d = float((yield from self._scores_many(q, [(i - 1, v), *below], () if join is None else (join,)))[0].d[j])
            if join is not None and join.reply is not None:  # (only the latest check's subgoal can join next; a copy:
                q.joins_ahead = {tuple(v.tolist()): (join.g, join.reply[0].clone())}  # a view keeps the round alive)
            return d, None, None
        if not self.connect:
            return float((yield _Ask(m - 1, s.unsqueeze(0), v.unsqueeze(0)))[0][0]), None, None
        g0 = sp.f_goal_to_subgoal(g) if self.context.agent.goal_in_g(m) else g
        targets = self._targets(q)
        w = sp.f_goal_to_state(sp.f_subgoal_to_goal(v))
        extra = self._asks_ahead(w, g)
        d, a = yield _Ask(m - 1, torch.cat([torch.stack([s, w]), w.expand(len(targets), -1)]),
                          torch.cat([torch.stack([v, g0]), targets]), extra)
        return float(d[0]), [_Ahead((m - 1, tuple(g0.tolist())), -1, d[1], a[1]), *self._aheads(extra)], d[2:]

    def _ask_join_ahead(self, q: RRTQuery, v: torch.Tensor) -> _Ask:
        """``ask_ahead``, layer m+1's check of its subgoal ``v`` (the node layer's goal below): what ``_connect``
        asks once ``v`` joins the tree, layer m-1's distances from ``v``'s node to the join targets."""
        return self._targets_ask(q, self.context.spaces.f_goal_to_state(self._join_node(v)))

    def _joined_ahead(self, q: RRTQuery, g_star: torch.Tensor) -> torch.Tensor | None:
        """The join targets' distances asked ahead for ``g_star``'s node (``_ask_join_ahead``), if the targets
        are still those asked for (``rrt_connect``'s goal tree may have grown since); else None."""
        ahead = q.joins_ahead.pop(tuple(g_star.tolist()), None)
        if ahead is None:
            return None
        t, d = ahead
        now = self._targets(q)
        return d if now.shape == t.shape and bool(torch.equal(now, t)) else None

    def _asks_ahead(self, w: torch.Tensor, g: torch.Tensor) -> tuple[_Ask, ...]:
        """``ask_ahead``: the would-be node's (state ``w``) score toward the node layer's goal ``g``, by that layer."""
        return (_Ask(self.node_layer, w.unsqueeze(0), g.unsqueeze(0)),) if self.ask_ahead else ()

    def _aheads(self, extra: tuple[_Ask, ...]) -> list[_Ahead]:
        """The answered ``_asks_ahead`` as ``_Ahead`` rows (their node still to be set)."""
        return [_Ahead((x.i, tuple(x.g[0].tolist())), -1, x.reply[0][0], x.reply[1][0]) for x in extra]

    def _keep_ahead(self, q: RRTQuery, ahead: list[_Ahead] | None, node: int) -> None:
        """The scores asked ahead for a would-be node, now that it joined as ``node``."""
        for x in ahead or ():  # (copies: a view would keep its round's whole answer alive)
            q.ahead.setdefault(x.key, {})[node] = (x.d.clone(), x.a.clone())

    def _targets(self, q: RRTQuery) -> torch.Tensor:
        """What a node that passes the node layer's check is tested against, as layer m-1's goals ``(T, dim)``:
        the query goal (``rrt_connect``: every goal-tree node)."""
        return self.context.agent.to_layer_goal(self.node_layer - 1, q.goal).unsqueeze(0)

    def _ask_targets(self, q: RRTQuery):
        """Layer m-1's distances ``(T,)`` from the newest node to ``_targets``, in one ask (a generator of ``_Ask``)."""
        d, _ = yield self._targets_ask(q, q.tree.states[-1])
        return d

    def _targets_ask(self, q: RRTQuery, state: torch.Tensor) -> _Ask:
        """Layer m-1 from ``state (dim S)`` to every one of ``_targets``."""
        t = self._targets(q)
        return _Ask(self.node_layer - 1, state.expand(len(t), -1), t)

    def _join_node(self, g_star: torch.Tensor) -> torch.Tensor:
        """The node (in G) that the node layer's goal ``g_star`` becomes when ``connect`` joins it to the tree."""
        return g_star if self.context.agent.goal_in_g(self.node_layer) else self.context.spaces.f_subgoal_to_goal(g_star)

    def _connect(self, q: RRTQuery, j: int, s: torch.Tensor, g_star: torch.Tensor):
        """``connect`` (ours; the seed's code adds a target the layer below deems close): the node
        layer's goal itself joins the tree as a child of node j when the check of the layer below
        passes for it (``-Q_{m-1} < threshold_{m-1}``, unscaled). True if it joined."""
        m = self.node_layer
        g0 = self.context.spaces.f_goal_to_subgoal(g_star) if self.context.agent.goal_in_g(m) else g_star
        d = float((yield from self._scores(q, m - 1, g0)).d[j])
        if d >= self.thresholds[m - 1]:
            return False
        size = len(q.tree)
        self._add(q, self._join_node(g_star), j, d)
        joined = len(q.tree) > size
        to_targets = None
        if joined and q.found < 0 and not self.lazy:  # (no check asked for it; perhaps the top's check did)
            to_targets = self._joined_ahead(q, g_star)
            if to_targets is None:
                to_targets = yield from self._ask_targets(q)
        yield from self._added(q, size, to_targets)
        return joined

    def _select_goal(self, q: RRTQuery, i: int, g: torch.Tensor) -> torch.Tensor:
        """The top layer pursues the query goal with probability ``goal_bias``; a lower layer its
        given subgoal with probability ``1 - random_goal_prob``; otherwise a uniform random goal in
        the layer's goal space (G at the top, V below)."""
        top = i == self.context.agent.k - 1
        keep = self.goal_bias if top else 1.0 - self.random_goal_prob
        if float(torch.rand((), generator=q.rng)) < keep:
            return g
        box = self.context.spaces.goal if top else self.context.spaces.subgoal
        u = torch.rand(box.dim, generator=q.rng).to(box.low.device)
        return box.low + u * (box.high - box.low)

    # Algorithm 3 ----------------------------------------------------------------------------
    def _scores(self, q: RRTQuery, i: int, g: torch.Tensor):
        """Layer i's distances and proposals from every node to ``g`` (a ``_Scores``), new nodes scored in one ask."""
        return (yield from self._scores_many(q, [(i, g)]))[0]

    def _scores_many(self, q: RRTQuery, wanted: list[tuple[int, torch.Tensor]], also: tuple[_Ask, ...] = ()):
        """``_scores`` of several (layer, goal) pairs, the new rows of all in one round (the first pair's ask,
        the others its ``extra``). Rows asked ahead (``q.ahead``) are not asked again. ``also``: asks answered
        in that round if there is one (their ``reply`` stays None if not). Returns the ``_Scores`` in the order
        wanted (a generator of ``_Ask``)."""
        n, todo = len(q.tree), []
        for i, g in wanted:
            key = (i, tuple(g.tolist()))
            sc = q.scores.get(key)
            have = 0 if sc is None else len(sc.d)
            pre = q.ahead.get(key, {})
            rows = [c for c in range(have, n) if c not in pre]
            todo.append((key, sc, have, rows, _Ask(i, q.tree.states[rows], g.expand(len(rows), -1)) if rows else None))
        asks = [t[4] for t in todo if t[4] is not None]
        if asks:
            asks[0].extra = (*asks[1:], *also)
            asks[0].reply = yield asks[0]
        out = []
        for key, sc, have, rows, ask in todo:
            if have < n:
                pre = q.ahead.pop(key, {})  # (rows of nodes scored before are stale: dropped too)
                if len(rows) == n - have:
                    d, a = ask.reply
                else:  # rows asked ahead, with their node's check: the others from this ask, all in tree order
                    d0, a0 = next(iter(pre.values()))
                    d = torch.empty(n - have, device=d0.device, dtype=d0.dtype)
                    a = torch.empty(n - have, *a0.shape, device=a0.device, dtype=a0.dtype)
                    if rows:
                        idx = torch.tensor(rows, device=d.device) - have
                        d[idx], a[idx] = ask.reply
                    for c in range(have, n):
                        if c in pre:
                            d[c - have], a[c - have] = pre[c]
                sc = _Scores(d, a) if sc is None else _Scores(torch.cat([sc.d, d]), torch.cat([sc.a, a]))
            q.scores.pop(key, None)
            q.scores[key] = sc  # most recently used last
            if len(q.scores) > _CACHED_GOALS:
                q.scores.pop(next(iter(q.scores)))
            out.append(sc)
        return out

    def _nearest(self, q: RRTQuery, i: int, g_star: torch.Tensor, blocked: set[int] | None = None):
        """Algorithm 3 on cached scores (``_scores``). ``tie_tol``: nodes within it of the best are
        told apart by the layers below (as ``LearnedDistance.nearest``); None: the first of the
        nearest (Algorithm 3's loop). ``blocked`` nodes are never picked."""
        d = (yield from self._scores(q, i, g_star)).d
        if blocked or q.dead:
            d = d.clone()
            d[list((blocked or set()) | q.dead)] = float("inf")
        if self.tie_tol is None:
            j = int(torch.argmin(d))
            return j, q.tree.states[j]
        top_plain = i == self.context.agent.k - 1 and g_star is q.goal and self.tie_tol <= 1e-4
        tol = 1e-4 if top_plain else self.tie_tol
        cand = torch.nonzero(d <= d.min() + tol).reshape(-1)
        g = g_star
        for lower in () if top_plain else range(i - 1, -1, -1):  # (the query goal at the top, plain: the newest)
            if len(cand) <= 1:
                break
            if self.context.agent.goal_in_g(lower + 1):
                g = self.context.spaces.f_goal_to_subgoal(g)
            dl = (yield from self._scores(q, lower, g)).d[cand]
            cand = cand[dl <= dl.min() + tol]
        j = int(cand[-1])  # remaining ties: the newest node
        return j, q.tree.states[j]

    # Algorithm 4 ----------------------------------------------------------------------------
    def _propose(self, i: int, s: torch.Tensor, g_star: torch.Tensor, v: torch.Tensor | None = None) -> tuple[torch.Tensor, float, float]:
        """Layer i's subgoal from ``s`` toward ``g_star``; at the node layer interpolated to at most
        ``interp_dist`` (in goal space) from ``f_{S->V}(s)``. Returns the subgoal, the fraction
        (1 above the node layer) that scales the threshold of the layer below it, and the full proposal's
        distance in G from the node (inf above the node layer)."""
        sp = self.context.spaces
        if v is None:
            v = self.dist.pi(i, s.unsqueeze(0), g_star.unsqueeze(0))[0]
        if i != self.node_layer:
            return v, 1.0, float("inf")
        here = sp.f_state_to_subgoal(s)
        gap = float((sp.f_subgoal_to_goal(v) - sp.f_subgoal_to_goal(here)).norm())
        frac = min(1.0, self.interp_dist / gap) if gap > 0 and self.interp_dist is not None else 1.0
        if self.interp_frac is not None:  # the seed's code: a fixed part of the way (a third)
            frac = min(frac, self.interp_frac)
        return here + (v - here) * frac, frac, gap

    # tree growth -----------------------------------------------------------------------------
    def _add(self, q: RRTQuery, node: torch.Tensor, parent: int, edge_cost: float) -> None:
        sp = self.context.spaces
        same = (q.tree.nodes - node).abs().amax(-1) < 1e-4
        if bool((same & self._alive(q) if q.dead else same).any()):
            return  # already in the tree (a dead copy does not count)
        if self._off_support(node):
            q.rejected.append(node)  # nowhere near where the agent has been (e.g. pressed against a wall)
            return
        state = sp.f_goal_to_state(node)
        if self.rewire:
            parent, edge_cost = self._best_parent(q.tree, state, node, parent, edge_cost)
        j = q.tree.add(node, state, parent, edge_cost)
        if self.rewire:
            self._rewire(q.tree, j)
        if bool(reached(node, q.goal, sp.goal_threshold)):
            q.found = j

    def _added(self, q: RRTQuery, size: int, to_targets: torch.Tensor | None = None):
        """After ``_add`` (the tree had ``size`` nodes): the goal connection (``connect``). ``to_targets``: layer
        m-1's distances from a node that passed the check to ``_targets`` (asked with the check); where the
        check passes for the query goal too (``-Q_{m-1} < threshold_{m-1}``, unscaled, as ``_connect``), the
        goal joins as its child. None (a lazy node, a joined goal): nothing (a generator of ``_Ask``;
        ``rrt_connect`` joins the goal tree instead)."""
        if to_targets is None or len(q.tree) == size or q.found >= 0:
            return
        d = float(to_targets[0])
        if d < self.thresholds[self.node_layer - 1]:
            self._add(q, q.goal, len(q.tree) - 1, d)
        yield from ()

    def _off_support(self, node: torch.Tensor) -> bool:
        """``support_radius``: ``node`` lies farther than it from every place the agent has been."""
        return self._support is not None and float((self._support - node).norm(dim=-1).min()) > self.support_radius

    def _best_parent(self, tree: Tree, state, node, parent, edge_cost) -> tuple[int, float]:
        """RRT*: among the nodes that reach ``node`` (layer 0's unscaled check), the cheapest parent."""
        v = self.context.spaces.f_goal_to_subgoal(node)
        d = self.dist.to_many(0, tree.states, v)
        total = torch.where(d < self.thresholds[0], tree.costs() + d, torch.full_like(d, float("inf")))
        best = int(torch.argmin(total))
        if bool(torch.isfinite(total[best])):
            return best, float(d[best])
        return parent, edge_cost

    def _rewire(self, tree: Tree, j: int) -> None:
        """RRT*: nodes that the new node ``j`` reaches more cheaply than their current path take ``j`` as parent."""
        sp = self.context.spaces
        goals = sp.f_goal_to_subgoal(tree.nodes)
        d = self.dist.from_one(0, tree.states[j], goals)
        cost = tree.costs()
        better = (d < self.thresholds[0]) & (cost[j] + d < cost - 1e-6)
        better[j] = False
        better[0] = False
        for n in torch.nonzero(better).reshape(-1).tolist():
            tree.set_parent(n, j, float(d[n]))

    # smoothing -------------------------------------------------------------------------------
    def _shortcut(self, points: torch.Tensor) -> torch.Tensor:
        """Greedy shortcut: from each kept point jump to the farthest later point that
        ``smooth_layer`` deems reachable (``-Q < threshold``); one batched check per kept point."""
        sp, m, agent = self.context.spaces, self.smooth_layer, self.context.agent
        thr = self.smooth_threshold or (self.thresholds[m] if m < agent.k - 1 else agent.H - 0.5)
        states = sp.f_goal_to_state(points)
        goals = agent.to_layer_goal(m, points)
        keep, i, last = [0], 0, points.shape[0] - 1
        while i < last:
            later = goals[i + 1 :]
            d = self.dist.from_one(m, states[i], later)
            ok = torch.nonzero(d < thr).reshape(-1)
            i = i + 1 + (int(ok.max()) if len(ok) else 0)
            keep.append(i)
        return points[keep]
