"""The PRM's edge costs and plan cost against values worked out by hand on a five-node roadmap.

The scripted layer 0 (``tests.helpers.plane_agent``) steps at most 1 per coordinate and has
``d(s, g) = -Q = |g - s|`` for a goal 1.5 or more away along an axis (0 when one action reaches
it). A hop costs ``d + 1`` actions (the reaching one included). Nodes sit 2 apart on row 2.5:
adjacent nodes cost 3 (< max_dist 4, an edge), nodes 4 apart cost 5 (no edge).
"""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from analysis.evaluate_run import make_planner
from envs import keys
from envs.point_maze import PointMazeEnv
from hac.loss import LossConfig
from hac.oracle import OracleAgent
from planners.base import Budget, BudgetClock, PlanningContext, Status
from planners.distance import actions_within
from planners.prm import BufferPRM
from tests.helpers import make_agent, plane_agent
from tests.mazes import HELD_OUT

NODES = torch.tensor([[2.5, 0.5], [2.5, 2.5], [2.5, 4.5], [2.5, 6.5], [2.5, 8.5]])


@pytest.fixture
def prm():
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = plane_agent(1, 10, env)
    buf = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    buf.extend(TensorDict({keys.T_STATE: NODES}, batch_size=[len(NODES)]))
    agent.layers[0].buffer = buf
    return BufferPRM(n_nodes=len(NODES), max_dist=4.0, layer=0).setup(PlanningContext(agent))


def _order(prm) -> list[int]:
    """Roadmap index -> NODES index (the roadmap draws its nodes in a random order)."""
    nodes = prm._roadmap["nodes"]
    return [int(torch.nonzero((NODES == n).all(-1))[0]) for n in nodes]


def test_edges_join_exactly_the_adjacent_nodes_and_shortest_paths_count_actions(prm):
    assert prm._build(BudgetClock(Budget(max_time=None, max_iterations=10)), torch.Generator())
    order = _order(prm)
    edges = {(order[u], order[w]) for u, w in prm.planner_data().edges.tolist()}
    assert edges == {(a, b) for a in range(5) for b in range(5) if abs(a - b) == 1}
    sp = prm.roadmap_costs()
    for u in range(5):
        for w in range(5):
            assert float(sp[u, w]) == pytest.approx(3.0 * abs(order[u] - order[w]))  # 3 actions a hop


def test_plan_and_cost_match_the_hand_computed_shortest_route(prm):
    start, goal = torch.tensor([2.5, 0.5]), torch.tensor([2.5, 8.5])
    plan = prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=10), rng=torch.Generator())
    # start -> node 1 (d 2: 3 actions), node 1 -> 2 -> 3 (6), node 3 -> goal (3) = 12; through node 0
    # (1 + 9 + 3 = 13) or to node 4 (3 + 9 + 1 = 13) costs more; the goal directly (9) is out of reach
    assert plan.status == Status.EXACT
    assert plan.cost == pytest.approx(12.0)
    assert plan.waypoints.tolist() == [NODES[1].tolist(), NODES[2].tolist(), NODES[3].tolist(), goal.tolist()]


def test_a_goal_within_reach_is_planned_directly(prm):
    plan = prm.solve(torch.tensor([2.5, 0.5]), torch.tensor([2.5, 3.0]),
                     budget=Budget(max_time=None, max_iterations=10), rng=torch.Generator())
    assert plan.waypoints.tolist() == [[2.5, 3.0]] and plan.cost == pytest.approx(3.5)  # d 2.5 + 1


def test_the_roadmap_is_built_under_the_budget_and_finished_by_later_solves(prm):
    prm.pairs_per_iteration = 5  # one distance row per iteration: 5 iterations build the roadmap
    start, goal = torch.tensor([2.5, 0.5]), torch.tensor([2.5, 8.5])
    plan = prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=3), rng=torch.Generator())
    assert plan.status == Status.FAILED and plan.stats.iterations == 3 and prm._roadmap["rows"] == 3
    plan = prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=3), rng=torch.Generator())
    assert plan.status == Status.EXACT and plan.stats.iterations == 3  # 2 rows left, then the query
    assert plan.cost == pytest.approx(12.0)


def _oracle_prm(n_nodes: int = 200, **kw):
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=200, seed=1)
    return env, agent, BufferPRM(n_nodes=n_nodes, max_dist=4.0, **kw).setup(PlanningContext(agent, goal_valid=env.is_free))


def test_a_sparsified_roadmap_keeps_no_interchangeable_pair_and_covers_every_candidate():
    """``sparsify``: of 200 buffer states fewer than half become nodes; no two nodes are within ``sparsify``
    actions both ways; every dropped candidate has such a node; the kept nodes' distances (assembled
    chunk by chunk) are those a fresh pass gives; and a cross-room query still gets an exact plan."""
    env, _, prm = _oracle_prm(sparsify=2.0, sparsify_chunk=64)
    prm.prepare(torch.Generator().manual_seed(0))
    rm = prm._roadmap
    n = rm["nodes"].shape[0]
    assert 10 < n < 100
    steps = prm._steps(prm.dist.pairwise(0, rm["cand_states"], prm._targets(rm["cand_nodes"])))  # all candidates, fresh
    kept = rm["kept"]
    both = (steps <= 2.0) & (steps.T <= 2.0)
    inner = both[kept][:, kept].clone()
    inner.fill_diagonal_(False)
    assert not bool(inner.any())
    assert bool(both[:, kept].any(-1).all())  # every candidate: kept, or interchangeable with a kept node
    fresh = prm._steps(prm.dist.pairwise(0, rm["states"], prm._targets(rm["nodes"])))
    W = torch.where(fresh < 4.0, fresh, torch.zeros_like(fresh))
    W.fill_diagonal_(0.0)
    assert torch.equal(torch.nonzero(W > 0), rm["edges"])
    start, goal = torch.tensor([1.5, 1.5]), torch.tensor([9.5, 9.5])
    plan = prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=5), rng=torch.Generator())
    assert plan.status is Status.EXACT and bool(env.is_free(plan.waypoints).all())


def test_a_sparsified_roadmap_is_built_across_solves_when_the_budget_is_short():
    _, _, prm = _oracle_prm(sparsify=2.0, sparsify_chunk=50)
    start, goal = torch.tensor([1.5, 1.5]), torch.tensor([9.5, 9.5])
    statuses = [prm.solve(start, goal, budget=Budget(max_time=None, max_iterations=3), rng=torch.Generator()).status
                for _ in range(4)]
    assert statuses[:1] == [Status.FAILED] and statuses[-1] is Status.EXACT  # 4 chunks, 3 a solve


def test_sparsify_must_be_below_max_dist():
    with pytest.raises(ValueError, match="sparsify must be null or in"):
        BufferPRM(max_dist=3.0, sparsify=3.0)


def _asymmetric_agent(n_points: int = 150, side: float = 10.0):
    """A scripted layer 0 for which going up a column costs 3x going down, its buffer ``n_points`` states uniform
    over ``[0, side]^2``."""
    env = PointMazeEnv(num_envs=1, seed=0)

    def q0(s, g, a):
        d = g - s
        return -(d[..., 0].abs() + torch.where(d[..., 1] > 0, 3.0, 1.0) * d[..., 1].abs())

    agent = plane_agent(1, 10, env, q0=q0)
    pts = torch.rand(n_points, 2, generator=torch.Generator().manual_seed(0)) * side
    buf = TensorDictReplayBuffer(storage=LazyTensorStorage(200))
    buf.extend(TensorDict({keys.T_STATE: pts}, batch_size=[len(pts)]))
    agent.layers[0].buffer = buf
    return agent


def test_each_plan_is_the_all_pairs_shortest_route_in_the_direction_the_agent_walks():
    """Plans come from one Dijkstra per goal over the reversed roadmap, not from all-pairs paths: with an
    asymmetric critic each plan's cost is still the best start -> node ~> node -> goal route of the all-pairs
    costs, and its hops (start, waypoints .. goal) are edges whose costs add up to it."""
    agent = _asymmetric_agent()
    prm = BufferPRM(n_nodes=150, max_dist=6.0, layer=0).setup(PlanningContext(agent))
    prm.prepare(torch.Generator().manual_seed(0))
    rm, sp = prm._roadmap, prm.roadmap_costs()
    g = torch.Generator().manual_seed(7)
    starts, goals = torch.rand(20, 2, generator=g) * 10.0, torch.rand(20, 2, generator=g) * 10.0
    plans = prm.solve_many(starts, goals, budget=Budget(max_time=None, max_iterations=5), rng=torch.Generator())
    through = 0
    for s, q, plan in zip(starts, goals, plans):
        d_start = prm._masked(prm._steps(prm.dist.from_one(0, s, rm["nodes"])))
        d_goal = prm._masked(prm._steps(prm.dist.to_many(0, rm["states"], q)))
        direct = float(prm._steps(prm.dist(0, s[None], q[None]))[0])
        best = min(float((d_start[:, None] + sp + d_goal[None]).min()), direct if direct < 6.0 else float("inf"))
        assert plan.status == Status.EXACT and plan.cost == pytest.approx(best, abs=1e-3)
        pts = torch.cat([s[None], plan.waypoints])
        hops = prm._steps(prm.dist(0, pts[:-1], pts[1:]))
        assert bool((hops < 6.0).all()) and float(hops.sum()) == pytest.approx(plan.cost, abs=1e-3)
        through += len(plan.waypoints) > 2
    assert through > 5  # most plans pass several nodes


def test_a_goal_out_of_the_roadmaps_reach_gets_the_path_to_the_reachable_node_nearest_it():
    """No node within ``max_dist`` of the goal: the plan is approximate, through roadmap edges from the node
    nearest the start to the node (among those it reaches) that the layer deems closest to the goal."""
    agent = _asymmetric_agent(side=5.0)  # the roadmap in one corner of the 11 x 11 plane
    prm = BufferPRM(n_nodes=150, max_dist=6.0, layer=0).setup(PlanningContext(agent))
    prm.prepare(torch.Generator().manual_seed(0))
    rm, sp = prm._roadmap, prm.roadmap_costs()
    starts, goals = torch.tensor([[0.5, 0.5], [4.5, 0.5]]), torch.tensor([[10.5, 10.5], [10.5, 2.5]])
    for s, q, plan in zip(starts, goals, prm.solve_many(starts, goals, budget=Budget(max_time=None, max_iterations=5),
                                                        rng=torch.Generator())):
        d_start = prm._masked(prm._steps(prm.dist.from_one(0, s, rm["nodes"])))
        d_goal = prm._steps(prm.dist.to_many(0, rm["states"], q))
        first = int(torch.argmin(d_start))
        last = int(torch.argmin(torch.where(torch.isfinite(sp[first]), d_goal, torch.full_like(d_goal, float("inf")))))
        assert plan.status == Status.APPROXIMATE and torch.equal(plan.waypoints[-1], q)
        assert torch.equal(plan.waypoints[0], rm["nodes"][first]) and torch.equal(plan.waypoints[-2], rm["nodes"][last])
        hops = prm._steps(prm.dist(0, plan.waypoints[:-2], plan.waypoints[1:-1]))
        assert bool((hops < 6.0).all()) and len(plan.waypoints) > 3


def test_a_sparsified_roadmap_keeps_the_direction_of_an_asymmetric_critic():
    """A scripted layer 0 for which going up a column costs 3x going down: the roadmap's shortest
    paths equal those of a fresh pass over the kept nodes (each chunk's two passes stay in their
    direction), and a candidate is dropped only when it is close both ways."""
    from scipy.sparse.csgraph import shortest_path

    env = PointMazeEnv(num_envs=1, seed=0)

    def q0(s, g, a):
        d = g - s
        return -(d[..., 0].abs() + torch.where(d[..., 1] > 0, 3.0, 1.0) * d[..., 1].abs())

    agent = plane_agent(1, 10, env, q0=q0)
    pts = torch.rand(150, 2, generator=torch.Generator().manual_seed(0)) * 10.0
    buf = TensorDictReplayBuffer(storage=LazyTensorStorage(200))
    buf.extend(TensorDict({keys.T_STATE: pts}, batch_size=[len(pts)]))
    agent.layers[0].buffer = buf
    prm = BufferPRM(n_nodes=150, max_dist=6.0, layer=0, sparsify=2.5, sparsify_chunk=40).setup(PlanningContext(agent))
    prm.prepare(torch.Generator().manual_seed(0))
    rm = prm._roadmap
    steps = prm._steps(prm.dist.pairwise(0, rm["cand_states"], prm._targets(rm["cand_nodes"])))
    kept = rm["kept"]
    one_way = (steps[:, kept] <= 2.5) | (steps[kept].T <= 2.5)
    both = (steps[:, kept] <= 2.5) & (steps[kept].T <= 2.5)
    assert bool(both.any(-1).all()) and bool((one_way & ~both).any())  # some dropped only under a one-way test
    fresh = steps[kept][:, kept]
    W = torch.where(fresh < 6.0, fresh, torch.zeros_like(fresh)).double().numpy()
    for i in range(len(W)):
        W[i, i] = 0.0
    want = shortest_path(W, method="D", directed=True)
    assert torch.allclose(prm.roadmap_costs().double(), torch.as_tensor(want), atol=1e-4)


def test_batched_waypoint_choice_matches_one_at_a_time():
    """``select_waypoints`` over many episodes picks what ``select_waypoint`` picks for each: the goal
    when in reach, the best node in reach otherwise, and with no roadmap yet the goal."""
    env, agent, prm = _oracle_prm()
    prm.prepare(torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(4)
    starts, goals = env.sample_free(12, g), env.sample_free(12, g)
    plans = [prm.solve(s, q, budget=Budget(max_time=None, max_iterations=5), rng=torch.Generator()) for s, q in zip(starts, goals)]
    nodes = prm._roadmap["nodes"]
    states = torch.cat([env.sample_free(10, g), nodes[:2]])  # two of them standing on a node: never picked again
    batched = prm.select_waypoints(states, plans)
    single = torch.stack([prm.select_waypoint(s, p) for s, p in zip(states, plans)])
    assert torch.allclose(batched, single)
    assert torch.allclose(prm.select_waypoints(goals.clone(), plans), goals)  # standing at its goal: the goal itself
    assert len({tuple(w) for w in batched.tolist()}) > 3  # not one answer for all
    assert not torch.equal(batched[10], nodes[0]) and not torch.equal(batched[11], nodes[1])


def test_batched_solves_give_the_plans_of_one_at_a_time():
    """``solve_many``: one pass for every query's distances, each query's plan the same as its own
    ``solve``, direct or through the roadmap."""
    env, agent, prm = _oracle_prm()
    prm.prepare(torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(5)
    starts, goals = env.sample_free(16, g), env.sample_free(16, g)
    goals[-3:] = agent.spaces.f_state_to_goal(starts[-3:]) + 0.3  # three goals a step away: planned directly
    budget = Budget(max_time=None, max_iterations=5)
    seen = []
    batched = prm.solve_many(starts, goals, budget=budget, rng=torch.Generator(), each=lambda b, p: seen.append(b))
    single = [prm.solve(s, q, budget=budget, rng=torch.Generator()) for s, q in zip(starts, goals)]
    assert seen == list(range(16))
    for a, b in zip(batched, single):
        assert a.status == b.status and a.layer == b.layer
        assert a.waypoints.shape == b.waypoints.shape and torch.allclose(a.waypoints, b.waypoints)
        assert a.cost == pytest.approx(b.cost, abs=1e-4)
        assert torch.allclose(a.query["to_goal"], b.query["to_goal"], atol=1e-4)
    kinds = {len(p.waypoints) > 1 for p in batched}
    assert kinds == {True, False}  # some direct, some through the roadmap
    total = sum(p.stats.q_evals for p in batched)
    assert total < sum(p.stats.q_evals for p in single) * 1.01  # the same pairs scored, once


@pytest.mark.parametrize("sparsify", [None, 2.0])
def test_pruning_by_reach_keeps_the_oracle_roadmap_and_its_plans_with_fewer_critic_calls(sparsify):
    """``prune_by_reach``: pairs farther apart than ``max_dist`` actions can move are never scored. On the
    exact oracle the roadmap (its nodes, edges and shortest paths) and every plan are those of the full
    pass, for a fraction of the critic's pairs."""
    env, agent, full = _oracle_prm(100, sparsify=sparsify)
    _, _, pruned = _oracle_prm(100, sparsify=sparsify, prune_by_reach=True)
    budget, costs = Budget(max_time=None, max_iterations=100), []
    g = torch.Generator().manual_seed(3)
    starts, goals = env.sample_free(8, g), env.sample_free(8, g)
    for prm in (full, pruned):
        prm.dist.reset_stats()
        prm.prepare(torch.Generator().manual_seed(0))
        costs.append(prm.dist.stats.q_evals)
    a, b = full._roadmap, pruned._roadmap
    assert torch.equal(a["nodes"], b["nodes"]) and torch.equal(a["edges"], b["edges"])
    assert torch.allclose(full.roadmap_costs(), pruned.roadmap_costs(), atol=1e-4)
    assert costs[1] < 0.8 * costs[0]
    for x, y in zip(full.solve_many(starts, goals, budget=budget, rng=torch.Generator()),
                    pruned.solve_many(starts, goals, budget=budget, rng=torch.Generator())):
        assert x.status == y.status and torch.allclose(x.waypoints, y.waypoints) and x.cost == pytest.approx(y.cost, abs=1e-4)


@pytest.mark.parametrize("max_dist, bound", [(4.0, 3.5), (4.5, 4.5), (3.0, 2.5), (1.0, 0.5)])
def test_the_reach_bound_is_how_far_the_actions_an_edge_counts_can_move(max_dist, bound):
    """An edge's ``1 - Q`` below ``max_dist`` counts at most ``ceil(max_dist) - 1`` of layer 0's actions
    (the reaching one included), each moving at most one reach (FourRooms: 1 cell per axis), and then the
    goal threshold (0.5): pairs farther apart on an axis can be no edge."""
    _, _, prm = _oracle_prm(prune_by_reach=True)
    prm.max_dist = max_dist
    assert prm._reach_bound().tolist() == pytest.approx([bound, bound])


@pytest.mark.parametrize("gamma", [1.0, 0.98, 0.9, 0.5])
@pytest.mark.parametrize("d_max", [0.0, 0.5, 1.0, 2.0, 2.95, 3.0, 4.1, 4.9])
def test_actions_within_is_the_most_actions_whose_discounted_count_stays_below(d_max, gamma):
    """HAC's ``-Q`` of a pair n actions apart is ``1 + gamma + ... + gamma^(n-2)`` (0 for one action): the
    count returned is the largest n whose ``-Q`` is below ``d_max``, one more action would not be."""
    n = actions_within(d_max, gamma)
    if gamma < 1 and d_max >= 1 / (1 - gamma):  # the series never gets there: any count fits
        assert n == float("inf")
        return
    neg_q = lambda k: sum(gamma**t for t in range(k - 1))  # noqa: E731
    assert n == int(n) and (n == 0 or neg_q(int(n)) < d_max) and neg_q(int(n) + 1) >= d_max


def test_actions_within_is_unbounded_where_the_discounted_count_never_gets_there():
    assert actions_within(10.0, 0.9) == float("inf") and actions_within(9.99, 0.9) < float("inf")


def test_a_discounted_critic_s_reach_bound_counts_the_actions_its_q_fits_below_max_dist():
    """With gamma 0.98 a pair 4 actions apart reads ``-Q = 2.94`` (``1 - Q = 3.94``), an edge under
    ``max_dist`` 4, though 3 undiscounted actions are all that 4 allows: the bound must let it through
    (4 reaches + the threshold), or a perfect discounted critic's edge is pruned."""
    _, agent, prm = _oracle_prm(prune_by_reach=True)
    prm.max_dist = 4.0
    agent.layers[0].loss_cfg = LossConfig(gamma=0.98)
    assert prm._reach_bound().tolist() == pytest.approx([4.5, 4.5])
    agent.layers[0].loss_cfg = LossConfig(gamma=1.0)
    assert prm._reach_bound().tolist() == pytest.approx([3.5, 3.5])


def test_the_executor_rechooses_the_prm_s_waypoint_from_where_each_episode_stands():
    """Closed loop: while the episodes run, the executor asks the PRM for the next waypoint from the states the
    agents are in (not the first plan's list), and each answer is a roadmap node or the episode's goal."""
    from hac.policy import HierarchicalPolicy
    from hac.specs import with_policy_state
    from planners.comparison import cross_room_pairs
    from planners.executor import execute

    env, agent, prm = _oracle_prm(150)
    prm.prepare(torch.Generator().manual_seed(0))
    starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, 2, 3)
    tenv = with_policy_state(PointMazeEnv(num_envs=2, seed=0), HierarchicalPolicy(agent))
    calls, select = [], prm.select_waypoints

    def spy(states, plans):
        out = select(states, plans)
        calls.append((states.clone(), out.clone()))
        return out

    prm.select_waypoints = spy
    ex = execute(prm, agent, tenv, starts, goals, budget=Budget(max_time=None, max_iterations=100), rng=torch.Generator(),
                 max_steps=400)
    assert bool(ex.success.all())
    assert len(calls) > 2
    away = [float(torch.cdist(agent.spaces.f_state_to_goal(st), starts).min()) for st, _ in calls[1:]]
    assert max(away) > 1.0  # asked from where the agents had walked to, far from every start
    nodes = torch.cat([prm._roadmap["nodes"], goals])
    for _, out in calls:
        assert bool((torch.cdist(out, nodes).min(-1).values < 1e-2).all())  # (float32 round trips through S)


def _shipped_prm(env, agent, *overrides: str):
    with initialize_config_dir(str(Path(__file__).resolve().parents[1] / "conf"), version_base="1.3"):
        cfg = compose("evaluate", overrides=["planner=prm", *overrides]).planner
    return make_planner(cfg).setup(PlanningContext(agent, goal_valid=env.is_free))


@pytest.mark.parametrize("maze", ["four_rooms_x5", *sorted(HELD_OUT)])
def test_the_shipped_prm_plans_exactly_on_held_out_mazes_and_the_55x55_four_rooms(maze):
    """planner=prm as shipped (sparsified, pruned by reach), on the oracle's buffer of 2000 states: 12
    uniform pairs a maze all get exact plans, each hop in free space and an edge by layer 0's distance.
    The 55x55 maze takes every drawn state as a node (``sparsify=null``, as conf/planner/prm.yaml says):
    sparsified, with edges under 4 of layer 0's actions, its roadmap fell apart (15 of 30 cross-room
    plans approximate)."""
    big = maze == "four_rooms_x5"
    env = PointMazeEnv(resize_factor=5, num_envs=1, seed=0) if big else PointMazeEnv(maze=HELD_OUT[maze], num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 7 if big else 5, buffer_states=2000, seed=1)
    prm = _shipped_prm(env, agent, *(["planner.sparsify=null"] if big else []))
    prm.prepare(torch.Generator().manual_seed(0))
    starts, goals = env.sample_free(2 * 12, torch.Generator().manual_seed(5)).reshape(2, 12, 2)
    plans = prm.solve_many(agent.spaces.f_goal_to_state(starts), goals, budget=Budget(max_time=None, max_iterations=100),
                           rng=torch.Generator().manual_seed(0))
    for s, g, plan in zip(starts, goals, plans):
        assert plan.status is Status.EXACT, (maze, s.tolist(), g.tolist())
        pts = torch.cat([s[None], plan.waypoints])
        assert bool(env.is_free(pts).all())
        steps = prm._steps(prm.dist(0, agent.spaces.f_goal_to_state(pts[:-1]), prm._targets(pts[1:])))
        assert bool((steps < prm.max_dist).all()), (maze, steps)


def _prm_cfg(*overrides):
    with initialize_config_dir(str(Path(__file__).resolve().parents[1] / "conf"), version_base="1.3"):
        return compose("evaluate", overrides=["planner=prm", *overrides]).planner


def test_layer_auto_takes_the_lowest_layer_whose_roadmap_holds_together():
    """planner=prm as shipped (layer=auto), the oracle: on FourRooms x1 layer 0's sparsified roadmap is one
    strongly connected piece and is kept; on the 55x55 FourRooms it falls apart (under ``connected`` of its
    nodes in the largest piece, and cross-room plans come out approximate), so the roadmap is layer 1's,
    whole, and every cross-room plan is exact. A write to its buffer makes the next solve choose again
    from layer 0, and builds the whole roadmap whatever the solve's budget (a plan's layer is known only
    then). With no states in the layers above, layer 0's roadmap is kept, pieces and all."""
    from planners.comparison import cross_room_pairs

    for rf, H, want in ((1, 5, 0), (5, 7, 1)):
        env = PointMazeEnv(resize_factor=rf, num_envs=1, seed=0)
        agent = OracleAgent(env, 3, H, buffer_states=2000, seed=1)
        ctx = PlanningContext(agent, goal_valid=env.is_free)
        auto = make_planner(_prm_cfg()).setup(ctx)
        auto.prepare(torch.Generator().manual_seed(0))
        assert auto.layer == want and auto._roadmap["connected"] >= auto.connected
        starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, 8, 7)
        plans = auto.solve_many(starts, goals, budget=Budget(max_time=None, max_iterations=5), rng=torch.Generator())
        assert all(p.status is Status.EXACT and p.layer == want for p in plans)
        if want == 1:
            low = make_planner(_prm_cfg("planner.layer=0")).setup(ctx)
            low.prepare(torch.Generator().manual_seed(0))
            assert low._roadmap["connected"] < auto.connected
            statuses = [p.status for p in low.solve_many(starts, goals, budget=Budget(max_time=None, max_iterations=5),
                                                         rng=torch.Generator())]
            assert Status.APPROXIMATE in statuses
            tried = []
            use = auto._use_layer
            auto._use_layer = lambda layer, tried=tried, use=use: (tried.append(layer), use(layer))
            buf = agent.layers[1].buffer
            buf.extend(buf.storage[torch.arange(4)])  # layer 1's buffer written to: the roadmap is stale
            plan = auto.solve(starts[0], goals[0], budget=Budget(max_time=None, max_iterations=1), rng=torch.Generator())
            assert tried == [0, 1] and auto.layer == 1 and plan.status is Status.EXACT and plan.layer == 1
            for layer in agent.layers[1:]:
                layer.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
            auto.clear()
            auto.prepare(torch.Generator().manual_seed(0))
            assert auto.layer == 0 and auto._roadmap["connected"] < auto.connected


@pytest.mark.parametrize("prune_by_reach", [False, True])
def test_an_ensemble_s_roadmap_asks_its_second_critic_only_where_the_first_leaves_an_edge_and_is_unchanged(prune_by_reach):
    """The PRM keeps only distances below ``max_dist`` (``cap``): with two critics (pessimistic ``min``) the
    second scores only the pairs the first puts below it, and the edges and their costs are those of the
    full ensemble's pass, thresholded."""
    env = PointMazeEnv(num_envs=1, seed=0)
    torch.manual_seed(0)
    agent = make_agent(1, 10, env, n_critics=2)
    for w in agent.layers[0].critic.net.weights:  # spread the untrained critics' distances over (0, H): each puts
        w.data[0].mul_(5.0)                       # about half the pairs below max_dist
        w.data[1].mul_(3.0)
    states = env.spaces.f_goal_to_state(env.sample_free(150, torch.Generator().manual_seed(1)))
    agent.layers[0].buffer.extend(TensorDict({keys.T_STATE: states}, batch_size=[len(states)]))
    prm = BufferPRM(n_nodes=150, max_dist=4.0, prune_by_reach=prune_by_reach).setup(PlanningContext(agent, goal_valid=env.is_free))
    net, rows = agent.layers[0].critic.net, []
    forward = net.forward
    net.forward = lambda x, detach=False, member=None: rows.append((member, x.shape[0])) or forward(x, detach, member)
    prm.prepare(torch.Generator().manual_seed(0))
    net.forward = forward
    rm = prm._roadmap
    with torch.no_grad():
        steps = prm.dist.pairwise(0, rm["states"], prm._targets(rm["nodes"])) + 1.0  # the full ensemble's, every pair
    if prune_by_reach:
        steps = torch.where(prm.dist.within(0, rm["states"].unsqueeze(1), rm["nodes"].unsqueeze(0), prm._bound), steps, torch.inf)
    want = (steps < 4.0) & ~torch.eye(150, dtype=torch.bool)
    assert 0.1 < float(want.float().mean()) < 0.9
    got = torch.zeros(150, 150, dtype=torch.bool)
    got[rm["edges"][:, 0], rm["edges"][:, 1]] = True
    assert torch.equal(got, want)
    W = torch.as_tensor(rm["graph"].toarray())
    assert torch.allclose(W[want].float(), steps[want], atol=1e-5)
    first = sum(n for m, n in rows if m == 0)
    second = sum(n for m, n in rows if m == 1)
    assert {m for m, _ in rows} == {0, 1} and int(want.sum()) <= second < 0.95 * first
