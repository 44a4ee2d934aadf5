"""A roadmap from the replay buffer, as "Search on the Replay Buffer" (Eysenbach et al. 2019) builds it.

``n_nodes`` states are drawn from a layer's replay buffer (with the solve's ``rng``); the distance
between two of them is the number of the layer's actions to go, ``1 - Q_i(s_u, v_w, pi_i(s_u, v_w))``
(pessimistic: the largest over a critic ensemble; HAC's Q is 0 on the action that reaches, so the
``1`` makes every hop cost at least one action and a path of zero-cost hops impossible); an edge
joins them when it is below ``max_dist``. The roadmap is
built inside ``solve`` under its budget, a chunk of distance rows an iteration: a solve whose
budget ends first returns FAILED and the next solve goes on building. It stays across queries
until the buffer is written to again. Its shortest paths are not computed all-pairs (scipy's
Dijkstra from all 1000 nodes of a dense roadmap took 2.0 s, two thirds of the build): each batch of
queries runs one Dijkstra per goal over the reversed roadmap (scipy, from a node standing for the
goal, its edges the nodes' distances to it), which gives every node's cost to the goal and its next
node on the way.

``prune_by_reach`` (ours): the critic is asked only about pairs that the env's own speed limit lets
be an edge. An edge (``1 - Q`` below ``max_dist``) counts at most ``ceil(max_dist) - 1`` of the layer's
actions (undiscounted; a discounted critic's ``-Q`` fits more actions below it, ``distance.actions_within``),
which move the state at most that many times what one action reaches
(``spaces.subgoal_reach(H^i)``, per dimension of the layer's goals), and then the goal threshold;
a pair farther apart on any dimension reads ``inf`` without a pass. A perfect critic gives those
pairs no edge anyway, so the roadmap is the same for it; a learned one loses only edges no agent
could follow in that many actions. On a maze much larger than that reach most pairs go (the 55x55
FourRooms, the ant); on the 11x11 FourRooms 36% of a 1000-node roadmap's pairs are left.

``layer=auto`` (ours, the default in ``conf/planner/prm.yaml``): the lowest layer's roadmap, unless it does
not hold together (fewer than ``connected`` of its nodes in its largest strongly connected component: on
the oracle's 55x55 FourRooms layer 0's sparsified roadmap fell into 16 pieces, the largest 71% of it);
then the next layer's (``_build``).

A query connects the start and the goal to the roadmap with the same distance. During execution
the waypoint is re-chosen in closed loop (``select_waypoint``): from the current state, the node
``w`` in reach minimising ``d(s, w) + path(w, goal)``, or the goal itself once it is in reach.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import torch
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra, shortest_path

from envs import keys
from envs.spaces import reached
from planners.base import Budget, BudgetClock, Planner, PlannerData, PlanResult, PlanStats, Status
from planners.distance import LearnedDistance

_PAIRS_PER_PASS = 4096  # closed-loop waypoint choice: (state, node) pairs per batched pass


class BufferPRM(Planner):
    name = "prm"
    closed_loop = True

    def __init__(self, n_nodes: int = 1000, max_dist: float = 3.0, layer: int | str = 0, ensemble_reduce: str = "min",
                 pairs_per_iteration: int = 65_536, sparsify: float | None = None, sparsify_chunk: int = 128,
                 prune_by_reach: bool = False, connected: float = 0.95):
        super().__init__()
        if isinstance(layer, str) and layer != "auto":
            raise ValueError(f"prm layer must be a layer index or 'auto' (the lowest layer whose roadmap holds together), got {layer!r}")
        if not 0.0 < connected <= 1.0:
            raise ValueError(f"connected must be in (0, 1] (the share of the roadmap's nodes in its largest strongly connected "
                             f"component that layer=auto accepts), got {connected}")
        self.auto, self.connected = layer == "auto", connected
        self.prune_by_reach = prune_by_reach
        if sparsify is not None and not 1.0 <= sparsify < max_dist:
            raise ValueError(f"sparsify must be null or in [1, max_dist={max_dist}) (actions to go, both ways), got {sparsify}: "
                             "set planner.sparsify below max_dist, or null")
        if sparsify_chunk < 1:
            raise ValueError(f"sparsify_chunk must be >= 1, got {sparsify_chunk}")
        self.sparsify, self.sparsify_chunk = sparsify, sparsify_chunk
        if n_nodes < 2:
            raise ValueError(f"n_nodes must be >= 2, got {n_nodes}")
        if max_dist <= 0:
            raise ValueError(f"max_dist must be > 0 (in the layer's steps), got {max_dist}")
        if pairs_per_iteration < 1:
            raise ValueError(f"pairs_per_iteration must be >= 1, got {pairs_per_iteration}")
        self.n_nodes, self.max_dist, self.layer, self.ensemble_reduce = n_nodes, max_dist, 0 if self.auto else layer, ensemble_reduce
        self.pairs_per_iteration = pairs_per_iteration
        self._roadmap = None

    def setup(self, context) -> BufferPRM:
        super().setup(context)
        self._layers = [L for L in range(context.agent.k) if getattr(context.agent.layers[L], "buffer", None) is not None]
        if self.auto:
            if not self._layers:
                raise ValueError("prm layer=auto: no layer has a replay buffer to build a roadmap from")
            self.layer = self._layers[0]
        if self.layer < 0:  # counted from the top, as a Python index (-1: the top layer)
            self.layer += context.agent.k
        if not 0 <= self.layer < context.agent.k:
            raise ValueError(f"prm layer must be in [0, {context.agent.k - 1}] or auto, got {self.layer}")
        if self.layer not in self._layers:
            raise ValueError(f"layer {self.layer} has no replay buffer to build a roadmap from")
        self.dist = LearnedDistance(context.agent, self.ensemble_reduce)
        self._use_layer(self.layer)
        return self

    def _use_layer(self, layer: int) -> None:
        """Build on ``layer`` from now on (its buffer, distance and reach)."""
        self.layer, self._roadmap = layer, None
        self._bound = self._reach_bound() if self.prune_by_reach else None

    def _reach_bound(self) -> torch.Tensor:
        """``(dim goal_layer,)``: how far apart, per dimension of the layer's goals, two states can lie
        and still be fewer than ``max_dist`` of the layer's actions apart: an edge's ``1 - Q`` below
        ``max_dist`` is ``-Q`` below ``max_dist - 1``: undiscounted, at most ``ceil(max_dist) - 1`` actions,
        each moving at most one reach (``LearnedDistance.reach_bound``)."""
        return self.dist.reach_bound(self.layer, self.max_dist - 1.0)

    def _pair_steps(self, states: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """``S[u, w]``: layer actions from ``states[u]`` to the layer goal ``goals[w]`` (``(M, N)``), the
        critic asked only where ``prune_by_reach`` lets the pair be an edge (``inf`` elsewhere); exact below
        ``max_dist`` (an edge), elsewhere ``>= max_dist``: a pessimistic critic ensemble skips its other
        critics on a pair the first already puts at or past it (``HACLayer.Q``'s ``cap``)."""
        L, cap = self.layer, self._cap
        if self._bound is None:
            return self._steps(self.dist.pairwise(L, states, goals, cap))
        u, w = torch.nonzero(self.dist.within(L, states.unsqueeze(1), goals.unsqueeze(0), self._bound), as_tuple=True)
        out = torch.full((states.shape[0], goals.shape[0]), float("inf"), device=states.device)
        if len(u):
            out[u, w] = self._steps(self.dist(L, states[u], goals[w], cap))
        return out

    def clear(self) -> None:
        self._roadmap = None
        self.clear_query()

    @property
    def _buffer(self):
        return self.context.agent.layers[self.layer].buffer

    def _targets(self, g: torch.Tensor) -> torch.Tensor:
        """Goals in G as the layer's goals."""
        return self.context.agent.to_layer_goal(self.layer, g)

    def prepare(self, rng: torch.Generator) -> float:
        """Build the whole roadmap now (PRM's learning phase), so queries pay only for connecting to it."""
        t0 = time.perf_counter()
        self._build(BudgetClock(Budget(max_time=None, max_iterations=sys.maxsize)), rng)
        return time.perf_counter() - t0

    def _build(self, clock: BudgetClock, rng: torch.Generator) -> bool:
        """Build (or go on building) the roadmap within ``clock``; True once it is complete.

        ``layer=auto`` (ours): the roadmap of the lowest layer with a buffer, unless fewer than ``connected`` of
        its nodes lie in its largest strongly connected component (a layer whose reach is short for the
        maze, or a roadmap thinned by ``sparsify`` until it falls apart); then the next layer's, up to the top.
        A layer whose buffer holds fewer than 2 states is passed over, and the last roadmap kept if none is left.
        When the current roadmap's buffer was written to, the layer is chosen again from the lowest."""
        if self.auto and not self._current():
            self._use_layer(next((L for L in self._layers if self._usable(L)), self._layers[0]))
        while True:
            if not self._build_layer(clock, rng):
                return False
            up = [L for L in self._layers if L > self.layer and self._usable(L)]
            if not self.auto or self._roadmap["connected"] >= self.connected or not up:
                return True
            self._use_layer(up[0])

    def _usable(self, layer: int) -> bool:
        return len(self.context.agent.layers[layer].buffer) >= 2

    def _current(self) -> bool:
        """A roadmap (complete or not) exists for the current layer's buffer as it is now."""
        buf = self._buffer
        return self._roadmap is not None and self._roadmap["version"] == (id(buf), buf.write_count)

    def _build_layer(self, clock: BudgetClock, rng: torch.Generator) -> bool:
        """``_build`` on the current layer."""
        buf = self._buffer
        version = (id(buf), buf.write_count)
        rm = self._roadmap
        if rm is None or rm["version"] != version:
            n_avail = len(buf)
            if n_avail < 2:
                raise ValueError(f"layer {self.layer}'s replay buffer holds {n_avail} transitions (a roadmap needs >= 2): train "
                                 "first, with train.save_buffers=true (a checkpoint saved without it holds no buffers)")
            n = min(self.n_nodes, n_avail)
            idx = torch.randperm(n_avail, generator=rng)[:n]
            states = buf.storage[idx][keys.T_STATE].to(self.context.device)
            rm = self._roadmap = {"version": version, "states": states, "nodes": self.context.spaces.f_state_to_goal(states),
                                  "D": torch.empty(n, n, device=self.context.device), "rows": 0, "graph": None}
            if self.sparsify is not None:  # candidates, of which the kept ones become the nodes
                rm.update(cand_states=rm.pop("states"), cand_nodes=rm.pop("nodes"), D=torch.empty(0, 0, device=self.context.device),
                          kept=torch.zeros(0, dtype=torch.long, device=self.context.device))
        if self.sparsify is not None:
            if not self._build_sparse(rm, clock):
                return False
        else:
            n = rm["states"].shape[0]
            targets, step = self._targets(rm["nodes"]), max(1, self.pairs_per_iteration // n)
            while rm["rows"] < n:
                if clock.exhausted():
                    return False
                clock.tick()
                r0, r1 = rm["rows"], min(n, rm["rows"] + step)
                rm["D"][r0:r1] = self._pair_steps(rm["states"][r0:r1], targets)
                rm["rows"] = r1
        if rm["graph"] is None:
            D = rm.pop("D")
            W = torch.where(D < self.max_dist, D, torch.zeros_like(D)).cpu().numpy().astype(np.float64)
            np.fill_diagonal(W, 0.0)  # (every cost is >= 1 action: a 0 is no edge)
            graph = csr_matrix(W)
            _, component = connected_components(graph, directed=True, connection="strong")
            rm.update(edges=torch.nonzero(torch.as_tensor(W) > 0), graph=graph, reversed=graph.T.tocsr(),
                      connected=float(np.bincount(component).max()) / W.shape[0])
        return True

    def roadmap_costs(self) -> torch.Tensor:
        """All-pairs shortest-path costs over the built roadmap ``(N, N)`` (actions; inf: no path), for
        inspection and tests: queries never need them all."""
        return torch.as_tensor(shortest_path(self._roadmap["graph"], method="D", directed=True), dtype=torch.float32)

    def _to_goals(self, d_goal: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """``d_goal (N, B)``: each node's actions to each of B goals (masked: inf where no edge). Returns
        every node's cost to each goal through the roadmap ``(B, N)`` and its next node on that path
        ``(B, N)`` (``N + b``: goal b itself; < 0: none), from one Dijkstra per goal over the reversed
        roadmap with a node ``N + b`` standing for goal b."""
        rev = self._roadmap["reversed"]
        N, B = d_goal.shape
        dg = d_goal.double().cpu().numpy()
        b_idx, n_idx = np.nonzero(np.isfinite(dg.T))  # goal-major: the goals' rows appended to the reversed roadmap's
        indptr = np.concatenate([rev.indptr, rev.indptr[-1] + np.cumsum(np.bincount(b_idx, minlength=B))])
        graph = csr_matrix((np.concatenate([rev.data, dg[n_idx, b_idx]]), np.concatenate([rev.indices, n_idx]), indptr),
                           shape=(N + B, N + B))
        cost, nxt = dijkstra(graph, directed=True, indices=np.arange(N, N + B), return_predecessors=True)
        return cost[:, :N], nxt[:, :N]

    def _build_sparse(self, rm: dict, clock: BudgetClock) -> bool:
        """``sparsify`` (ours, after Sparse Graphical Memory): candidates join in chunks; one joins only if
        no node already in the roadmap is within ``sparsify`` actions of it both ways (interchangeable
        under the critic: the same places reach it and it reaches the same places). A chunk costs one
        batched pass each way against the kept nodes and one within the chunk, and the kept nodes'
        distances come from those passes: no full ``n x n`` pass. True once every candidate is seen."""
        tau, n = self.sparsify, rm["cand_states"].shape[0]
        while rm["rows"] < n:
            if clock.exhausted():
                return False
            clock.tick()
            r0, r1 = rm["rows"], min(n, rm["rows"] + self.sparsify_chunk)
            cs, ct = rm["cand_states"][r0:r1], self._targets(rm["cand_nodes"][r0:r1])
            kept = rm["kept"]
            ks, kt = rm["cand_states"][kept], self._targets(rm["cand_nodes"][kept])
            out = self._pair_steps(cs, kt)  # (c, m): candidate -> kept node
            inn = self._pair_steps(ks, ct)  # (m, c): kept node -> candidate
            cc = self._pair_steps(cs, ct)  # (c, c)
            covered = ((out <= tau) & (inn.T <= tau)).any(-1) if len(kept) else torch.zeros(r1 - r0, dtype=torch.bool, device=cs.device)
            mutual = (cc <= tau) & (cc.T <= tau)
            new: list[int] = []
            for x in range(r1 - r0):  # greedy within the chunk, in draw order
                if not bool(covered[x]) and not (new and bool(mutual[x, new].any())):
                    new.append(x)
            sel = torch.tensor(new, dtype=torch.long, device=kept.device)
            m = len(kept)
            D = torch.empty(m + len(new), m + len(new), device=rm["D"].device)
            D[:m, :m] = rm["D"]
            D[:m, m:] = inn[:, sel]
            D[m:, :m] = out[sel]
            D[m:, m:] = cc[sel][:, sel]
            rm["D"], rm["kept"], rm["rows"] = D, torch.cat([kept, sel + r0]), r1
        if "states" not in rm:
            rm["states"], rm["nodes"] = rm["cand_states"][rm["kept"]], rm["cand_nodes"][rm["kept"]]
        return True

    def planner_data(self) -> PlannerData:
        if self._roadmap is None or self._roadmap["graph"] is None:
            return super().planner_data()
        return PlannerData(self._roadmap["nodes"].clone(), self._roadmap["edges"].clone())

    def _steps(self, d: torch.Tensor) -> torch.Tensor:
        """-Q -> actions to go (the reaching action included)."""
        return d + 1.0

    @property
    def _cap(self) -> float:
        """The distance (``-Q``) below which a pass must be exact: an edge's steps ``1 - Q`` are below ``max_dist``
        (``LearnedDistance``'s ``cap``; what is masked as no edge may read anything at or past it)."""
        return self.max_dist - 1.0

    def _masked(self, d: torch.Tensor) -> torch.Tensor:
        return torch.where(d < self.max_dist, d, torch.full_like(d, float("inf")))

    def solve(self, start, goal, *, budget: Budget, rng: torch.Generator) -> PlanResult:
        return self.solve_many(torch.as_tensor(start).reshape(1, -1), torch.as_tensor(goal).reshape(1, -1),
                               budget=budget, rng=rng)[0]

    def solve_many(self, starts, goals, *, budget: Budget, rng: torch.Generator, each=None) -> list[PlanResult]:
        """B queries against one roadmap: one batched pass for every start -> node, node -> goal and
        start -> goal distance, then each query's shortest path. A solve's wall time and evaluations
        are the batch's, shared equally."""
        queries = [self._check_query(s, g) for s, g in zip(starts, goals)]
        t0 = time.perf_counter()
        self.dist.reset_stats()
        clock = BudgetClock(budget)
        # layer=auto: the roadmap is built whole at the first solve, its time counted there (a plan's layer, which the
        # executor holds every plan of a batch and every re-plan to, is known only once the roadmap is complete)
        build = BudgetClock(Budget(max_time=None, max_iterations=sys.maxsize)) if self.auto else clock
        if not self._build(build, rng):  # the budget ended first: no plan yet, the roadmap waits half-built
            rm, stats = self._roadmap, self.dist.stats
            stats.iterations, stats.nodes = clock.iterations, len(rm["kept"]) if "kept" in rm else rm["rows"]
            stats.wall_time = time.perf_counter() - t0
            plans = [PlanResult(Status.FAILED, g.unsqueeze(0), self.layer, float("inf"), _share(stats, len(queries)),
                                {"goal": g, "to_goal": None}) for _, g in queries]
        else:
            clock.tick()  # the queries themselves
            rm, L = self._roadmap, self.layer
            st, gl = torch.stack([q[0] for q in queries]), torch.stack([q[1] for q in queries])
            d_start = self._masked(self._steps(self.dist.pairwise(L, st, self._targets(rm["nodes"]), self._cap)))  # (B, N)
            to_goal_raw = self._steps(self.dist.pairwise(L, rm["states"], self._targets(gl)))  # (N, B): node -> goal
            direct = self._steps(self.dist(L, st, self._targets(gl)))  # (B,)
            stats = self.dist.stats
            stats.nodes, stats.iterations = rm["nodes"].shape[0], clock.iterations
            cost, nxt = self._to_goals(self._masked(to_goal_raw))
            plans = [self._answer(g, d_start[b], to_goal_raw[:, b], float(direct[b]), cost[b], nxt[b]) for b, (_, g) in enumerate(queries)]
            stats.wall_time = time.perf_counter() - t0
            for p in plans:
                p.stats = _share(stats, len(plans))
        if each is not None:
            for b, p in enumerate(plans):
                each(b, p)
        return plans

    def _answer(self, goal, d_start: torch.Tensor, d_goal_raw: torch.Tensor, direct: float, cost_to_goal: np.ndarray,
                nxt: np.ndarray) -> PlanResult:
        """One query's plan from its distances: start -> nodes ``(N,)`` (masked), nodes -> goal ``(N,)``
        (in actions, unmasked), start -> goal, and (``_to_goals``) each node's cost to the goal through
        the roadmap and its next node on the way."""
        rm, L = self._roadmap, self.layer
        to_goal = torch.as_tensor(cost_to_goal, dtype=d_start.dtype, device=d_start.device)  # (N,): node ~> goal
        total = d_start + to_goal
        first = int(torch.argmin(total))
        query = {"goal": goal, "to_goal": to_goal}
        if direct < self.max_dist and direct <= float(total[first]):
            status, waypoints, cost = Status.EXACT, goal.unsqueeze(0), direct
        elif bool(torch.isfinite(total[first])):
            path, n = [first], len(nxt)
            while nxt[path[-1]] < n:  # along the next nodes until the one whose next is the goal
                path.append(int(nxt[path[-1]]))
                if path[-1] < 0 or len(path) > n:
                    raise RuntimeError("roadmap path broken")
            status, waypoints, cost = Status.EXACT, torch.cat([rm["nodes"][path], goal.unsqueeze(0)]), float(total[first])
        elif bool(torch.isfinite(d_start).any()):
            # the goal is not connected: go to the connected node the layer deems closest to it
            first = int(torch.argmin(d_start))
            reach_cost, pred = dijkstra(rm["graph"], directed=True, indices=first, return_predecessors=True)
            reach = torch.as_tensor(np.isfinite(reach_cost), device=d_goal_raw.device)
            last = int(torch.argmin(torch.where(reach, d_goal_raw, torch.full_like(d_goal_raw, float("inf")))))
            path = [last]
            while path[-1] != first:
                path.append(int(pred[path[-1]]))
                if path[-1] < 0:
                    raise RuntimeError("roadmap path broken")
            path = path[::-1]
            status, waypoints, cost = Status.APPROXIMATE, torch.cat([rm["nodes"][path], goal.unsqueeze(0)]), float("inf")
        else:
            status, waypoints, cost = Status.FAILED, goal.unsqueeze(0), float("inf")
        return PlanResult(status, waypoints, L, cost, PlanStats(), query)

    def select_waypoints(self, states: torch.Tensor, plans: list[PlanResult]) -> torch.Tensor:
        """``select_waypoint`` for B episodes, batched over (state, node) pairs: groups of episodes of
        up to ``_PAIRS_PER_PASS`` pairs a pass (bigger passes were slower here), one at a time for one."""
        if len(plans) == 1:
            return self.select_waypoint(states[0], plans[0]).unsqueeze(0)
        n = self._roadmap["nodes"].shape[0] if self._roadmap is not None and self._roadmap.get("graph") is not None else 1
        per = max(1, _PAIRS_PER_PASS // n)
        if len(plans) > per:
            return torch.cat([self.select_waypoints(states[i : i + per], plans[i : i + per]) for i in range(0, len(plans), per)])
        rm, L = self._roadmap, self.layer
        goals = torch.stack([p.query["goal"] for p in plans])
        live = [k for k, p in enumerate(plans) if p.query.get("to_goal") is not None]
        out = goals.clone()  # no roadmap yet, or the goal in reach: the goal
        if not live:
            return out
        agent, targets = self.context.agent, self._targets(rm["nodes"])
        st, gl = states[live], goals[live]
        d_goal = self._steps(self.dist(L, st, self._targets(gl)))
        d = self._masked(self._steps(self.dist.pairwise(L, st, targets, self._cap)))  # (b, N)
        here = reached(agent.achieved(L, st).unsqueeze(1), targets.unsqueeze(0), agent.goal_threshold(L))
        d = torch.where(here, torch.full_like(d, float("inf")), d)
        total = d + torch.stack([plans[k].query["to_goal"] for k in live])
        j = torch.argmin(total, dim=-1)
        first = torch.stack([plans[k].waypoints[0] for k in live])
        best = torch.where(torch.isfinite(total.gather(1, j.unsqueeze(1))), rm["nodes"][j], first)
        out[live] = torch.where((d_goal < self.max_dist).unsqueeze(-1), gl, best)
        return out

    def select_waypoint(self, state: torch.Tensor, plan: PlanResult) -> torch.Tensor:
        """Closed-loop choice from ``state``: the goal if in reach, else the node in reach that
        minimises ``d(state, w) + path(w, goal)``; the next planned waypoint if none is in reach."""
        rm, L, goal = self._roadmap, self.layer, plan.query["goal"]
        if plan.query.get("to_goal") is None:  # no roadmap yet (the budget ended while building it)
            return goal
        d_goal = float(self._steps(self.dist(L, state.unsqueeze(0), self._targets(goal).unsqueeze(0)))[0])
        if d_goal < self.max_dist:
            return goal
        agent, targets = self.context.agent, self._targets(rm["nodes"])
        d = self._masked(self._steps(self.dist.from_one(L, state, targets, self._cap)))
        here = reached(agent.achieved(L, state).unsqueeze(0), targets, agent.goal_threshold(L))
        d = torch.where(here, torch.full_like(d, float("inf")), d)  # passed already: never pick where we stand
        total = d + plan.query["to_goal"]
        j = int(torch.argmin(total))
        if not bool(torch.isfinite(total[j])):
            return plan.waypoints[0]
        return rm["nodes"][j]


def _share(stats: PlanStats, n: int) -> PlanStats:
    """One of ``n`` queries' part of a batched solve's cost: its wall time and evaluations shared equally, the
    passes (each served every query) and the roadmap's size as they are."""
    return PlanStats(wall_time=stats.wall_time / n, q_evals=stats.q_evals // n, pi_evals=stats.pi_evals // n,
                     passes=stats.passes, nodes=stats.nodes, iterations=stats.iterations)
