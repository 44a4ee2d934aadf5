"""HAC-RRT, step by step (paper Algorithms 1-4), on scripted agents whose answers are known."""

import pytest
import torch

from envs.point_maze import PointMazeEnv
from planners.base import Budget, PlanningContext, Status
from planners.distance import LearnedDistance
from planners.rrt import HACRRT
from planners.tree import Tree
from tests.helpers import make_agent, plane_agent

ENV = PointMazeEnv(num_envs=1, seed=0)
BUDGET = Budget(max_time=None, max_iterations=2000)


def _rrt(agent, **kw):
    return HACRRT(**kw).setup(PlanningContext(agent))


def _start(rrt, goal):
    """The query state ``solve`` starts from (for testing single steps)."""
    return rrt.new_query(torch.tensor([1.5, 1.5]), goal, BUDGET, torch.Generator().manual_seed(0))


def test_goal_bias_and_random_goal_probability():
    agent = plane_agent(3, 5, ENV)
    g = torch.tensor([9.5, 9.5])
    for bias in (0.0, 0.3, 1.0):
        rrt = _rrt(agent, goal_bias=bias, random_goal_prob=0.25)
        q = _start(rrt, g)
        top = [rrt._select_goal(q, 2, g) for _ in range(2000)]
        frac = sum(x is g for x in top) / 2000
        assert abs(frac - bias) < 0.04
        others = torch.stack([x for x in top if x is not g] or [g])
        assert bool(((others >= 0) & (others <= 11)).all())  # uniform in G's bounds
        low = [rrt._select_goal(q, 1, g) for _ in range(2000)]
        assert abs(sum(x is not g for x in low) / 2000 - 0.25) < 0.04


def test_batched_nearest_node_matches_the_loop_of_algorithm_3():
    torch.manual_seed(0)
    agent = make_agent(3, 5)  # untrained networks: no ties
    dist = LearnedDistance(agent)
    states = ENV.sample_free(500, torch.Generator().manual_seed(1))
    for i, goal in ((2, torch.tensor([9.5, 9.5])), (1, torch.tensor([3.0, 7.0])), (0, torch.tensor([1.0, 1.0]))):
        best, d_best = None, float("inf")
        for j in range(len(states)):  # Algorithm 3, one node at a time
            s = states[j : j + 1]
            with torch.no_grad():
                d = -float(agent.Q(i, s, goal[None], agent.pi(i, s, goal[None]), reduce="min"))
            if d < d_best:
                best, d_best = j, d
        j, _ = dist.nearest(i, states, goal, tie_tol=None)
        assert j == best
        j, d = dist.nearest(i, states, goal)  # with tie-breaking: one of the (near-)ties of the loop's answer
        assert float(d[j]) <= d_best + 1e-4


def test_nearest_breaks_flat_q_ties_with_the_layer_below():
    agent = plane_agent(3, 5, ENV)
    dist = LearnedDistance(agent)
    goal = torch.tensor([5.0, 5.0])
    states = torch.tensor([[5.0, 1.0], [5.0, 4.0], [5.0, 3.0]])  # all within one layer-2 action: Q_2 = 0
    j, d = dist.nearest(2, states, goal)
    assert torch.equal(d, torch.zeros(3))
    assert j == 1  # layer 1 / layer 0 tell them apart: 1 away beats 2 and 4 away


def test_ties_left_by_every_layer_go_to_the_newest_node_and_with_the_plain_loop_to_the_oldest():
    """Two nodes equally far from the goal at every layer: with ``tie_tol`` the newest (highest index) wins, as
    the README says; ``tie_tol=None`` is Algorithm 3's plain loop, whose first minimum is the oldest. The
    planner's cached ``_nearest`` picks as ``LearnedDistance.nearest`` does."""
    agent = plane_agent(3, 5, ENV)
    dist = LearnedDistance(agent)
    goal = torch.tensor([5.0, 5.0])
    states = agent.spaces.f_goal_to_state(torch.tensor([[5.0, 3.0], [5.0, 7.0]]))
    for tol in (1e-4, 0.3, 0.0):
        assert dist.nearest(2, states, goal, tie_tol=tol)[0] == 1
    assert dist.nearest(2, states, goal, tie_tol=None)[0] == 0
    for tol, want in ((1e-4, 1), (0.3, 1), (None, 0)):
        rrt = _rrt(agent, tie_tol=tol)
        q = rrt.new_query(states[0], goal, BUDGET, torch.Generator())
        rrt._add(q, torch.tensor([5.0, 7.0]), 0, 1.0)
        assert rrt.answer(rrt._nearest(q, 2, goal.clone()))[0] == want  # (the node, its proposal)


def test_interp_retries_tries_a_rejected_subgoal_again_at_half_the_distance():
    """Layer 0 reaches only what lies within 1.5 (``-Q_0`` 1, else 4 against the threshold 3): layer 1's subgoals
    2 away are all rejected; with one retry each comes back at 1 away along the same line and passes."""
    q0 = lambda s, g, a: torch.where((g - s[..., :2]).norm(dim=-1) > 1.5, -4.0, -1.0)  # noqa: E731
    agent = plane_agent(2, 5, ENV, q0=q0)
    s, g = torch.tensor([1.5, 1.5]), torch.tensor([1.5, 9.5])
    kw = dict(interp_dist=2.0, thresholds=3.0, scale_threshold=False, goal_bias=1.0, random_goal_prob=0.0)
    rrt = _rrt(agent, interp_retries=0, **kw)
    plan = rrt.solve(s, g, budget=Budget(max_time=None, max_iterations=50), rng=torch.Generator())
    assert plan.status is Status.FAILED and plan.stats.nodes == 1
    rejected = rrt.planner_data().rejected
    assert len(rejected) and torch.allclose((rejected - s).norm(dim=-1), torch.tensor(2.0))
    rrt = _rrt(agent, interp_retries=1, **kw)
    plan = rrt.solve(s, g, budget=Budget(max_time=None, max_iterations=50), rng=torch.Generator())
    assert plan.status is Status.EXACT
    tree = rrt.tree
    edges = tree.edges()
    hops = (tree.nodes[edges[:, 1]] - tree.nodes[edges[:, 0]]).norm(dim=-1)
    assert len(hops) >= 7 and torch.allclose(hops[:-1], torch.tensor(1.0))  # each node 1 further (the last: to the goal)


def test_layer1_interpolates_and_scales_layer0_threshold():
    g = torch.tensor([8.0, 1.5])
    s = torch.tensor([1.5, 1.5])
    agent = plane_agent(2, 5, ENV, q0=lambda s, g, a: torch.full(s.shape[:-1], -1.0))  # layer 0: always 1 away
    rrt = _rrt(agent, interp_dist=1.0, thresholds=3.0, goal_bias=1.0, random_goal_prob=0.0)
    v, frac, gap = rrt._propose(1, s, g)  # layer 1 proposes s + 5 toward g: interpolated to 1 away
    assert torch.allclose(v, torch.tensor([2.5, 1.5]))
    assert frac == pytest.approx(0.2) and gap == pytest.approx(5.0)
    # threshold 3 x 0.2 = 0.6 < 1: every sample is rejected, the tree never grows
    plan = rrt.solve(s, g, budget=Budget(max_time=None, max_iterations=50), rng=torch.Generator())
    assert plan.status is Status.FAILED and plan.stats.nodes == 1
    # interpolating the whole way (fraction 1): threshold 3 > 1, samples are accepted
    plan = _rrt(agent, interp_dist=10.0, thresholds=3.0).solve(s, g, budget=BUDGET, rng=torch.Generator())
    assert plan.status is Status.EXACT


def test_reachability_check_is_the_collision_check():
    """Layer 0's critic forbids column > 6 (a wall only it knows): no node ever lands there."""

    def q0(s, g, a):
        return torch.where(g[..., 1] > 6.0, torch.full(g.shape[:-1], -5.0), torch.zeros(g.shape[:-1]))

    agent = plane_agent(3, 5, ENV, q0=q0)
    rrt = _rrt(agent, goal_bias=0.3, random_goal_prob=0.3)
    plan = rrt.solve(torch.tensor([1.5, 1.5]), torch.tensor([1.5, 9.5]), budget=Budget(max_time=None, max_iterations=300),
                     rng=torch.Generator().manual_seed(0))
    nodes = rrt.planner_data().nodes
    assert len(nodes) > 20
    assert bool((nodes[:, 1] <= 6.0).all())
    assert plan.status is Status.APPROXIMATE
    # and without that wall it gets there
    plan = _rrt(plane_agent(3, 5, ENV)).solve(torch.tensor([1.5, 1.5]), torch.tensor([1.5, 9.5]), budget=BUDGET,
                                             rng=torch.Generator().manual_seed(0))
    assert plan.status is Status.EXACT


def test_nodes_stay_where_the_buffer_has_been_with_support_radius():
    """Layer 0's buffer only holds states with column <= 6: with ``support_radius`` no node lands
    farther than that radius from them, and the goal at column 9.5 is out of reach."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from envs import keys

    agent = plane_agent(3, 5, ENV)
    pos = torch.rand(3000, 2, generator=torch.Generator().manual_seed(0)) * torch.tensor([11.0, 6.0])
    buf = TensorDictReplayBuffer(storage=LazyTensorStorage(3000))
    buf.extend(TensorDict({keys.T_STATE: pos}, batch_size=[3000]))
    agent.layers[0].buffer = buf
    rrt = _rrt(agent, goal_bias=0.3, random_goal_prob=0.3, support_radius=0.5)
    plan = rrt.solve(torch.tensor([1.5, 1.5]), torch.tensor([1.5, 9.5]), budget=Budget(max_time=None, max_iterations=300),
                     rng=torch.Generator().manual_seed(0))
    nodes = rrt.planner_data().nodes
    assert len(nodes) > 20 and bool((nodes[:, 1] <= 6.5).all())
    assert plan.status is Status.APPROXIMATE
    snap = _rrt(agent, goal_bias=0.3, random_goal_prob=0.3, support_radius=0.5, snap_to_support=True)
    plan = snap.solve(torch.tensor([1.5, 1.5]), torch.tensor([1.5, 9.5]), budget=Budget(max_time=None, max_iterations=300),
                      rng=torch.Generator().manual_seed(0))
    inner = plan.waypoints[:-1]  # every waypoint but the goal is one of the buffer's states
    assert len(inner) >= 1 and bool((inner.unsqueeze(1) == pos).all(-1).any(-1).all())
    with pytest.raises(ValueError, match="set support_radius too"):
        _rrt(agent, snap_to_support=True)
    agent.layers[0].buffer = None
    with pytest.raises(ValueError, match="support_radius needs layer 0's replay buffer"):
        _rrt(agent, support_radius=0.5)


def test_support_layer_and_support_points_pick_which_buffer_states_count():
    """``support_layer``: whose replay buffer says where the agent has been (layer 1's covers the whole maze,
    layer 0's only columns <= 6: the goal at column 9.5 is reached with the one, not the other);
    ``support_points``: that many of its states, evenly strided."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from envs import keys

    agent = plane_agent(3, 5, ENV)
    gen = torch.Generator().manual_seed(0)
    for layer, cols in ((0, 6.0), (1, 11.0)):
        pos = torch.rand(3000, 2, generator=gen) * torch.tensor([11.0, cols])
        buf = TensorDictReplayBuffer(storage=LazyTensorStorage(3000))
        buf.extend(TensorDict({keys.T_STATE: pos}, batch_size=[3000]))
        agent.layers[layer].buffer = buf
    budget, s, g = Budget(max_time=None, max_iterations=300), torch.tensor([1.5, 1.5]), torch.tensor([1.5, 9.5])
    status = {}
    for layer in (0, 1):
        rrt = _rrt(agent, goal_bias=0.3, random_goal_prob=0.3, support_radius=0.5, support_layer=layer)
        status[layer] = rrt.solve(s, g, budget=budget, rng=torch.Generator().manual_seed(0)).status
    assert status == {0: Status.APPROXIMATE, 1: Status.EXACT}
    few = _rrt(agent, support_radius=0.5, support_layer=1, support_points=100)
    every = agent.layers[1].buffer.storage[torch.linspace(0, 2999, 100).long()][keys.T_STATE]
    assert torch.equal(few._support, every)
    with pytest.raises(ValueError, match="support_layer must be in"):
        _rrt(agent, support_radius=0.5, support_layer=3)


def test_smoothing_shortcuts_to_reachable_waypoints():
    agent = plane_agent(3, 5, ENV)
    s, g = torch.tensor([1.5, 1.5]), torch.tensor([9.5, 9.5])
    raw = _rrt(agent, goal_bias=0.3).solve(s, g, budget=BUDGET, rng=torch.Generator().manual_seed(2))
    smooth = _rrt(agent, goal_bias=0.3, smooth=True).solve(s, g, budget=BUDGET, rng=torch.Generator().manual_seed(2))
    assert smooth.status is Status.EXACT and len(smooth.waypoints) < len(raw.waypoints)
    pts = torch.cat([s[None], smooth.waypoints])
    d = LearnedDistance(agent)(0, pts[:-1], pts[1:])
    assert bool((d < 4.5).all())


@pytest.mark.parametrize("smooth_layer, threshold, kept", [(-1, None, [0, 2, 3]), (1, None, [0, 2, 3]), (0, None, [0, 1, 3]),
                                                            (-1, 4.7, [0, 3])])
def test_the_shortcut_threshold_defaults_to_the_smoothing_layers_own(smooth_layer, threshold, kept):
    """``smooth_threshold: null``: the top layer shortcuts where ``-Q < H - 0.5`` (4.5 here), a lower layer at
    its own collision-check threshold (``thresholds[m]``); a given ``smooth_threshold`` replaces both."""
    agent = plane_agent(3, 5, ENV)
    rrt = _rrt(agent, smooth=True, smooth_layer=smooth_layer, thresholds=[3.0, 4.3], smooth_threshold=threshold)
    rrt.dist.from_one = lambda i, s, later: torch.tensor([2.9, 4.2, 4.6]) if len(later) == 3 else torch.zeros(len(later))
    points = torch.tensor([[1.5, 1.5], [2.5, 1.5], [3.5, 1.5], [4.5, 1.5]])
    assert torch.equal(rrt._shortcut(points), points[kept])


def test_tree_costs_match_a_loop_and_rewiring_keeps_a_consistent_tree():
    t = Tree(2, 2, "cpu", capacity=2)
    for j, (p, c) in enumerate([(-1, 0.0), (0, 1.0), (1, 2.0), (0, 0.5), (3, 4.0), (2, 1.5)]):
        t.add(torch.tensor([float(j), 0.0]), torch.zeros(2), p, c)
    assert torch.allclose(t.costs(), torch.tensor([0.0, 1.0, 3.0, 0.5, 4.5, 4.5]))
    assert t.path_to(5) == [0, 1, 2, 5]
    agent = plane_agent(3, 5, ENV)
    rrt = _rrt(agent, goal_bias=0.2, rewire=True)
    plan = rrt.solve(torch.tensor([1.5, 1.5]), torch.tensor([9.5, 9.5]), budget=BUDGET, rng=torch.Generator().manual_seed(0))
    assert plan.status is Status.EXACT
    tree = rrt.tree
    costs = tree.costs()
    for j in range(1, len(tree)):
        tree.path_to(j)  # no cycles
        assert costs[j] >= costs[tree.parent[j]] - 1e-5


def test_bad_settings_say_what_to_change():
    with pytest.raises(ValueError, match="goal_bias"):
        HACRRT(goal_bias=1.5)
    with pytest.raises(ValueError, match="interp_dist"):
        HACRRT(interp_dist=0)
    with pytest.raises(ValueError, match="tie_tol"):
        HACRRT(tie_tol=-1)
    with pytest.raises(ValueError, match="layers >= 2"):
        _rrt(plane_agent(1, 5, ENV))
    with pytest.raises(ValueError, match="one value per layer"):
        _rrt(plane_agent(3, 5, ENV), thresholds=[1.0])
