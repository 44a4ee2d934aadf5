"""HAC-RRT-Connect (ours, after Kuffner and LaValle's RRT-Connect): HAC-RRT's tree from the start plus a
second tree grown from the goal, with the same learned reachability checks.

The start tree grows exactly as in ``planners.rrt`` (Algorithms 1-4). The goal tree holds points from
which the goal can be reached: each round it grows toward the start tree's newest node, by the node
layer's policy from the goal-tree node nearest it (the subgoal on the way from that node toward the
start tree), kept only if the layer below deems the goal-tree node reachable *from* it
(``-Q_{m-1}(x, b) < threshold_{m-1}``: the check in the direction the agent will walk). The trees are
joined when a start-tree node reaches a goal-tree node by the same check: every new node of either
tree is tested against the other tree in one batched pass. The plan is the start tree's path to the
joining node, then the goal tree's chain down to the goal.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from planners.base import Budget
from planners.rrt import HACRRT, RRTQuery, _Ask
from planners.tree import Tree


@dataclass
class ConnectQuery(RRTQuery):
    goal_tree: Tree | None = None  # root: the query goal; a node's parent is the node it reaches
    link: tuple[int, int] = (-1, -1)  # (start-tree node, goal-tree node) that joined the trees
    link_cost: float = 0.0
    failed_target: int = -1  # start-tree size when growing toward its newest node last added nothing


class HACRRTConnect(HACRRT):
    name = "rrt_connect"

    def new_query(self, start: torch.Tensor, goal: torch.Tensor, budget: Budget, rng: torch.Generator) -> ConnectQuery:
        base = super().new_query(start, goal, budget, rng)
        sp = self.context.spaces
        q = ConnectQuery(base.goal, base.rng, base.clock, base.tree)
        q.goal_tree = Tree(sp.goal.dim, sp.state.dim, self.context.device)
        q.goal_tree.add(goal, sp.f_goal_to_state(goal), -1, 0.0)
        return q

    def _size(self, q: ConnectQuery) -> int:
        return len(q.tree) + len(q.goal_tree)

    def _stop(self, q: ConnectQuery) -> bool:
        return q.found >= 0 or self._size(q) >= self.max_nodes or q.clock.exhausted()

    def _iterate(self, q: ConnectQuery):
        yield from super()._iterate(q)
        for _ in range(self.n_steps):
            if self._stop(q):
                return
            q.clock.tick()
            yield from self._grow_goal_tree(q)

    # the checks, in the node layer's terms -------------------------------------------------------
    def _goals(self, layer: int, nodes: torch.Tensor) -> torch.Tensor:
        return self.context.agent.to_layer_goal(layer, nodes)

    def _reaches(self, states: torch.Tensor, targets: torch.Tensor):
        """``-Q_{m-1}`` from every state to every target node (G), ``(len(states), len(targets))`` (one ask)."""
        m = self.node_layer
        goals = self._goals(m - 1, targets)
        M, N = states.shape[0], goals.shape[0]
        d, _ = yield _Ask(m - 1, states.unsqueeze(1).expand(-1, N, -1).reshape(M * N, -1),
                          goals.unsqueeze(0).expand(M, -1, -1).reshape(M * N, -1))
        return d.reshape(M, N)

    def _targets(self, q: ConnectQuery) -> torch.Tensor:
        return self._goals(self.node_layer - 1, q.goal_tree.nodes)

    def _added(self, q: ConnectQuery, size: int, to_targets: torch.Tensor | None = None):
        if len(q.tree) > size and q.found < 0:  # a new start-tree node: does it reach the goal tree? (asked with its check)
            d = to_targets if to_targets is not None else (yield from self._ask_targets(q))
            self._join(q, len(q.tree) - 1, d, along_goal_tree=True)

    def _join(self, q: ConnectQuery, j: int, d: torch.Tensor, along_goal_tree: bool) -> None:
        """Join at the best pair under the check: ``d`` holds the distances from start-tree node
        ``j`` to every goal-tree node (``along_goal_tree``) or from every start-tree node to goal-tree
        node ``j``."""
        ok = d < self.thresholds[self.node_layer - 1]
        if not along_goal_tree and q.dead:  # a start-tree node killed by a failed lazy check joins nothing
            ok = ok & self._alive(q)
        if not bool(ok.any()):
            return
        rest = q.goal_tree.costs() if along_goal_tree else q.tree.costs()
        best = int(torch.argmin(torch.where(ok, d + rest, torch.full_like(d, float("inf")))))
        q.link = (j, best) if along_goal_tree else (best, j)
        q.link_cost = float(d[best])
        q.found = q.link[0]

    def _grow_goal_tree(self, q: ConnectQuery):
        """One step of the goal tree toward the start tree's newest node (or, with probability
        ``random_goal_prob``, a uniform random point of G)."""
        sp, m = self.context.spaces, self.node_layer
        gt = q.goal_tree
        newest = len(q.tree) - 1
        while newest in q.dead:  # (a lazy check's kill: the newest live node)
            newest -= 1
        target = q.tree.nodes[newest]
        # a random point instead when asked to, or when the last try toward this same newest node added nothing
        # (the same node and target would give the same proposal again)
        toward_newest = not (float(torch.rand((), generator=q.rng)) < self.random_goal_prob or q.failed_target == len(q.tree))
        if not toward_newest:
            box = sp.goal
            target = box.low + torch.rand(box.dim, generator=q.rng).to(box.low.device) * (box.high - box.low)
        g_m = self._goals(m, target.unsqueeze(0))[0]
        d, a = yield _Ask(m, gt.states, g_m.expand(len(gt), -1))  # goal-tree node -> target, by layer m
        b = int(torch.argmin(d))
        v, frac, gap = self._propose(m, gt.states[b], g_m, a[b])
        x = sp.f_subgoal_to_goal(v)
        xs = sp.f_goal_to_state(x)
        fresh = frac * gap > 1e-6 and not bool(((gt.nodes - x).abs().amax(-1) < 1e-4).any()) and not self._off_support(x)
        thr = self.thresholds[m - 1] * (frac if self.scale_threshold else 1.0)
        back = float((yield from self._reaches(xs.unsqueeze(0), gt.nodes[b : b + 1]))[0, 0]) if fresh else float("inf")  # x -> b
        if back >= thr:  # nothing new, off support, or the check (in the direction the agent walks) turned it down
            if fresh:
                q.rejected.append(x)
            if toward_newest:
                q.failed_target = len(q.tree)
            return
        k = gt.add(x, xs, b, back)
        d_in = (yield from self._reaches(q.tree.states, gt.nodes[k : k + 1]))[:, 0]  # every start-tree node -> x
        self._join(q, k, d_in, along_goal_tree=False)

    def _path(self, q: ConnectQuery, end: int) -> tuple[torch.Tensor, float]:
        if q.link[0] < 0 or end != q.link[0]:  # not joined (approximate), or the start tree itself reached the goal
            return super()._path(q, end)
        a, b = q.link
        chain = q.goal_tree.path_to(b)[::-1]  # b .. the goal (the goal tree's root)
        points = torch.cat([q.tree.nodes[q.tree.path_to(a)], q.goal_tree.nodes[chain]])
        cost = float(q.tree.costs()[a]) + q.link_cost + float(q.goal_tree.costs()[b])
        return points, cost

    def planner_data(self):
        data = super().planner_data()
        q = self.last_query
        if q is None or q.goal_tree is None:
            return data
        off = len(q.tree)
        edges = torch.cat([data.edges, q.goal_tree.edges() + off]) if len(q.goal_tree) > 1 else data.edges
        return type(data)(torch.cat([data.nodes, q.goal_tree.nodes]), edges, data.rejected)
