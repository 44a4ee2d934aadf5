"""How episodes end (reached / flipped / stuck / timed out) on hand-made trajectories, and re-planning a stuck agent."""

import pytest
import torch

from envs.point_maze import PointMazeEnv
from hac.policy import HierarchicalPolicy
from hac.specs import with_policy_state
from planners import PLANNERS
from planners.base import Budget, PlanningContext
from planners.comparison import summarize, wilson_interval
from planners.executor import execute, stuck_settings
from planners.outcomes import StillClock, classify, still_at_end
from tests.helpers import plane_agent


def _line(points, T):
    """A (T + 1, 2) path through ``points`` at constant speed."""
    pts = torch.tensor(points, dtype=torch.float32)
    u = torch.linspace(0, len(pts) - 1, T + 1)
    i = u.floor().long().clamp(max=len(pts) - 2)
    f = (u - i).unsqueeze(-1)
    return pts[i] * (1 - f) + pts[i + 1] * f


def test_outcomes_of_hand_made_episodes():
    T = 100
    walk = _line([[0, 0], [10, 0]], T)  # moves all the time
    stall = torch.cat([_line([[0, 0], [3, 0]], 40), torch.tensor([[3.0, 0.0]]).expand(60, 2)
                       + 0.05 * torch.randn(60, 2, generator=torch.Generator().manual_seed(0))])  # jitters in place for 60
    late = torch.cat([torch.zeros(60, 2), _line([[0, 0], [4, 0]], 40)])  # still first, then moves: not stuck at the end
    flip = stall.clone()
    traj = torch.stack([walk, stall, late, flip, walk], 1)  # (T + 1, 5, 2)
    success = torch.tensor([False, False, False, False, True])
    failed = torch.tensor([False, False, False, True, False])
    steps = torch.full((5,), T)
    out = classify(success, failed, traj, steps, window=50, radius=0.5)
    assert out == ["timed_out", "stuck", "timed_out", "flipped", "reached"]
    assert classify(success, failed, traj, steps, window=80, radius=0.5)[1] == "timed_out"  # still for ~66 actions, not 80
    assert classify(success, failed, traj, steps, window=50, radius=0.01)[1] == "timed_out"  # the jitter is progress at 1 cm


def test_an_episode_is_judged_on_its_own_last_actions():
    """After an episode ended its position repeats: those repeats do not make it stuck."""
    walk = _line([[0, 0], [10, 0]], 30)
    traj = torch.cat([walk, walk[-1:].expand(70, 2)]).unsqueeze(1)  # ended at 30, padded to 100
    assert int(still_at_end(traj, torch.tensor([30]), 0.5)[0]) == 0
    assert int(still_at_end(traj, torch.tensor([100]), 0.5)[0]) == 70


def test_still_clock_restarts_when_moved_beyond_the_radius():
    c = StillClock(torch.zeros(2, 2), 1.0)
    for _ in range(3):
        age = c.update(torch.tensor([[0.5, 0.0], [0.0, 0.0]]))
    assert age.tolist() == [3, 3]
    assert c.update(torch.tensor([[1.6, 0.0], [0.9, 0.0]])).tolist() == [0, 4]  # 1.6 from the anchor: moved
    c.restart(torch.tensor([False, True]), torch.tensor([[1.6, 0.0], [0.9, 0.0]]))
    assert c.age.tolist() == [0, 0]
    with pytest.raises(ValueError, match="radius must be > 0"):
        StillClock(torch.zeros(1, 2), 0.0)


def test_summary_counts_outcome_rates():
    from planners.executor import Execution

    z = torch.zeros(4)
    ex = Execution(success=torch.tensor([True, False, False, False]), steps=z, path_length=z + 1, plan_time=z, q_evals=z,
                   pi_evals=z, nodes=z, n_waypoints=z, plan_length=z, replans=z,
                   outcome=["reached", "flipped", "stuck", "stuck"], solve_time=torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5]))
    s = summarize(ex, torch.ones(4), [0, 10])
    assert s["outcomes"] == {"reached": 1, "flipped": 1, "stuck": 2, "timed_out": 0}
    assert (s["flip_rate"], s["stuck_rate"], s["timed_out_rate"]) == (0.25, 0.5, 0.0)
    assert s["solves"] == 5 and s["solve_time_median_s"] == pytest.approx(0.3)
    assert s["handed_over_rate"] == 0.0  # no hand-over recorded
    ex.handed_over = torch.tensor([False, True, True, False])
    assert summarize(ex, torch.ones(4), [0, 10])["handed_over_rate"] == 0.5
    ex.handbacks = torch.tensor([0, 2, 1, 0])
    assert summarize(ex, torch.ones(4), [0, 10])["handbacks_mean"] == 0.75


@pytest.mark.parametrize("k, n, lo, hi", [(3, 4, 0.3006, 0.9544), (0, 10, 0.0, 0.2775), (10, 10, 0.7225, 1.0),
                                         (45, 50, 0.7864, 0.9565), (0, 0, 0.0, 1.0)])
def test_the_success_interval_is_wilson_s(k, n, lo, hi):
    """The README's "[lo, hi]" figures: the 95% Wilson score interval (published values)."""
    assert wilson_interval(k, n) == (pytest.approx(lo, abs=1e-4), pytest.approx(hi, abs=1e-4))


def test_the_summary_s_times_costs_and_path_ratios_on_a_hand_made_execution():
    """Plan time median / p90, evaluations and waypoints per plan, the plan's length over the geodesic, the walked
    path's over it for successes only, and success by distance in ``[from, to)`` buckets."""
    from planners.executor import Execution

    t = torch.tensor
    ex = Execution(success=t([True, True, True, False]), steps=t([10, 20, 30, 40]), path_length=t([2.0, 3.0, 4.0, 100.0]),
                   plan_time=t([0.1, 0.2, 0.3, 0.4]), q_evals=t([4, 4, 8, 8]), pi_evals=t([1, 2, 3, 4]), nodes=t([1, 1, 1, 1]),
                   n_waypoints=t([1, 2, 3, 4]), plan_length=t([2.0, 4.0, 6.0, 8.0]), replans=t([0, 0, 1, 1]),
                   outcome=["reached"] * 3 + ["timed_out"], status=["exact"] * 4)
    s = summarize(ex, t([2.0, 2.0, 6.0, 12.0]), [0, 5, 10])
    assert (s["success_rate"], s["success_ci95_low"], s["success_ci95_high"]) == (0.75, *map(pytest.approx, wilson_interval(3, 4)))
    assert s["plan_time_median_s"] == pytest.approx(0.25) and s["plan_time_p90_s"] == pytest.approx(0.37)
    assert (s["q_evals_per_plan"], s["pi_evals_per_plan"], s["waypoints_mean"], s["replans_mean"]) == (6.0, 2.5, 2.5, 0.5)
    assert s["steps_success_mean"] == 20.0
    assert s["plan_length_ratio_median"] == pytest.approx(1.0)  # 1, 2, 1, 2/3
    assert s["path_length_ratio_median"] == pytest.approx(1.0)  # 1, 1.5, 2/3: the failed episode's 100 / 12 left out
    assert s["success_by_distance"] == [{"from": 0, "to": 5, "episodes": 2, "success_rate": 1.0},
                                        {"from": 5, "to": 10, "episodes": 1, "success_rate": 1.0}]  # 12: in no bucket


def test_a_stuck_agent_is_replanned_from_where_it_stands():
    """The first plan's waypoint lies straight across the wall at column 5: a layer that walks in a
    straight line presses against it and stays put. With re-planning on, the executor sees it is
    stuck and plans again (straight to the goal, in the same room); without, it stays stuck."""
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = plane_agent(2, 5, env)  # straight lines, walls ignored: the env's walls stop it
    for replan in (True, False):
        _Across.calls = 0
        ex = _run_across(env, agent, replan=replan, stuck_window=8, stuck_radius=0.3)
        if replan:
            assert _Across.calls == 2 and int(ex.replans[0]) == 1
            assert ex.outcome == ["reached"] and bool(ex.success[0])
            assert 8 < int(ex.steps[0]) < 30  # stuck for 8 actions first, then straight to the goal
        else:
            assert _Across.calls == 1 and ex.outcome == ["stuck"] and not bool(ex.success[0])


class _Across(PLANNERS["vanilla"]):
    """Its first plan's waypoint lies behind the wall at column 5 (walked by layer 0); later plans go straight."""

    calls = 0

    def solve(self, start, goal, *, budget, rng):
        plan = super().solve(start, goal, budget=budget, rng=rng)
        _Across.calls += 1
        if _Across.calls == 1:
            plan.waypoints = torch.cat([torch.tensor([[1.5, 8.5]]), plan.waypoints])  # behind the wall
        plan.layer = 0
        return plan


def _run_across(env, agent, **kw):
    _Across.calls = 0
    s, g = torch.tensor([[1.5, 3.5]]), torch.tensor([[3.5, 1.5]])
    tenv = with_policy_state(env, HierarchicalPolicy(agent))
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    return execute(_Across().setup(ctx), agent, tenv, s, g, budget=Budget(max_time=1.0), rng=torch.Generator(),
                   max_steps=80, waypoint_steps=1000, **kw)


def test_the_stuck_test_defaults_to_h_squared_actions_and_twice_the_goal_threshold():
    """The README's defaults: H^2 actions within twice the goal threshold; an executed episode is judged by them."""
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = plane_agent(2, 5, env)
    assert stuck_settings(agent) == (25, pytest.approx(2 * float(env.spaces.goal_threshold.max())))
    assert stuck_settings(agent, 8, 0.3) == (8, 0.3) and stuck_settings(agent, 1)[0] == 1  # one action is a window
    with pytest.raises(ValueError, match="stuck_window must be >= 1"):
        stuck_settings(agent, 0)
    # executed: pressed against the wall (``_Across``'s first waypoint), re-planned once stuck for the default 25 actions
    ex = _run_across(env, agent, replan=True, stuck_window=None, stuck_radius=None)
    assert int(ex.replans[0]) == 1 and ex.outcome == ["reached"]
    assert 25 < int(ex.steps[0]) < 50  # (8 < steps < 30 with stuck_window=8)


def _count_whole_hierarchy_starts(monkeypatch) -> list[int]:
    """A list that collects, at every step of a 2-layer hierarchy's policy (the whole one; a plan
    walked by layer 0 runs a 1-layer one), how many episodes it (re)starts (``is_init``)."""
    starts: list[int] = []
    forward = HierarchicalPolicy.forward

    def counting(self, td):
        if self.agent.k == 2:
            starts.append(int(td.get("is_init").sum()))
        return forward(self, td)

    monkeypatch.setattr(HierarchicalPolicy, "forward", counting)
    return starts


def test_a_stuck_episode_with_no_replan_left_is_handed_to_the_whole_hierarchy(monkeypatch):
    """Every plan's waypoint lies across the wall, walked by layer 0: it gets stuck there each time.
    With ``fallback`` the whole 2-layer hierarchy takes over toward the goal once the re-plans are
    spent (none, or one), and reaches it; without, the episode ends stuck."""
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = plane_agent(2, 5, env)

    class Across(PLANNERS["vanilla"]):
        calls = 0

        def solve(self, start, goal, *, budget, rng):
            plan = super().solve(start, goal, budget=budget, rng=rng)
            Across.calls += 1
            plan.waypoints = torch.cat([torch.tensor([[1.5, 8.5]]), plan.waypoints])  # behind the wall
            plan.layer = 0
            return plan

    whole_starts = _count_whole_hierarchy_starts(monkeypatch)
    s, g = torch.tensor([[1.5, 3.5]]), torch.tensor([[3.5, 1.5]])
    tenv = with_policy_state(env, HierarchicalPolicy(agent))
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    for replan, fallback, replans in ((False, True, 0), (True, True, 1), (False, False, 0), (True, False, 1)):
        Across.calls = 0
        whole_starts.clear()
        ex = execute(Across().setup(ctx), agent, tenv, s, g, budget=Budget(max_time=1.0), rng=torch.Generator(),
                     max_steps=80, waypoint_steps=1000, replan=replan, max_replans=1, stuck_window=8, stuck_radius=0.3,
                     fallback=fallback)
        assert Across.calls == 1 + replans and int(ex.replans[0]) == replans
        if fallback:
            assert bool(ex.handed_over[0]) and ex.outcome == ["reached"], (replan, ex.outcome)
            assert whole_starts[0] == 1 and sum(whole_starts) == 1  # restarted once, at the hand-over
            assert 8 * (1 + replans) < int(ex.steps[0]) < 8 * (1 + replans) + 25  # stuck first, then straight there
        else:
            assert not bool(ex.handed_over[0]) and ex.outcome == ["stuck"] and not whole_starts


def test_with_the_top_layer_executing_fallback_has_nothing_to_hand_to(monkeypatch):
    """A plan walked by the top layer is already the whole hierarchy's: ``fallback`` leaves a stuck episode
    stuck (not handed over, no restart), as without it."""
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = plane_agent(2, 5, env)

    class AcrossTop(PLANNERS["vanilla"]):
        def solve(self, start, goal, *, budget, rng):
            plan = super().solve(start, goal, budget=budget, rng=rng)
            plan.waypoints = torch.cat([torch.tensor([[1.5, 8.5]]), plan.waypoints])  # behind the wall
            plan.layer = agent.k - 1
            return plan

    whole_starts = _count_whole_hierarchy_starts(monkeypatch)
    s, g = torch.tensor([[1.5, 3.5]]), torch.tensor([[3.5, 1.5]])
    tenv = with_policy_state(env, HierarchicalPolicy(agent))
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    for fallback in (True, False):
        whole_starts.clear()
        ex = execute(AcrossTop().setup(ctx), agent, tenv, s, g, budget=Budget(max_time=1.0), rng=torch.Generator(),
                     max_steps=80, waypoint_steps=1000, replan=False, stuck_window=8, stuck_radius=0.3, fallback=fallback)
        assert not bool(ex.handed_over[0]) and ex.outcome == ["stuck"], fallback
        assert whole_starts[0] == 1 and sum(whole_starts) == 1  # the plan's own start: the executing policy is the whole one


def test_waypoints_restart_the_hierarchy_only_when_told(monkeypatch):
    """``reset_on_waypoint=True`` restarts the executing layers at every new waypoint; False only at
    the episode's start (and re-plans). Both walk the oracle through two waypoints to the goal."""
    from hac.oracle import OracleAgent

    env = PointMazeEnv(num_envs=1, seed=0)
    agent = OracleAgent(env, 3, 5, buffer_states=0)

    class Corners(PLANNERS["vanilla"]):
        def solve(self, start, goal, *, budget, rng):
            plan = super().solve(start, goal, budget=budget, rng=rng)
            plan.waypoints = torch.cat([torch.tensor([[3.5, 1.5], [3.5, 3.5]]), plan.waypoints])
            return plan  # executed by the top layer, as vanilla's

    restarts = []
    forward = HierarchicalPolicy.forward

    def counting(self, td):
        restarts.append(int(td.get("is_init").sum()))
        return forward(self, td)

    monkeypatch.setattr(HierarchicalPolicy, "forward", counting)
    counts = {}
    for reset in (True, False):
        restarts.clear()
        ex = execute(Corners().setup(PlanningContext(agent)), agent, with_policy_state(env, HierarchicalPolicy(agent)),
                     torch.tensor([[1.5, 1.5]]), torch.tensor([[1.5, 3.5]]), budget=Budget(max_time=1.0),
                     rng=torch.Generator(), max_steps=125, reset_on_waypoint=reset)
        assert ex.outcome == ["reached"] and int(ex.replans[0]) == 0
        counts[reset] = sum(restarts)
    assert counts == {True: 3, False: 1}  # the start, then each of the two waypoints passed


def test_a_handed_over_episode_stuck_again_is_handed_back_to_the_planner(monkeypatch):
    """The goal lies straight across the wall (column 5) from the start. The first plan walks
    straight at it and sticks; the whole hierarchy, handed the episode, walks straight at it too and
    sticks again. With ``handbacks`` the planner then plans afresh from there, through the door, and
    the goal is reached; without, the episode ends stuck. A planner that only ever goes straight is
    handed the episode back once (the cap), sticks, and hands it over again."""
    env = PointMazeEnv(num_envs=1, seed=0)
    agent = plane_agent(2, 5, env)

    class Straight(PLANNERS["vanilla"]):
        calls = 0
        door = True

        def solve(self, start, goal, *, budget, rng):
            plan = super().solve(start, goal, budget=budget, rng=rng)
            Straight.calls += 1
            if Straight.calls > 1 and Straight.door:  # from where it is stuck: down to the door, through it, up to the goal
                plan.waypoints = torch.cat([torch.tensor([[2.5, 4.5], [2.5, 5.5]]), plan.waypoints])
            plan.layer = 0
            return plan

    whole_starts = _count_whole_hierarchy_starts(monkeypatch)

    s, g = torch.tensor([[1.5, 3.5]]), torch.tensor([[1.5, 8.5]])
    tenv = with_policy_state(env, HierarchicalPolicy(agent))
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    for handbacks in (0, 1):
        Straight.calls = 0
        ex = execute(Straight().setup(ctx), agent, tenv, s, g, budget=Budget(max_time=1.0), rng=torch.Generator(),
                     max_steps=100, waypoint_steps=1000, replan=True, max_replans=0, stuck_window=8, stuck_radius=0.3,
                     fallback=True, handbacks=handbacks)
        assert bool(ex.handed_over[0]) and int(ex.handbacks[0]) == handbacks
        assert Straight.calls == 1 + handbacks
        if handbacks:
            assert ex.outcome == ["reached"], ex.outcome
            assert 16 < int(ex.steps[0]) < 16 + 30  # stuck twice (8 actions each), then around through the door
        else:
            assert ex.outcome == ["stuck"]
    Straight.calls, Straight.door = 0, False
    whole_starts.clear()
    ex = execute(Straight().setup(ctx), agent, tenv, s, g, budget=Budget(max_time=1.0), rng=torch.Generator(),
                 max_steps=100, waypoint_steps=1000, replan=True, max_replans=0, stuck_window=8, stuck_radius=0.3,
                 fallback=True, handbacks=1)
    assert ex.outcome == ["stuck"] and int(ex.handbacks[0]) == 1 and Straight.calls == 2
    assert sum(whole_starts) == 2  # handed over, back, and over again (then no hand-back is left)
    with pytest.raises(ValueError, match="handbacks must be >= 0"):
        execute(Straight().setup(ctx), agent, tenv, s, g, budget=Budget(max_time=1.0), rng=torch.Generator(),
                max_steps=10, handbacks=-1)


def test_a_waypoint_not_reached_in_its_steps_is_missed_after_exactly_that_many():
    """``waypoint_steps``: a waypoint the agent has not reached after that many actions is missed (with ``replan``:
    re-planned from where it stands): 3 steps a waypoint in 7 actions re-plan twice, at actions 3 and 6."""
    from hac.oracle import OracleAgent

    env = PointMazeEnv(num_envs=1, seed=0)
    agent = OracleAgent(env, 2, 5, buffer_states=0)
    s, g = torch.tensor([[1.5, 1.5]]), torch.tensor([[9.5, 9.5]])  # far: not reached in 7 actions
    ctx = PlanningContext(agent, goal_valid=env.is_free)
    ex = execute(PLANNERS["vanilla"]().setup(ctx), agent, with_policy_state(env, HierarchicalPolicy(agent)), s, g,
                 budget=Budget(max_time=1.0), rng=torch.Generator(), max_steps=7, waypoint_steps=3, replan=True, max_replans=10)
    assert int(ex.replans[0]) == 2 and not bool(ex.success[0])


def test_the_plan_length_is_the_polyline_from_the_start_through_the_waypoints():
    from planners.executor import plan_length

    assert plan_length(torch.tensor([0.0, 0.0]), torch.tensor([[3.0, 4.0], [3.0, 0.0]])) == pytest.approx(9.0)
    env = PointMazeEnv(num_envs=2, seed=0)
    agent = plane_agent(2, 5, env)
    s, g = torch.tensor([[1.5, 1.5], [1.5, 1.5]]), torch.tensor([[1.5, 4.5], [4.5, 4.5]])
    ex = execute(PLANNERS["vanilla"]().setup(PlanningContext(agent)), agent, with_policy_state(env, HierarchicalPolicy(agent)),
                 s, g, budget=Budget(max_time=1.0), rng=torch.Generator(), max_steps=1)
    assert torch.allclose(ex.plan_length, torch.tensor([3.0, 18 ** 0.5]))  # vanilla's plan: the goal itself
