"""The flattened hierarchy's bookkeeping, with scripted actors (no learning involved)."""

import torch

from envs import keys
from envs.point_maze import PointMazeEnv
from hac.policy import Exploration, HierarchicalPolicy
from hac.specs import with_policy_state
from hac.transitions import HindsightGoals, layer_actions, layer_transitions
from tests.helpers import StepToward, make_agent


def scripted(H=3, explore=False, lam=0.0):
    env = PointMazeEnv(num_envs=1, max_steps=H**2, seed=0)
    agent = make_agent(k=2, H=H, env=env)
    agent.layers[0].actor = StepToward(0.8, offset=False)  # moves straight at its subgoal, 0.8 per step
    agent.layers[1].actor = StepToward(1.5, offset=True)  # subgoals 1.5 ahead
    policy = HierarchicalPolicy(agent, Exploration(0.0, 0.0, lam), explore=explore,
                                generator=torch.Generator().manual_seed(0))
    tenv = with_policy_state(env, policy)
    env.queue_reset(torch.tensor([[2.5, 0.5]]), torch.tensor([[2.5, 6.5]]))  # along the open row 2
    return tenv, policy, agent


def test_windows_end_on_reaching_subgoals_and_after_H_attempts():
    tenv, policy, _ = scripted(H=3)
    ro = tenv.rollout(20, policy, break_when_any_done=True)[0]
    # layer 0 needs two steps per subgoal (0.8 then 0.7), so its windows end early, at the subgoal
    assert ro[keys.layer_key("attempt", 0)][:8].tolist() == [0, 1, 0, 1, 0, 1, 0, 1]
    assert ro[keys.layer_key("new", 1)][:8].tolist() == [True, False, True, False, True, False, True, False]
    # the top layer takes H = 3 actions, then starts a new window toward the same goal
    assert ro[keys.layer_key("attempt", 1)][:8].tolist() == [0, 0, 1, 1, 2, 2, 0, 0]
    cols = ro[keys.NEXT, keys.OBS][:, 1]
    assert torch.allclose(cols, torch.tensor([1.3, 2.0, 2.8, 3.5, 4.3, 5.0, 5.8, 6.5]), atol=1e-5)
    assert ro.shape[-1] == 8 and bool(ro[keys.NEXT, keys.TERMINATED][-1])
    # subgoals handed down: layer 0's goal is layer 1's current action
    assert torch.equal(ro[keys.layer_key("goal", 0)], ro[keys.layer_key("act", 1)])


def test_transitions_from_a_real_rollout():
    tenv, policy, agent = scripted(H=3)
    ro = tenv.rollout(20, policy, break_when_any_done=True)  # (1 env, T)
    a1 = layer_actions(ro, 1)
    assert a1.attempt.tolist() == [0, 1, 2, 0] and a1.window.tolist() == [0, 0, 0, 1]
    tr = layer_transitions(ro, 1, agent, HindsightGoals("final", 1))
    # only the final top action reaches the env goal
    assert tr[keys.T_REWARD][:4].tolist() == [-1.0, -1.0, -1.0, 0.0]


def test_subgoal_testing_makes_lower_layers_greedy_and_is_inherited():
    tenv, policy, _ = scripted(H=3, explore=True, lam=1.0)
    policy.exploration = Exploration(random_prob=1.0, noise=0.0, lambda_test=1.0)  # untested actions are random
    ro = tenv.rollout(20, policy)[0]
    assert bool(ro[keys.layer_key("test", 1)].all())
    # the top layer's own subgoals are random, but layer 0 acts greedily under a tested subgoal
    greedy = (ro[keys.layer_key("goal", 0)] - ro[keys.OBS]).clamp(-0.8, 0.8)
    assert torch.allclose(ro[keys.ACTION], greedy)
    assert not torch.allclose(ro[keys.layer_key("act", 1)][0], torch.tensor([2.5, 2.0]))


def test_exploration_changes_actions_and_keeps_bounds():
    tenv, policy, agent = scripted(H=3, explore=True, lam=0.0)
    policy.exploration = Exploration(random_prob=0.5, noise=0.3, lambda_test=0.0)
    ro = tenv.rollout(9, policy)[0]
    a1 = ro[keys.layer_key("act", 1)]
    box = agent.layers[1].action_box
    assert bool(((a1 >= box.low) & (a1 <= box.high)).all())
    a0 = ro[keys.ACTION]
    assert bool((a0.abs() <= 1).all()) and not bool(ro[keys.layer_key("test", 1)].any())
    # against what the scripted actors would have done from the same states and goals
    greedy1 = agent.layers[1].actor(ro[keys.OBS], ro[keys.layer_key("goal", 1)])
    new1 = ro[keys.layer_key("new", 1)]
    differs = ~torch.isclose(a1[new1], greedy1[new1]).all(-1)
    assert float(differs.float().mean()) > 0.5  # every exploring action is noisy or random
    greedy0 = agent.layers[0].actor(ro[keys.OBS], ro[keys.layer_key("goal", 0)])
    assert float((~torch.isclose(a0, greedy0).all(-1)).float().mean()) > 0.5
    policy.explore = False  # the test-time policy acts greedily: the same rollout without exploring
    ro = tenv.rollout(9, policy)[0]
    greedy0 = agent.layers[0].actor(ro[keys.OBS], ro[keys.layer_key("goal", 0)])
    assert torch.allclose(ro[keys.ACTION], greedy0)


def test_exploration_can_differ_per_layer():
    """``random_prob`` / ``noise`` as one value per layer: layer 0 acts greedily (0, 0) while layer 1 acts
    at random (1.0); swapped, layer 0 explores and layer 1 keeps its greedy subgoals."""
    tenv, policy, agent = scripted(H=3, explore=True, lam=0.0)
    for probs, noise, greedy_layer in (((0.0, 1.0), (0.0, 0.0), 0), ((1.0, 0.0), (0.0, 0.0), 1)):
        policy.exploration = Exploration(random_prob=probs, noise=noise, lambda_test=0.0)
        ro = tenv.rollout(9, policy)[0]
        acts = {0: ro[keys.ACTION], 1: ro[keys.layer_key("act", 1)]}
        new = {0: torch.ones(len(ro), dtype=torch.bool), 1: ro[keys.layer_key("new", 1)]}
        for i in (0, 1):
            greedy = agent.layers[i].actor(ro[keys.OBS], ro[keys.layer_key("goal", i)])
            same = torch.isclose(acts[i][new[i]], greedy[new[i]]).all(-1)
            assert bool(same.all()) if i == greedy_layer else float(same.float().mean()) < 0.5, (probs, i)


def test_in_reach_explores_a_relative_subgoal_layer_within_its_own_range(conf_dir):
    """``exploration.in_reach``: the ant reacher's layer 1 (x, y reach 2.4 m in an 8 m half box) draws its random
    subgoals uniformly over ``f_{S->V}(s) +- reach`` within the box and its noise in the same range; without it,
    over the whole box. Layer 0 (no reach) explores its joint box either way."""
    from hydra import compose, initialize_config_dir

    from envs.ant_maze import AntMazeEnv
    from hac.factory import make_agent as agent_from_config

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant_reacher", "layers=3", "agent.exploration.in_reach=true"])
    sp = AntMazeEnv("open", num_envs=1, max_steps=500, pairs="uniform", seed=0).spaces
    agent = agent_from_config(cfg, sp, 0)
    B = 4000
    s = sp.f_goal_to_state(torch.rand(B, 2) * 12 - 6)
    g = sp.f_state_to_subgoal(sp.f_goal_to_state(torch.rand(B, 2) * 12 - 6))
    off = torch.zeros(B, dtype=torch.bool)
    lo, hi = agent.layers[1].actor.bounds(s)
    box = agent.layers[1].action_box
    for in_reach in (True, False):
        policy = HierarchicalPolicy(agent, Exploration(1.0, 0.0, 0.0, in_reach), explore=True, generator=torch.Generator().manual_seed(0))
        a, _ = policy._choose(1, s, g, off)
        u = (a - lo) / (hi - lo)  # where in its own range each random subgoal fell
        if in_reach:
            assert bool(((a >= lo - 1e-5) & (a <= hi + 1e-5)).all())
            assert abs(float(u[:, :2].mean()) - 0.5) < 0.03 and float(u[:, :2].std()) > 0.25  # uniform in the range
        else:
            assert float(((a < lo - 1e-3) | (a > hi + 1e-3))[:, :2].float().mean()) > 0.5  # mostly beyond the reach
            assert bool(((a >= box.low) & (a <= box.high)).all())
        a0, _ = policy._choose(0, s, g, off)
        box0 = agent.layers[0].action_box
        assert bool(((a0 >= box0.low) & (a0 <= box0.high)).all()) and float(a0.std(0).min()) > 0.5  # the whole joint box
    actor = agent.layers[1].actor
    with torch.no_grad():
        greedy = actor(s, g)
    for in_reach in (True, False):  # each action exactly: the same draws, in the same order, either way
        policy = HierarchicalPolicy(agent, Exploration(0.5, 0.1, 0.0, in_reach), explore=True, generator=torch.Generator().manual_seed(7))
        a, _ = policy._choose(1, s, g, off)
        gen = torch.Generator().manual_seed(7)
        eps, u, r = torch.randn(greedy.shape, generator=gen), torch.rand(greedy.shape, generator=gen), torch.rand(B, generator=gen)
        low, high, spread = (lo, hi, actor.spread) if in_reach else (box.low, box.high, box.half_range)
        want = torch.where((r < 0.5)[:, None], low + u * (high - low), torch.maximum(torch.minimum(greedy + eps * 0.1 * spread, high), low))
        assert torch.equal(a, want), in_reach
