"""HAC-RRT's search on the exact oracle and on scripted agents: exact plans on held-out mazes with
the shipped defaults (``conf/planner/rrt.yaml``), and the pieces that make them so (goal connection,
blocked nodes, the per-goal score cache, the executor's re-planning default)."""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from analysis.evaluate_run import make_planner, replan_setting
from envs.point_maze import PointMazeEnv
from hac.oracle import OracleAgent
from planners.base import Budget, PlanningContext, Status
from planners.distance import LearnedDistance
from planners.rrt import HACRRT, _Ask
from planners.rrt_connect import HACRRTConnect
from tests.helpers import make_agent, plane_agent
from tests.mazes import HELD_OUT

CONF = str(Path(__file__).resolve().parents[1] / "conf")
ENV = PointMazeEnv(num_envs=1, seed=0)


def _planner_cfg(name: str, *overrides: str):
    with initialize_config_dir(CONF, version_base="1.3"):
        return compose("evaluate", overrides=[f"planner={name}", *overrides])


def _world(maze: str):
    env = PointMazeEnv(maze=HELD_OUT[maze], num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=0)
    pairs = env.sample_free(2 * 12, torch.Generator().manual_seed(5)).reshape(2, 12, 2)
    return env, agent, pairs


@pytest.mark.parametrize("name", ["rrt_fine", "rrt", "rrt_connect"])
@pytest.mark.parametrize("maze", sorted(HELD_OUT))
def test_the_shipped_rrt_configs_plan_exactly_on_held_out_mazes(maze, name):
    """planner=rrt_fine / rrt / rrt_connect as shipped, with the oracle: every one of 12 uniform pairs gets an
    exact plan within 300 iterations, its waypoints in free space, each within reach of the one before
    by the check of the layer that walks them (layer 0; layer 1 for rrt)."""
    env, agent, (starts, goals) = _world(maze)
    planner = make_planner(_planner_cfg(name).planner).setup(PlanningContext(agent, goal_valid=env.is_free))
    for s, g in zip(starts, goals):
        plan = _exact_walkable_plan(planner, env, agent, s, g, 0, layer=1 if name == "rrt" else 0)
        if name == "rrt":
            assert plan.stats.iterations <= 5  # the top layer's hops: a few iterations


def _exact_walkable_plan(planner, env, agent, s, g, seed: int, layer: int):
    """``planner``'s plan from s to g (300 iterations, ``seed``): exact, walked by ``layer``, its waypoints in free
    space, each hop within that layer's check (-Q < H - 0.5; the last hop: a node within the goal's threshold)."""
    plan = planner.solve(s, g, budget=Budget(max_time=None, max_iterations=300), rng=torch.Generator().manual_seed(seed))
    assert plan.status is Status.EXACT and plan.layer == layer, (s.tolist(), g.tolist(), plan.status, plan.layer, plan.stats)
    pts = torch.cat([s[None], plan.waypoints])
    assert bool(env.is_free(pts).all())
    d = LearnedDistance(agent)(layer, agent.spaces.f_goal_to_state(pts[:-1]), agent.to_layer_goal(layer, pts[1:]))
    assert bool((d[:-1] < agent.H - 0.5).all()), (s.tolist(), g.tolist(), d)
    return plan


def test_planner_rrt_plans_the_55x55_four_rooms_in_a_few_top_layer_hops():
    """planner=rrt as shipped (the top layer's nodes), the oracle on the 55x55 FourRooms (H=7): each of 30
    cross-room pairs an exact plan within 5 iterations, walked by layers 0-1, every hop within layer 1's
    check; layer 1's nodes (rrt_fine) need 8-12 nodes on the same paths."""
    from planners.comparison import cross_room_pairs

    env = PointMazeEnv(resize_factor=5, num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 7, buffer_states=0)
    planner = make_planner(_planner_cfg("rrt").planner).setup(PlanningContext(agent, goal_valid=env.is_free))
    starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, 30, 2024)
    iterations = [_exact_walkable_plan(planner, env, agent, s, g, k, layer=1).stats.iterations
                  for k, (s, g) in enumerate(zip(starts, goals))]
    assert max(iterations) <= 5, iterations


@pytest.mark.parametrize("name, layer", [("rrt_top", 2), ("rrt_l1", 1), ("prm_top", 2), ("prm_l1", 1)])
def test_the_shipped_ant_planners_plan_for_the_layer_they_name(name, layer):
    """The ant's planners as shipped (``conf/planner/rrt_top.yaml`` ...), on the oracle's FourRooms: exact plans of
    cross-room pairs, walked by the layer each names (-1: the top); ``rrt_top`` / ``rrt_l1`` shortcut the path to
    hops that layer deems within ``smooth_threshold`` (2) of its actions; ``rrt_l1``'s waypoints lie within
    ``support_radius`` (0.25) of layer 0's buffer."""
    from planners.comparison import cross_room_pairs

    env = PointMazeEnv(num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=2000, seed=1)
    small = ["planner.n_nodes=200"] if name.startswith("prm") else []  # (a dense 1000-node oracle roadmap: 80 s)
    planner = make_planner(_planner_cfg(name, *small).planner).setup(PlanningContext(agent, goal_valid=env.is_free))
    starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, 3, 11)
    planner.prepare(torch.Generator().manual_seed(0))
    buffer = agent.spaces.f_state_to_goal(agent.layers[0].buffer.storage[:2000]["state"])
    for s, g in zip(starts, goals):
        plan = planner.solve(agent.spaces.f_goal_to_state(s), g, budget=Budget(max_time=None, max_iterations=300),
                             rng=torch.Generator().manual_seed(0))
        assert plan.status is Status.EXACT and plan.layer == layer, (name, plan.status, plan.layer)
        pts = torch.cat([s[None], plan.waypoints])
        if name.startswith("rrt"):
            d = LearnedDistance(agent)(layer, agent.spaces.f_goal_to_state(pts[:-1]), agent.to_layer_goal(layer, pts[1:]))
            assert bool((d < 2.0).all()), (name, d)
        if name == "rrt_l1":
            assert bool((torch.cdist(plan.waypoints[:-1], buffer).min(-1).values <= 0.25 + 1e-6).all())


@pytest.mark.parametrize("kw, layer", [({"execute_layer": -1}, 2), ({"execute_layer": 1}, 1), ({"smooth": True, "smooth_layer": -1}, 2),
                                       ({}, 0)])
def test_the_layer_that_walks_the_plan_counts_from_the_top_when_negative(kw, layer):
    agent = plane_agent(3, 5, ENV)
    rrt = HACRRT(**kw).setup(PlanningContext(agent, goal_valid=ENV.is_free))
    plan = rrt.solve(torch.tensor([1.5, 1.5]), torch.tensor([3.5, 3.5]), budget=Budget(max_time=None, max_iterations=50),
                     rng=torch.Generator())
    assert plan.layer == layer
    with pytest.raises(ValueError, match=r"execute_layer must be in \[0, 2\]"):
        HACRRT(execute_layer=3).setup(PlanningContext(agent, goal_valid=ENV.is_free))


def test_the_held_out_mazes_are_hard_for_the_paper_algorithm():
    """Algorithms 2-4 as written (layer 1 moved 2 cells along the straight line, no goal connection,
    no blocking) leave most spiral queries approximate in the same budget: the test above is not easy."""
    env, agent, (starts, goals) = _world("spiral")
    planner = HACRRT(interp_dist=2.0, tie_tol=0.3).setup(PlanningContext(agent, goal_valid=env.is_free))
    exact = sum(planner.solve(s, g, budget=Budget(max_time=None, max_iterations=300), rng=torch.Generator().manual_seed(0)).solved
                for s, g in zip(starts[:6], goals[:6]))
    assert exact <= 3


def _two_nodes(rrt, goal, second=(1.5, 3.5)):
    q = rrt.new_query(torch.tensor([1.5, 1.5]), goal, Budget(max_time=None, max_iterations=100), torch.Generator().manual_seed(0))
    rrt._add(q, torch.tensor(second), 0, 1.0)
    return q


@pytest.mark.parametrize("block", [False, True])
def test_a_blocked_node_is_not_tried_again_for_the_same_goal(block):
    """Layer 0 turns down every proposal from node 1 (the nearest to the goal): without ``block`` all
    N steps retry it; with it the next steps extend node 0 and what grows from it."""

    def q0(s, g, a):
        from_1 = (s - torch.tensor([2.5, 3.5])).norm(dim=-1) < 1e-3
        return torch.where(from_1, torch.full(s.shape[:-1], -5.0), torch.full(s.shape[:-1], -1.0))

    rrt = HACRRT(goal_bias=1.0, block=block, tie_tol=None, interp_dist=1.0, scale_threshold=False)
    rrt.setup(PlanningContext(plane_agent(2, 5, ENV, q0=q0)))
    goal = torch.tensor([1.5, 9.5])
    q = _two_nodes(rrt, goal, (2.5, 3.5))
    tried, attempt = [], rrt._attempt

    def spy(q, i, j, s, g_star, g):
        tried.append(j)
        return (yield from attempt(q, i, j, s, g_star, g))

    rrt._attempt = spy
    added = rrt.answer(rrt._expand(q, 1, goal))
    if block:
        assert tried[:2] == [1, 0] and tried.count(1) == 1 and added >= rrt.n_steps // 2
    else:
        assert tried == [1] * rrt.n_steps and added == 0


def test_connect_adds_layer_1s_goal_when_layer_0_deems_it_close():
    agent = plane_agent(2, 5, ENV)
    goal = torch.tensor([1.5, 5.0])  # 1.5 away from node 1: layer 0's -Q = 2.5 < 4.5
    for connect in (True, False):
        rrt = HACRRT(goal_bias=1.0, connect=connect, interp_dist=0.5, tie_tol=0.3).setup(PlanningContext(agent))
        q = _two_nodes(rrt, goal)
        q.clock.budget = Budget(max_time=None, max_iterations=1)  # one step
        rrt.answer(rrt._expand(q, 1, goal))
        new = q.tree.nodes[2]
        if connect:
            assert torch.allclose(new, goal) and int(q.tree.parent[2]) == 1
        else:
            assert torch.allclose(new, torch.tensor([1.5, 4.0]))  # 0.5 along the straight line


def _answer_counting(rrt, steps):
    """``HACRRT.answer`` that also returns the asks, ``[(layer, rows), ...]``."""
    asks, reply = [], None
    try:
        while True:
            ask = steps.send(reply)
            asks.append((ask.i, ask.s.shape[0]))
            reply = rrt.dist.with_actions(ask.i, ask.s, ask.g)
    except StopIteration as stop:
        return stop.value, asks


@pytest.mark.parametrize(("goal", "interp", "outcome"), [((1.5, 4.5), None, "joins"), ((3.5, 4.5), None, "behind the wall"),
                                                        ((0.5, 4.7), None, "the node reaches it"), ((1.5, 5.0), 2.0, "joins")])
def test_a_checked_node_within_reach_of_the_query_goal_joins_it_in_the_checks_own_ask(goal, interp, outcome):
    """far_door, the oracle: layer 1 heads for the hall's far end; its first node lands 4 cells along, at
    (0.5, 4.5) (2 cells with interp_dist 2). A query goal within layer 0's check of it joins the tree as its
    child, its edge the distance layer 0 gives afresh, with no pass beyond the check (one ask of 3 rows: the
    check, the would-be node toward the layer's goal, toward the query goal); the check is the unscaled one
    (with interp_dist 2 the goal is farther than the scaled threshold of the node's own check). A goal
    behind the wall (the door is 5 cells on) does not join; nor does one the node itself reaches (no copy)."""
    env = PointMazeEnv(maze=HELD_OUT["far_door"], num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=0)
    rrt = HACRRT(connect=True, tie_tol=0.3, interp_dist=interp).setup(PlanningContext(agent, goal_valid=env.is_free))
    goal = torch.tensor(goal)
    q = rrt.new_query(torch.tensor([0.5, 0.5]), goal, Budget(max_time=None, max_iterations=10), torch.Generator())
    far = torch.tensor([0.5, 10.5])  # layer 1's goal (V is G on the point maze)
    _, asks = _answer_counting(rrt, rrt._attempt(q, 1, 0, q.tree.states[0], far, far))
    assert asks == [(1, 1), (0, 3)]  # the root's layer-1 score (the proposal), then the check with its two rows ahead
    assert torch.allclose(q.tree.nodes[1], torch.tensor([0.5, 4.5 if interp is None else 2.5]), atol=1e-4)
    fresh = LearnedDistance(agent)(0, q.tree.states[1:2], goal[None])
    if outcome == "joins":
        assert len(q.tree) == 3 and q.found == 2 and int(q.tree.parent[2]) == 1 and torch.equal(q.tree.nodes[2], goal)
        assert torch.allclose(q.tree.edge_cost[2:3], fresh) and float(fresh[0]) < rrt.thresholds[0]
        if interp is not None:
            assert float(fresh[0]) >= rrt.thresholds[0] * interp / 4.0  # beyond the scaled check of the node itself
    elif outcome == "the node reaches it":
        assert len(q.tree) == 2 and q.found == 1
    else:
        assert len(q.tree) == 2 and q.found == -1


def test_rrt_connect_tests_a_checked_node_against_every_goal_tree_node_in_the_checks_own_ask():
    """rrt_connect with connect: the would-be node's distances to the goal tree's nodes come with its check
    (one ask of 2 + T rows), and the trees join at the goal-tree node it reaches (not the root, behind the wall)."""
    env = PointMazeEnv(maze=HELD_OUT["far_door"], num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=0)
    rrt = HACRRTConnect(connect=True, tie_tol=0.3, interp_dist=None).setup(PlanningContext(agent, goal_valid=env.is_free))
    sp = agent.spaces
    q = rrt.new_query(torch.tensor([0.5, 0.5]), torch.tensor([4.5, 0.5]), Budget(max_time=None, max_iterations=10), torch.Generator())
    for x in ((3.5, 8.5), (1.5, 4.5), (0.5, 9.5)):  # goal-tree nodes; (1.5, 4.5) one cell from where the new node lands
        x = torch.tensor(x)
        q.goal_tree.add(x, sp.f_goal_to_state(x), 0, 1.0)
    far = torch.tensor([0.5, 10.5])
    _, asks = _answer_counting(rrt, rrt._attempt(q, 1, 0, q.tree.states[0], far, far))
    assert asks == [(1, 1), (0, 2 + 4)]
    assert len(q.tree) == 2 and q.link == (1, 2) and q.found == 1
    fresh = LearnedDistance(agent)(0, q.tree.states[1:2], q.goal_tree.nodes[2:3])
    assert q.link_cost == pytest.approx(float(fresh[0]))


def test_a_node_that_connect_joins_is_tested_against_the_query_goal_in_one_ask():
    """connect adds layer 1's goal itself (no check of its own was asked for it): one ask of layer 0 from it
    to the query goal, which then joins it."""
    env = PointMazeEnv(maze=HELD_OUT["far_door"], num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=0)
    rrt = HACRRT(connect=True, tie_tol=0.3).setup(PlanningContext(agent, goal_valid=env.is_free))
    goal = torch.tensor([1.5, 3.5])
    q = rrt.new_query(torch.tensor([0.5, 0.5]), goal, Budget(max_time=None, max_iterations=10), torch.Generator())
    sub = torch.tensor([0.5, 2.5])  # 2 cells from the root: connect's check passes
    joined, asks = _answer_counting(rrt, rrt._connect(q, 0, q.tree.states[0], sub))
    assert joined and asks == [(0, 1), (0, 1)]  # connect's check, then the new node toward the query goal
    assert len(q.tree) == 3 and q.found == 2 and int(q.tree.parent[2]) == 1 and torch.equal(q.tree.nodes[2], goal)


@pytest.mark.parametrize("how", ["connect", "the new node"])
def test_the_node_layers_expansion_stops_once_its_goal_is_in_the_tree(how):
    """far_door, the oracle, block on: once layer 1's goal joins the tree (by connect 2 cells along the hall, or,
    without connect, as the new node itself 4 cells along), the expansion returns with no further ask and no
    further step (the steps left would only find the goal in the tree). A goal not yet reached keeps it going."""
    env = PointMazeEnv(maze=HELD_OUT["far_door"], num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=0)
    rrt = HACRRT(connect=how == "connect", block=True, tie_tol=0.3, interp_dist=None, random_goal_prob=0.0).setup(
        PlanningContext(agent, goal_valid=env.is_free))
    sub = torch.tensor([0.5, 2.5] if how == "connect" else [0.5, 4.5])
    q = rrt.new_query(torch.tensor([0.5, 0.5]), torch.tensor([4.5, 0.5]), Budget(max_time=None, max_iterations=50),
                      torch.Generator().manual_seed(0))
    added, asks = _answer_counting(rrt, rrt._expand(q, 1, sub))
    assert added == 1 and torch.allclose(q.tree.nodes[-1], sub, atol=1e-4)
    assert q.clock.iterations == 1  # one step: no second one began
    # the root's layer-1 score (nearest node and proposal); connect: its layer-0 check of the goal, then the joined
    # node toward the query goal; without connect: the proposal's check (the proposal lands on the goal)
    assert asks == ([(1, 1), (0, 1), (0, 1)] if how == "connect" else [(1, 1), (0, 1)]), asks
    far = torch.tensor([0.5, 10.5])
    q = rrt.new_query(torch.tensor([0.5, 0.5]), torch.tensor([4.5, 0.5]), Budget(max_time=None, max_iterations=50),
                      torch.Generator().manual_seed(0))
    assert rrt.answer(rrt._expand(q, 1, far)) >= 2  # (the hall's far end: more than one node on the way)


@pytest.mark.parametrize("tie_tol", [None, 0.3])
def test_the_score_cache_gives_the_nearest_node_of_a_fresh_pass_as_the_tree_grows(tie_tol):
    torch.manual_seed(0)
    agent = make_agent(3, 5)  # untrained networks
    rrt = HACRRT(tie_tol=tie_tol).setup(PlanningContext(agent))
    dist = LearnedDistance(agent)
    goal = torch.tensor([9.5, 9.5])
    q = rrt.new_query(torch.tensor([1.5, 1.5]), goal, Budget(max_time=None, max_iterations=10), torch.Generator())
    points = ENV.sample_free(60, torch.Generator().manual_seed(2))
    for n, p in enumerate(points):
        rrt._add(q, p, 0, 1.0)
        if n % 7 == 0:
            for i, g in ((2, goal), (1, torch.tensor([3.0, 7.0]))):
                j, _ = rrt.answer(rrt._nearest(q, i, g))
                want, d = dist.nearest(i, q.tree.states, g, tie_tol)
                assert float(d[j]) <= float(d[want]) + (tie_tol or 0) + 1e-5 and (tie_tol is not None or j == want)
                assert torch.allclose(rrt.answer(rrt._scores(q, i, g)).d, d, atol=1e-5)


def test_rrt_connect_joins_a_goal_tree_grown_with_the_check_in_the_walking_direction():
    """Layer 0 reaches a point only from below it (a one-way ramp: rows may only increase): the
    goal tree grown from row 9.5 keeps only points above the goal-tree node they lead to, and the
    joined plan climbs row by row."""

    def q0(s, g, a):
        ok = (g[..., 0] >= s[..., 0] - 0.25) & ((g - s).norm(dim=-1) < 1.5)  # up, and within one action
        return torch.where(ok, torch.full(ok.shape, -1.0), torch.full(ok.shape, -5.0))

    agent = plane_agent(2, 5, ENV, q0=q0)
    rrt = HACRRTConnect(goal_bias=1.0, interp_dist=1.0, scale_threshold=False, tie_tol=None, block=True, n_steps=1)
    rrt.setup(PlanningContext(agent))
    plan = rrt.solve(torch.tensor([1.5, 5.5]), torch.tensor([9.5, 5.5]), budget=Budget(max_time=None, max_iterations=400),
                     rng=torch.Generator().manual_seed(0))
    assert plan.status is Status.EXACT
    q = rrt.last_query
    assert len(q.goal_tree) > 1 and q.link[1] >= 0
    gt = q.goal_tree
    for k in range(1, len(gt)):  # each goal-tree point lies at or below (smaller row than) the node it reaches
        assert float(gt.nodes[k, 0]) <= float(gt.nodes[int(gt.parent[k]), 0]) + 0.25
    rows = torch.cat([torch.tensor([[1.5, 5.5]]), plan.waypoints])[:, 0]
    assert bool((rows[1:] >= rows[:-1] - 0.25).all()) and torch.allclose(plan.waypoints[-1], torch.tensor([9.5, 5.5]))


def test_node_layer_must_name_a_layer_with_one_below():
    agent = OracleAgent(ENV, 3, 5, buffer_states=0)
    for bad in (0, 3, -3):
        with pytest.raises(ValueError, match="node_layer must be in"):
            HACRRT(node_layer=bad).setup(PlanningContext(agent))
    with pytest.raises(ValueError, match="rewire .* needs node_layer=1"):
        HACRRT(node_layer=2, rewire=True).setup(PlanningContext(agent))
    with pytest.raises(ValueError, match="set planner.smooth_layer >= 1"):
        HACRRT(node_layer=2, smooth=True, smooth_layer=0).setup(PlanningContext(agent))


@pytest.mark.parametrize("name, node_layer, ask_ahead", [("rrt", -1, False), ("rrt_fine", 1, True), ("rrt_top", 1, True),
                                                          ("rrt_l1", 1, True), ("rrt_paper", 1, True), ("rrt_connect", 1, True)])
def test_each_shipped_rrt_config_s_tree_is_the_layer_it_was_measured_with(name, node_layer, ask_ahead):
    """planner=rrt's nodes are the top layer's; the configs measured on layer 1's nodes (the paper's granularity)
    keep them through rrt_fine, whatever rrt's defaults become."""
    p = _planner_cfg(name).planner
    assert (p.node_layer, p.ask_ahead) == (node_layer, ask_ahead)


def test_planner_rrt_s_shortcut_and_walk_default_to_the_layer_below_its_nodes():
    """With the top layer's nodes (3 layers) a path shortcut by default uses layer 1's check, the one its hops
    passed, and layers 0-1 walk it; a layer that cannot be trusted with those hops is refused."""
    env, agent, (starts, goals) = _world("u_detour")
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    planner = make_planner(_planner_cfg("rrt", "planner.smooth=true").planner).setup(ctx)
    assert planner.smooth_layer == 1
    plan = planner.solve(starts[0], goals[0], budget=Budget(max_time=None, max_iterations=300), rng=torch.Generator().manual_seed(0))
    assert plan.status is Status.EXACT and plan.layer == 1
    assert make_planner(_planner_cfg("rrt_fine", "planner.smooth=true").planner).setup(ctx).smooth_layer == 0
    with pytest.raises(ValueError, match="set planner.execute_layer >= 1 or null"):
        make_planner(_planner_cfg("rrt", "planner.execute_layer=0").planner).setup(ctx)


def test_planner_rrt_replans_by_default_and_the_paper_settings_do_not():
    assert replan_setting(_planner_cfg("rrt")) is True
    assert replan_setting(_planner_cfg("rrt", "execute.replan=false")) is False
    assert replan_setting(_planner_cfg("rrt_paper")) is False
    assert replan_setting(_planner_cfg("vanilla")) is False
    assert replan_setting(_planner_cfg("vanilla", "execute.replan=true")) is True
    paper = _planner_cfg("rrt_paper").planner
    assert (paper.connect, paper.block, paper.tie_tol) == (False, False, None)
    assert "replan" not in OmegaConf.to_container(paper) or make_planner(paper) is not None  # not a planner argument


@pytest.mark.parametrize("name, replans", [("rrt_top", True), ("rrt_l1", True), ("rrt", True), ("rrt_connect", True),
                                            ("prm", False), ("prm_l1", False), ("prm_top", False)])
def test_each_planner_config_s_own_replan_default(name, replans):
    """``execute.replan: null`` follows the planner config (``conf/evaluate.yaml``): on for ``rrt`` and every config
    built on it but the paper's, off for the PRMs (closed loop already); an explicit value always wins."""
    assert replan_setting(_planner_cfg(name)) is replans
    assert replan_setting(_planner_cfg(name, f"execute.replan={str(not replans).lower()}")) is (not replans)


@pytest.mark.parametrize("name", ["rrt", "rrt_fine", "rrt_connect"])
def test_batched_solves_in_lockstep_give_each_query_the_plan_of_its_own_solve(name):
    """``solve_many``: B searches in lockstep, their asks of one layer answered in one pass. Each plan
    (status, waypoints, cost, the pairs it asked for) is the one ``solve`` gives with that query's own
    generator, the hook sees each query's own tree, and the batch makes fewer network passes."""
    env, agent, (starts, goals) = _world("u_detour")
    starts, goals = starts[:6], goals[:6]
    planner = make_planner(_planner_cfg(name).planner).setup(PlanningContext(agent, goal_valid=env.is_free))
    budget = Budget(max_time=None, max_iterations=60)
    calls, depth = [], [0]

    def counted(f):  # a call of the agent's pi or pi_and_Q, not one inside another: one network pass round
        def call(*a, **k):
            if not depth[0]:
                calls.append(1)
            depth[0] += 1
            try:
                return f(*a, **k)
            finally:
                depth[0] -= 1
        return call

    agent.pi, agent.pi_and_Q = counted(agent.pi), counted(agent.pi_and_Q)
    seen = {}
    batched = planner.solve_many(starts, goals, budget=budget, rng=torch.Generator().manual_seed(3),
                                 each=lambda b, p: seen.setdefault(b, len(planner.planner_data().nodes)))
    passes = len(calls)
    seeds = torch.randint(0, 2**62, (6,), generator=torch.Generator().manual_seed(3))
    calls.clear()
    single = [planner.solve(s, g, budget=budget, rng=torch.Generator().manual_seed(int(x))) for s, g, x in zip(starts, goals, seeds)]
    assert passes < len(calls)
    assert {p.status for p in batched} == {Status.EXACT}
    for b, (x, y) in enumerate(zip(batched, single)):
        assert x.status == y.status and x.layer == y.layer
        assert x.waypoints.shape == y.waypoints.shape and torch.allclose(x.waypoints, y.waypoints, atol=1e-5)
        assert x.cost == pytest.approx(y.cost, abs=1e-4)
        assert (x.stats.q_evals, x.stats.pi_evals, x.stats.iterations) == (y.stats.q_evals, y.stats.pi_evals, y.stats.iterations)
        assert seen[b] == y.stats.nodes


def test_a_shared_clock_counts_only_the_time_a_batch_gives_its_query():
    from planners.base import SharedClock

    clock = SharedClock(Budget(max_time=1.0))
    sum(range(10**5))  # wall time passes outside the query's search: not its time
    assert clock.elapsed == 0.0 and not clock.exhausted()
    clock.start()
    sum(range(10**5))  # its own search running: its time, counted live
    assert clock.elapsed > 0.0
    clock.stop()
    ran = clock.elapsed
    sum(range(10**5))
    assert clock.elapsed == ran
    clock.spend(0.6)
    assert not clock.exhausted()
    clock.spend(0.5)
    assert clock.exhausted()


@pytest.mark.parametrize(("name", "maze"), [("rrt_fine", "u_detour"), ("rrt_fine", "spiral"), ("rrt_connect", "u_detour")])
def test_a_lazy_check_returns_only_edges_that_pass_it_and_kills_what_hangs_below_a_failed_one(name, maze):
    """planner.lazy: nodes join unchecked and a found path's edges are checked afterwards. With layer 1 moved
    2 cells along the straight line (which cuts wall corners), many unchecked nodes fail: every edge of every
    plan (exact or approximate) still passes layer 0's check, a path edge's cost is its checked distance
    (not the provisional threshold), the dead nodes include all their descendants, and on the U-shaped
    detour every plan of planner=rrt_fine is exact (rrt_connect: the start tree's edges are the lazy ones)."""
    env, agent, (starts, goals) = _world(maze)
    planner = make_planner(_planner_cfg(name, "planner.interp_dist=2.0", "planner.lazy=true").planner)
    planner.setup(PlanningContext(agent, goal_valid=env.is_free))
    dist, thr, killed, exact = LearnedDistance(agent), agent.H - 0.5, 0, 0
    for s, g in zip(starts, goals):
        plan = planner.solve(s, g, budget=Budget(max_time=None, max_iterations=300), rng=torch.Generator().manual_seed(0))
        q = planner.last_query
        pts = torch.cat([s[None], plan.waypoints])
        d = dist(0, pts[:-1], pts[1:])
        assert bool((d[:-1] < thr).all()), (maze, d)  # the last hop: to the goal (reached, or not for an approximate plan)
        exact += plan.status is Status.EXACT
        if plan.status is Status.EXACT:
            path = q.tree.path_to(q.found)[1:]
            checked = dist(0, q.tree.states[q.tree.parent[path]], q.tree.nodes[path])
            assert torch.allclose(q.tree.edge_cost[path], checked, atol=1e-4) and not set(path) & set(q.unchecked)
        dead = torch.zeros(len(q.tree), dtype=torch.bool)
        dead[list(q.dead)] = True
        has_parent = q.tree.parent >= 0
        assert not bool((has_parent & dead[q.tree.parent.clamp(min=0)] & ~dead).any())  # no live child of a dead node
        killed += len(q.dead)
    assert killed > 0  # the lazy check did turn nodes down
    assert (name, maze) != ("rrt_fine", "u_detour") or exact == len(starts)


def test_lazy_refuses_the_options_that_need_the_check_at_once():
    with pytest.raises(ValueError, match="planner.rewire=false"):
        HACRRT(lazy=True, rewire=True)
    with pytest.raises(ValueError, match="planner.interp_retries=0"):
        HACRRT(lazy=True, interp_retries=2)


class _CheckAlone(HACRRT):
    """HAC-RRT whose collision check asks for nothing more (the check of each layer before scores were asked with it);
    the would-be node's distances to the join targets come in an ask of their own."""

    def _check(self, q, i, j, s, v, g):
        d = float((yield _Ask(i - 1, s.unsqueeze(0), v.unsqueeze(0)))[0][0])
        if i != self.node_layer or not self.connect:
            return d, None, None
        w = self.context.spaces.f_goal_to_state(self.context.spaces.f_subgoal_to_goal(v))
        t = self._targets(q)
        return d, None, (yield _Ask(i - 1, w.expand(len(t), -1), t))[0]


@pytest.mark.parametrize(("maze", "name"), [("spiral", "rrt_fine"), ("u_detour", "rrt_fine"), ("spiral", "rrt")])
def test_scores_asked_with_a_check_are_those_a_fresh_pass_gives_and_change_no_plan(maze, name):
    """The node layer's check also scores the would-be node toward the layer's goal (what the next step's
    connect check asks of it), and a check above the node layer is the first pass of the expansion below
    it; with ``ask_ahead`` the same round also scores the would-be node at the layers above toward their
    open expansions' goals, and a check above the node layer scores every node at the layers below too.
    The top's check also asks what connect needs once its subgoal joins (the join targets from its node).
    Every cached score after a solve equals a fresh pass over the tree, the plans (one query at a time,
    and 4 in lockstep) are those of a check that asks for nothing more, and each step takes fewer rounds
    of waiting on the networks. rrt: the top layer's nodes, whose goals are in G (the check's goal
    turned into V)."""
    env, agent, (starts, goals) = _world(maze)
    cfg = OmegaConf.to_container(_planner_cfg(name).planner)
    kw = {k: v for k, v in cfg.items() if k not in ("name", "replan", "label", "ask_ahead")}
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    planners = (HACRRT(**kw, ask_ahead=True).setup(ctx), HACRRT(**kw).setup(ctx), _CheckAlone(**kw).setup(ctx))
    dist = LearnedDistance(agent)
    rounds, joins = [0, 0, 0], [0, 0]  # joins: the rounds a connect node spends on its targets
    for k, planner in enumerate(planners[:2]):
        def counted(q, ask=planner._ask_targets, k=k):
            joins[k] += 1
            return (yield from ask(q))
        planner._ask_targets = counted
    for s, g in zip(starts, goals):
        plans = [p.solve(s, g, budget=Budget(max_time=None, max_iterations=300), rng=torch.Generator().manual_seed(0))
                 for p in planners]
        for p in plans:
            assert p.status is Status.EXACT
            assert torch.equal(p.waypoints, plans[-1].waypoints) and p.cost == plans[-1].cost
        rounds = [n + p.stats.rounds for n, p in zip(rounds, plans)]
        for planner in planners[:2]:
            q = planner.last_query
            for (i, key), sc in q.scores.items():
                n = len(sc.d)
                d, a = dist.with_actions(i, q.tree.states[:n], torch.tensor(key).expand(n, -1))
                assert torch.equal(sc.d, d) and torch.equal(sc.a, a), (i, key)
    batched = [p.solve_many(starts[:4], goals[:4], budget=Budget(max_time=None, max_iterations=300), rng=torch.Generator().manual_seed(1))
               for p in planners]
    for x, y, z in zip(*batched):
        assert x.status is y.status is z.status and torch.equal(x.waypoints, z.waypoints) and torch.equal(y.waypoints, z.waypoints)
        assert x.cost == y.cost == z.cost
    if name == "rrt_fine":
        assert rounds[0] < 0.85 * rounds[1] and rounds[1] < 0.85 * rounds[2], rounds
        assert joins[0] < 0.7 * joins[1], joins  # the top's check asked them for its subgoal's node
    else:  # (rrt, the top layer's nodes: 1-2 iterations, mostly connects; no layer above its nodes)
        assert rounds[0] <= rounds[1] <= rounds[2], rounds


def test_a_score_asked_ahead_fills_its_row_and_only_the_others_are_asked():
    """``_scores`` on a cache three nodes behind, the newest node's row asked ahead (with its check): one
    ask for the other two rows, in tree order, and the table that of a fresh pass."""
    env, agent, _ = _world("spiral")
    rrt = HACRRT().setup(PlanningContext(agent))
    dist = LearnedDistance(agent)
    g = torch.tensor([4.5, 4.5])
    q = rrt.new_query(torch.tensor([1.5, 1.5]), g, Budget(max_time=None, max_iterations=10), torch.Generator())
    for p in env.sample_free(4, torch.Generator().manual_seed(3)):
        rrt._add(q, p, 0, 1.0)
    rrt.answer(rrt._scores(q, 1, g))  # nodes 0..4 scored
    for p in env.sample_free(3, torch.Generator().manual_seed(4)):
        rrt._add(q, p, 0, 1.0)
    d7, a7 = dist.with_actions(1, q.tree.states[7:8], g[None])
    q.ahead = {(1, tuple(g.tolist())): {7: (d7[0], a7[0])}}
    steps, asked = rrt._scores(q, 1, g), []
    ask = next(steps)
    asked.append(ask.s)
    try:
        steps.send(dist.with_actions(ask.i, ask.s, ask.g))
    except StopIteration as stop:
        sc = stop.value
    assert len(asked) == 1 and torch.equal(asked[0], q.tree.states[5:7])
    d, a = dist.with_actions(1, q.tree.states, g.expand(len(q.tree), -1))
    assert torch.equal(sc.d, d) and torch.equal(sc.a, a)


def test_rrt_connect_grows_both_trees_in_lockstep_and_needs_fewer_rounds():
    """planner=rrt_connect as shipped, the oracle on the 55x55 FourRooms (30 cross-room pairs, the long chains of
    layer-1 nodes): the goal tree grows while the start tree does (the two trees' asks answered in the same
    rounds), so the chains meet in between: far fewer rounds than planner=rrt_fine on the same queries (exact
    counts), every plan exact, and the trees joined at goal-tree nodes."""
    from planners.comparison import cross_room_pairs

    env = PointMazeEnv(resize_factor=5, num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 7, buffer_states=0)
    for starts, goals in [cross_room_pairs(env.sample_start, env.sample_free, env.room_of, 30, 2024)]:
        ctx = PlanningContext(agent, goal_valid=env.is_free)
        maze = "four_rooms_x5"
        rrt, connect = (make_planner(_planner_cfg(n).planner).setup(ctx) for n in ("rrt_fine", "rrt_connect"))
        rounds = {"rrt_fine": 0, "rrt_connect": 0}
        grown = used = 0
        for k, (s, g) in enumerate(zip(starts, goals)):
            for name, planner in (("rrt_fine", rrt), ("rrt_connect", connect)):  # each query its own seed (bench/plan_speed.py's)
                plan = planner.solve(s, g, budget=Budget(max_time=None, max_iterations=300), rng=torch.Generator().manual_seed(k))
                assert plan.status is Status.EXACT
                rounds[name] += plan.stats.rounds
            q = connect.last_query
            grown += len(q.goal_tree) > 1
            used += q.link[1] > 0  # the trees joined at a goal-tree node other than the goal itself
        assert rounds["rrt_connect"] < 0.6 * rounds["rrt_fine"], (maze, rounds)
        assert grown >= 25 and used >= 15, (maze, grown, used)


def test_rrt_connect_checks_a_goal_tree_point_in_the_round_that_scores_the_next_one():
    """The goal side asks one pass of layer 1 (goal-tree nodes toward the target, the pending point included)
    and, from the second round on, the pending point's check and join of layer 0 in the same ask."""
    env, agent, _ = _world("far_door")
    rrt = make_planner(_planner_cfg("rrt_connect").planner).setup(PlanningContext(agent, goal_valid=env.is_free))
    q = rrt.new_query(torch.tensor([0.5, 0.5]), torch.tensor([0.5, 10.5]), Budget(max_time=None, max_iterations=50),
                      torch.Generator().manual_seed(0))
    side = rrt._goal_side(q)
    first = side.send(None)
    assert [p.i for p in first.parts()] == [1] and first.s.shape[0] == 1  # the goal tree's root toward the target
    d, a = rrt._answer_round([first])[0]
    second = side.send((d, a))
    assert [p.i for p in second.parts()] == [1, 0]
    assert second.s.shape[0] == 2  # the root and the pending point, as if it joined
    assert second.extra[0].s.shape[0] == 1 + len(q.tree)  # its check, then every start-tree node's join
    side.send(rrt._answer_round([second])[0])
    assert len(q.goal_tree) == 2  # the far-door hall is clear: the check passed, the point joined


def test_threshold_margin_sets_the_default_checks_and_a_bad_margin_is_refused():
    """Null thresholds are H - threshold_margin for every layer below the top: rrt_fine's H - 0.5, rrt_connect's H - 0.9."""
    env, agent, _ = _world("far_door")  # H = 5, 3 layers
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    assert make_planner(_planner_cfg("rrt_fine").planner).setup(ctx).thresholds == [4.5, 4.5]
    assert make_planner(_planner_cfg("rrt_connect").planner).setup(ctx).thresholds == pytest.approx([4.1, 4.1])
    assert make_planner(_planner_cfg("rrt_connect", "planner.thresholds=3").planner).setup(ctx).thresholds == [3.0, 3.0]
    with pytest.raises(ValueError, match="threshold_margin must be >= 0"):
        HACRRT(threshold_margin=-1)
    with pytest.raises(ValueError, match="threshold_margin must be below H=5"):
        HACRRT(threshold_margin=5).setup(ctx)
