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

The two trees grow in lockstep (``_search``): each round answers the start tree's ask and the goal
tree's in one pass, so the goal tree grows while the start tree does and the two chains of nodes,
each one round a node at best, meet in between (grown one after the other, the goal tree only got its
turn once a whole top-layer expansion had failed: on every maze of the benchmarks, never).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import NamedTuple

import torch

from planners.base import Budget
from planners.rrt import HACRRT, RRTQuery, _Ask
from planners.tree import Tree


class _Pending(NamedTuple):
    """A point the goal tree's node layer proposed, its check asked in the next round: ``x`` (G) and its state,
    the goal-tree node ``b`` it came from, the check's threshold, whether it grew toward the start tree's newest
    node, and the start tree's size then."""

    x: torch.Tensor
    xs: torch.Tensor
    b: int
    thr: float
    toward_newest: bool
    tree_size: int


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

    def _search(self, q: ConnectQuery):
        """The start tree's search (``HACRRT._search``) and the goal tree's growth (``_goal_side``) in lockstep:
        each round one ask, the start side's carrying the goal side's as ``extra`` (a generator of ``_Ask``)."""
        start, goal = super()._search(q), None
        reply = None
        while True:
            try:
                ask = start.send(reply)
            except StopIteration:
                return
            if goal is None and q.found < 0 and not self._stop(q):  # (again after a lazy check undid a join)
                goal, g_reply = self._goal_side(q), None
            g_ask = None
            if goal is not None:
                try:
                    g_ask = goal.send(g_reply)
                except StopIteration:
                    goal = None
            if g_ask is None:
                reply = yield ask
                continue
            reply = yield dataclasses.replace(ask, extra=(*ask.extra, *g_ask.parts()))
            g_reply = g_ask.reply

    # the checks, in the node layer's terms -------------------------------------------------------
    def _goals(self, layer: int, nodes: torch.Tensor) -> torch.Tensor:
        return self.context.agent.to_layer_goal(layer, nodes)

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
            ok = ok & self._alive(q)[: len(d)]
        if not bool(ok.any()):
            return
        # (d covers the other tree as it was when asked: in lockstep it may have grown since)
        rest = (q.goal_tree.costs() if along_goal_tree else q.tree.costs())[: len(d)]
        best = int(torch.argmin(torch.where(ok, d + rest, torch.full_like(d, float("inf")))))
        q.link = (j, best) if along_goal_tree else (best, j)
        q.link_cost = float(d[best])
        q.found = q.link[0]

    def _goal_side(self, q: ConnectQuery):
        """The goal tree's growth until the trees are joined or the budget is spent, a node a round at best: the
        round that scores the goal-tree nodes toward the next target (``_grow_goal_tree``) also asks the check of
        the point proposed the round before and the join of every start-tree node to it, and scores that point
        toward the target as if it had joined (a generator of ``_Ask``)."""
        pending = None
        while not self._stop(q):
            q.clock.tick()
            pending = yield from self._grow_goal_tree(q, pending)

    def _goal_target(self, q: ConnectQuery) -> tuple[torch.Tensor, bool]:
        """What the goal tree grows toward: the start tree's newest live node, or (with probability
        ``random_goal_prob``, or when the last try toward this same node added nothing: the same node and
        target would give the same proposal again) a uniform random point of G; and whether it is the node."""
        newest = len(q.tree) - 1
        while newest in q.dead:  # (a lazy check's kill: the newest live node)
            newest -= 1
        toward_newest = not (float(torch.rand((), generator=q.rng)) < self.random_goal_prob or q.failed_target == len(q.tree))
        if toward_newest:
            return q.tree.nodes[newest], True
        box = self.context.spaces.goal
        return box.low + torch.rand(box.dim, generator=q.rng).to(box.low.device) * (box.high - box.low), False

    def _grow_goal_tree(self, q: ConnectQuery, pending: _Pending | None):
        """One round of the goal tree: the node layer's policy toward ``_goal_target`` from every goal-tree node
        (and from ``pending``, the point proposed last round, as if it joins); with ``pending``, the same round's
        check of it (``-Q_{m-1}(x, b) < threshold``, from x to the goal-tree node b it came from: the direction the
        agent walks) and every start-tree node's distance to it. ``pending`` joins the goal tree if its check
        passes (and the trees if a start-tree node reaches it); then the nearest goal-tree node proposes the next
        point. Returns that point, to be checked next round, or None (a generator of ``_Ask``)."""
        sp, m, gt = self.context.spaces, self.node_layer, q.goal_tree
        target, toward_newest = self._goal_target(q)
        g_m = self._goals(m, target.unsqueeze(0))[0]
        states = gt.states if pending is None else torch.cat([gt.states, pending.xs.unsqueeze(0)])
        near = _Ask(m, states, g_m.expand(len(states), -1))  # goal-tree node -> target, by layer m
        if pending is None:
            d, a = yield near
        else:
            to_b = self._goals(m - 1, gt.nodes[pending.b : pending.b + 1])
            to_x = self._goals(m - 1, pending.x.unsqueeze(0)).expand(len(q.tree), -1)
            check = _Ask(m - 1, torch.cat([pending.xs.unsqueeze(0), q.tree.states]), torch.cat([to_b, to_x]))
            d, a = yield dataclasses.replace(near, extra=(check,))
            back, d_in = float(check.reply[0][0]), check.reply[0][1:]
            if back < pending.thr:
                k = gt.add(pending.x, pending.xs, pending.b, back)
                self._join(q, k, d_in, along_goal_tree=False)  # every start-tree node (as asked) -> x
                if q.found >= 0:
                    return None
            else:  # the check (in the direction the agent walks) turned it down: its row of this round is no node
                q.rejected.append(pending.x)
                if pending.toward_newest:
                    q.failed_target = pending.tree_size
                d, a = d[:-1], a[:-1]
        b = int(torch.argmin(d))
        v, frac, gap = self._propose(m, gt.states[b], g_m, a[b])
        x = sp.f_subgoal_to_goal(v)
        if frac * gap > 1e-6 and not bool(((gt.nodes - x).abs().amax(-1) < 1e-4).any()) and not self._off_support(x):
            thr = self.thresholds[m - 1] * (frac if self.scale_threshold else 1.0)
            return _Pending(x, sp.f_goal_to_state(x), b, thr, toward_newest, len(q.tree))
        if toward_newest:  # nothing new, or off support
            q.failed_target = len(q.tree)
        return None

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
