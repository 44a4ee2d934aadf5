"""The planner contract, checked for every planner on the exact oracle agent (no training)."""

import pytest
import torch

from envs.grid_maze import is_free
from envs.point_maze import PointMazeEnv
from hac.oracle import OracleAgent
from hac.policy import HierarchicalPolicy
from hac.specs import with_policy_state
from planners import PLANNERS
from planners.base import Budget, PlanningContext, Status
from planners.comparison import cross_room_pairs
from planners.distance import LearnedDistance
from planners.executor import execute

SETTINGS = {  # resize factor -> (H, planner kwargs)
    1: (5, {"vanilla": {}, "rrt": {"interp_dist": 1.0, "interp_retries": 2}, "prm": {"n_nodes": 300, "max_dist": 4.0}}),
    5: (7, {"vanilla": {}, "rrt": {"interp_dist": 3.0, "interp_retries": 2}, "prm": {"n_nodes": 300, "max_dist": 6.0}}),
}
for _, _kw in SETTINGS.values():
    _kw["rrt_connect"] = _kw["rrt"]
_cache = {}


def _world(rf):
    if rf not in _cache:
        H = SETTINGS[rf][0]
        env = PointMazeEnv(resize_factor=rf, num_envs=1, seed=0)
        agent = OracleAgent(env, 3, H, buffer_states=600, seed=1)
        _cache[rf] = (env, agent, PlanningContext(agent, goal_valid=env.is_free))
    return _cache[rf]


def _planner(name, rf, **over):
    env, agent, ctx = _world(rf)
    return PLANNERS[name](**{**SETTINGS[rf][1][name], **over}).setup(ctx)


def _pairs(rf, n, seed=3):
    env, _, _ = _world(rf)
    return cross_room_pairs(env.sample_start, env.sample_free, env.room_of, n, seed)


BUDGET = Budget(max_time=None, max_iterations=3000)


@pytest.mark.parametrize("rf", [1, 5])
@pytest.mark.parametrize("name", ["vanilla", "rrt", "prm"])
def test_cross_room_plan_is_free_reachable_and_executes(name, rf):
    env, agent, _ = _world(rf)
    planner = _planner(name, rf)
    starts, goals = _pairs(rf, 2)
    big = PointMazeEnv(resize_factor=rf, num_envs=len(starts), seed=0)
    tenv = with_policy_state(big, HierarchicalPolicy(agent))
    ex = execute(planner, agent, tenv, starts, goals, budget=BUDGET, rng=torch.Generator().manual_seed(0),
                 max_steps=agent.H**3)
    assert bool(ex.success.all()), ex.status
    geo = env.geodesic(starts, goals)
    assert bool((ex.path_length >= geo * 0.9 - 1.0).all())  # the walked path really went around walls
    dist = LearnedDistance(agent)
    for s, g, plan in zip(starts, goals, ex.plans):
        assert plan.status is Status.EXACT
        w = plan.waypoints
        assert torch.equal(w[-1], g)
        assert bool(is_free(env.walls, w).all())
        # consecutive waypoints (from the start) are within one window of the executing layer
        pts = torch.cat([s.unsqueeze(0), w])
        m = plan.layer
        d = dist(m, agent.spaces.f_goal_to_state(pts[:-1]), agent.to_layer_goal(m, pts[1:]))
        assert bool((d < agent.H).all()), d


@pytest.mark.parametrize("name", ["vanilla", "rrt", "prm"])
def test_bad_goals_are_rejected_with_a_clear_error(name):
    planner = _planner(name, 1)
    s = torch.tensor([1.5, 1.5])
    with pytest.raises(ValueError, match="not in free space"):
        planner.solve(s, torch.tensor([0.5, 5.5]), budget=BUDGET, rng=torch.Generator())  # a wall cell
    with pytest.raises(ValueError, match="outside the goal space"):
        planner.solve(s, torch.tensor([20.0, 1.0]), budget=BUDGET, rng=torch.Generator())
    with pytest.raises(ValueError, match="not in free space"):
        planner.solve(torch.tensor([0.5, 5.5]), torch.tensor([1.5, 1.5]), budget=BUDGET, rng=torch.Generator())


def test_solve_before_setup_says_so():
    with pytest.raises(RuntimeError, match="setup"):
        PLANNERS["rrt"]().solve(torch.zeros(2), torch.ones(2), budget=BUDGET, rng=torch.Generator())


def test_clear_query_drops_the_tree_but_keeps_the_roadmap():
    starts, goals = _pairs(1, 1)
    rrt, prm = _planner("rrt", 1), _planner("prm", 1, n_nodes=150)
    for p in (rrt, prm):
        p.solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator().manual_seed(0))
    assert len(rrt.planner_data().nodes) > 1 and len(rrt.planner_data().edges) == len(rrt.planner_data().nodes) - 1
    roadmap = prm.planner_data()
    assert len(roadmap.nodes) == 150 and len(roadmap.edges) > 150
    rrt.clear_query()
    prm.clear_query()
    assert len(rrt.planner_data().nodes) == 0
    assert torch.equal(prm.planner_data().nodes, roadmap.nodes)
    prm.solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator())
    assert prm.dist.stats.q_evals == 2 * 150 + 1  # reused: only the start / goal connections were scored
    prm.clear()
    assert len(prm.planner_data().nodes) == 0


def test_roadmap_is_rebuilt_when_the_buffer_changes():
    prm = _planner("prm", 1, n_nodes=100)
    starts, goals = _pairs(1, 1)
    prm.solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator())
    built = prm._roadmap
    prm.solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator())
    assert prm._roadmap is built
    buf = prm.context.agent.layers[0].buffer
    buf.extend(buf.storage[torch.arange(10)])
    prm.solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator())
    assert prm._roadmap is not built


@pytest.mark.parametrize("name", ["vanilla", "rrt", "rrt_connect", "prm"])
def test_same_seed_same_plan(name):
    starts, goals = _pairs(1, 1)
    a = _planner(name, 1).solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator().manual_seed(5))
    b = _planner(name, 1).solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator().manual_seed(5))
    assert torch.equal(a.waypoints, b.waypoints) and a.cost == b.cost and a.status == b.status


def test_the_prm_draws_its_nodes_from_the_solve_rng():
    starts, goals = _pairs(1, 1)
    nodes = []
    for seed in (5, 5, 6):
        prm = _planner("prm", 1, n_nodes=100)
        prm.solve(starts[0], goals[0], budget=BUDGET, rng=torch.Generator().manual_seed(seed))
        nodes.append(prm.planner_data().nodes)
    assert torch.equal(nodes[0], nodes[1]) and not torch.equal(nodes[0], nodes[2])


class _Clock:
    """A clock that moves 10 ms each time it is read: a 50 ms budget ends after 5 readings."""

    now = 0.0

    @classmethod
    def perf_counter(cls):
        cls.now += 0.01
        return cls.now


@pytest.mark.parametrize("name, extra", [("vanilla", {}), ("rrt", {"goal_bias": 0.0, "random_goal_prob": 1.0}),
                                         ("rrt_connect", {"goal_bias": 0.0, "random_goal_prob": 1.0}),
                                         ("prm", {"n_nodes": 300, "pairs_per_iteration": 3000})])
def test_every_planner_stops_at_its_budget(name, extra, monkeypatch):
    """7 iterations, or 50 ms on a fake clock: no planner searches past either (the RRT wanders and
    the PRM's roadmap needs 30 iterations, so neither is done by luck)."""
    import planners.base

    starts, goals = _pairs(1, 1)
    n = 4 if name == "rrt_connect" else 7  # (its goal tree grows toward the start tree: it joins them by the 6th)
    plan = _planner(name, 1, **extra).solve(starts[0], goals[0], budget=Budget(max_time=None, max_iterations=n),
                                            rng=torch.Generator())
    assert 1 <= plan.stats.iterations <= n
    if name != "vanilla":
        assert plan.stats.iterations == n and plan.status is not Status.EXACT
    monkeypatch.setattr(planners.base, "time", _Clock)
    plan = _planner(name, 1, **extra).solve(starts[0], goals[0], budget=Budget(max_time=0.05), rng=torch.Generator())
    assert 1 <= plan.stats.iterations <= 5
    if name != "vanilla":
        assert plan.status is not Status.EXACT


def test_a_budget_needs_a_limit():
    with pytest.raises(ValueError, match="max_time or max_iterations"):
        Budget(max_time=None, max_iterations=None)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rrt", "prm"])
def test_oracle_reaches_98_percent_of_cross_room_goals_on_the_55_maze(name):
    """The acceptance figure (CI runs the 2-pair version above): >= 98% over 50 cross-room pairs,
    walked paths within 1.3x the geodesic optimum (median; smoothing on for rrt)."""
    env, agent, ctx = _world(5)
    if name == "prm":  # a denser roadmap than the fast tests use: 1000 of 2000 buffer states (600 nodes gave 0.94)
        agent = OracleAgent(env, 3, 7, buffer_states=2000, seed=1)
        ctx = PlanningContext(agent, goal_valid=env.is_free)
    planner = PLANNERS[name](**{**SETTINGS[5][1][name], **({"smooth": True} if name == "rrt" else {"n_nodes": 1000})}).setup(ctx)
    starts, goals = _pairs(5, 50, seed=2024)
    big = PointMazeEnv(resize_factor=5, num_envs=50, seed=0)
    ex = execute(planner, agent, with_policy_state(big, HierarchicalPolicy(agent)), starts, goals,
                 budget=Budget(max_time=10.0), rng=torch.Generator().manual_seed(0), max_steps=agent.H**3)
    assert float(ex.success.float().mean()) >= 0.98
    ratio = (ex.path_length / env.geodesic(starts, goals))[ex.success]
    assert float(ratio.median()) <= 1.3


def test_executor_replans_when_a_waypoint_is_missed():
    """A planner whose first plan detours through a point far out of reach: the executor gives
    up on it after its step budget and, with replan on, plans again from where it stands."""
    env, agent, ctx = _world(1)

    class Detour(PLANNERS["vanilla"]):
        calls = 0

        def solve(self, start, goal, *, budget, rng):
            plan = super().solve(start, goal, budget=budget, rng=rng)
            Detour.calls += 1
            if Detour.calls == 1:  # far corner first, to be reached by layer 0 in 5 steps: impossible
                plan.waypoints = torch.cat([torch.tensor([[10.5, 0.5]]), plan.waypoints])
            plan.layer = 0
            return plan

    s, g = torch.tensor([[1.5, 1.5]]), torch.tensor([[2.5, 3.5]])
    tenv = with_policy_state(PointMazeEnv(num_envs=1, seed=0), HierarchicalPolicy(agent))
    for replan, n_calls, told in ((True, 2, True), (False, 1, True), (True, 2, False)):
        Detour.calls = 0
        planner = Detour().setup(ctx)
        planner.waypoint_steps = None if told else 5  # the executor's argument, else the planner's own wish
        ex = execute(planner, agent, tenv, s, g, budget=BUDGET, rng=torch.Generator(), max_steps=60,
                     waypoint_steps=5 if told else None, replan=replan)
        assert Detour.calls == n_calls and int(ex.replans[0]) == n_calls - 1
        assert bool(ex.success[0])  # with replan: straight to the goal; without: on to the next waypoint, the goal
        assert int(ex.steps[0]) > 5  # the first 5 steps went toward the detour


@pytest.mark.parametrize("layer, rf, s, detour, g", [(0, 1, (1.5, 1.5), (10.5, 0.5), (2.5, 3.5)),
                                                   (1, 5, (5.5, 5.5), (50.5, 50.5), (7.5, 9.5))])
def test_a_waypoint_gets_h_to_the_executing_layer_plus_one_steps_unless_told(layer, rf, s, detour, g):
    """``execute.waypoint_steps: null`` and no planner wish: a waypoint walked by layer m gets ``H^(m+1)`` primitive
    steps (a full window of that layer) before the executor gives up on it; the run is then the one told so, and
    one step more is another run. The detour is out of reach in that window (layer 0: a wall cell; layer 1: the far
    corner of the 55x55 maze)."""
    env, agent, ctx = _world(rf)
    window = agent.H ** (layer + 1)

    class Detour(PLANNERS["vanilla"]):
        def solve(self, start, goal, *, budget, rng):
            plan = super().solve(start, goal, budget=budget, rng=rng)
            plan.waypoints = torch.cat([torch.tensor([detour]), plan.waypoints])
            plan.layer = layer
            return plan

    tenv = with_policy_state(PointMazeEnv(resize_factor=rf, num_envs=1, seed=0), HierarchicalPolicy(agent))
    runs = {}
    for steps in (None, window, window + 1):
        planner = Detour().setup(ctx)
        planner.waypoint_steps = None
        ex = execute(planner, agent, tenv, torch.tensor([s]), torch.tensor([g]), budget=BUDGET, rng=torch.Generator(),
                     max_steps=4 * window, waypoint_steps=steps, replan=False)
        runs[steps] = (int(ex.steps[0]), round(float(ex.path_length[0]), 4), bool(ex.success[0]))
    assert runs[None] == runs[window] != runs[window + 1], runs
    assert runs[None][0] > window  # the window went toward the detour first


def test_the_learned_distance_gives_the_same_answers_in_any_chunking(conf_dir):
    """Passes of at most ``chunk`` rows (4096 on a CPU: the activations stay in cache) give the
    distances, pairwise tables and actions of one pass over all rows, for a real (untrained) agent."""
    from hydra import compose, initialize_config_dir

    from hac.factory import make_agent

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=[])
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = make_agent(cfg, env.spaces, 0)
    g = torch.Generator().manual_seed(0)
    states, goals = env.sample_free(37, g), env.sample_free(23, g)
    whole, small = LearnedDistance(agent, chunk=10**6), LearnedDistance(agent, chunk=10)
    assert LearnedDistance(agent).chunk == 4096
    for i in range(agent.k):
        s, t = agent.spaces.f_goal_to_state(states), agent.to_layer_goal(i, goals)
        a, b = whole.pairwise(i, s, t), small.pairwise(i, s, t)
        assert a.shape == (37, 23) and torch.allclose(a, b, atol=1e-5)
        (d1, a1), (d2, a2) = whole.with_actions(i, s[:23], t), small.with_actions(i, s[:23], t)
        assert torch.allclose(d1, d2, atol=1e-5) and torch.allclose(a1, a2, atol=1e-5)
        assert torch.allclose(a[torch.arange(23), torch.arange(23)], d1, atol=1e-5)
    assert small.stats.q_evals == whole.stats.q_evals == agent.k * (37 * 23 + 23)


def test_the_first_plans_asked_32_a_call_keep_each_episode_its_own_start_goal_and_plan():
    """``execute`` asks for the first plans in calls of 32 (``solve_many``): past the first call every episode
    must still get the plan of its own (start, goal), and ``on_plan`` its own episode index."""
    from planners.vanilla import VanillaHAC

    class Recording(VanillaHAC):
        calls = []

        def solve_many(self, starts, goals, **kw):
            self.calls.append((starts.clone(), goals.clone()))
            return super().solve_many(starts, goals, **kw)

    env, agent, ctx = _world(1)
    starts, goals = _pairs(1, 40)
    big = PointMazeEnv(resize_factor=1, num_envs=40, seed=0)
    seen = []
    ex = execute(Recording().setup(ctx), agent, with_policy_state(big, HierarchicalPolicy(agent)), starts, goals, budget=BUDGET,
                 rng=torch.Generator(), max_steps=1, on_plan=lambda b, plan, planner: seen.append((b, plan.waypoints[-1].clone())))
    assert [len(s) for s, _ in Recording.calls] == [32, 8]
    asked_s, asked_g = torch.cat([s for s, _ in Recording.calls]), torch.cat([g for _, g in Recording.calls])
    assert torch.allclose(agent.spaces.f_state_to_goal(asked_s), starts) and torch.equal(asked_g, goals)
    assert [b for b, _ in seen] == list(range(40))
    assert all(torch.equal(w, goals[b]) for b, w in seen)
    assert all(torch.equal(p.waypoints[-1], goals[b]) for b, p in enumerate(ex.plans)) and len(ex.plan_time) == 40
