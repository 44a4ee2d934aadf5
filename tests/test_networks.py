import math

import pytest
import torch
from tensordict import TensorDict

from envs import keys
from envs.point_maze import PointMazeEnv
from hac.layer import HACLayer
from hac.loss import LossConfig, bellman_target, critic_loss
from hac.networks import BoundedCritic
from tests.helpers import make_agent


def test_q_is_bounded_and_starts_optimistic():
    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    for H in (1, 5, 10):
        c = BoundedCritic(sp.state, sp.goal, sp.action, H, n=3)
        s = torch.randn(512, 2) * 100  # far outside the maze too
        q = c(s, torch.randn(512, 2) * 100, torch.randn(512, 2) * 100)
        assert q.shape == (3, 512)
        assert bool((q <= 0).all() and (q >= -H).all())
        assert math.isclose(-H * torch.sigmoid(torch.tensor(c.q_offset)).item(), -0.067, rel_tol=1e-4)
        with torch.no_grad():
            for b in c.net.biases:
                b.fill_(1e4)  # drive the sigmoid into saturation
        assert bool((c(s[:4], s[:4], s[:4]) >= -H).all())


def test_bellman_target_is_clipped():
    r = torch.tensor([-1.0, 0.0, -1.0, -5.0])
    done = torch.tensor([False, True, False, True])
    next_q = torch.tensor([-9.0, -3.0, 2.0, 0.0])
    y = bellman_target(r, done, next_q, gamma=0.98, H=5)
    assert torch.allclose(y, torch.tensor([-5.0, 0.0, -1.0 + 0.98 * 2.0, -5.0]).clamp(max=0.0))


def _batch(n: int, done: bool) -> tuple[torch.Tensor, TensorDict]:
    """``n`` transitions at random states with reward -1 that stay put, all terminal or none."""
    s = torch.rand(n, 2) * 11
    return s, TensorDict({keys.T_STATE: s, keys.T_GOAL: s, keys.T_ACTION: torch.zeros(n, 2), keys.T_REWARD: -torch.ones(n),
                          keys.T_NEXT_STATE: s, keys.T_DONE: torch.full((n,), done)}, batch_size=[n])


def test_update_moves_q_toward_the_target_and_stays_bounded():
    agent = make_agent(k=1, H=5, batch_size=64)
    layer = agent.layers[0]
    n = 256
    s, batch = _batch(n, done=True)
    layer.add(batch)
    for _ in range(150):
        stats = layer.update()
    with torch.no_grad():
        q = layer.Q(s, s, torch.zeros(n, 2))
    assert float(q.mean()) < -0.8 and bool((q >= -5).all())  # terminal reward -1 learned
    assert set(stats) >= {"critic_loss", "q_mean", "actor_loss"}


def test_td3_uses_the_minimum_over_the_ensemble():
    agent = make_agent(k=1, H=5, n_critics=2)
    layer = agent.layers[0]
    s, batch = _batch(8, done=False)
    cfg = LossConfig(algo="td3", target_noise=0.0)
    _, q, y = critic_loss(layer.critic, layer.critic, layer.actor, batch, cfg, 5, noise={"target": torch.zeros(8, 2)})
    q2 = layer.critic(s, s, layer.actor(s, s)).min(0).values
    assert torch.allclose(y, (-1 + 0.98 * q2).clamp(-5, 0), atol=1e-6)


def test_ddpg_s_target_is_the_mean_over_the_ensemble():
    """The default (DDPG with 2 critics, ``conf/agent/hac.yaml``): the Bellman target takes the target critics'
    mean, not TD3's minimum (the planners read the minimum)."""
    torch.manual_seed(0)
    agent = make_agent(k=1, H=5, n_critics=2)
    layer = agent.layers[0]
    for w in layer.critic.net.weights:  # two members that disagree
        w.data.mul_(3.0)
    s, batch = _batch(8, done=False)
    _, _, y = critic_loss(layer.critic, layer.critic, layer.actor, batch, LossConfig(), 5, noise=None)
    q2 = layer.critic(s, s, layer.actor(s, s))
    assert float((q2[0] - q2[1]).abs().max()) > 0.1
    assert torch.allclose(y, (-1 + 0.98 * q2.mean(0)).clamp(-5, 0), atol=1e-6)
    assert not torch.allclose(y, (-1 + 0.98 * q2.min(0).values).clamp(-5, 0), atol=1e-3)


def test_relative_inputs_feed_the_goal_offset_per_layer_reach(conf_dir):
    from hydra import compose, initialize_config_dir

    from hac.factory import make_agent as agent_from_config
    from hac.networks import _inputs
    from hac.stacked import can_stack

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant_reacher", "layers=3", "agent.relative_inputs=true"])
    from envs.ant_maze import AntMazeEnv

    sp = AntMazeEnv("open", num_envs=1, max_steps=500, pairs="uniform", seed=0).spaces
    agent = agent_from_config(cfg, sp, 0)
    s = sp.f_goal_to_state(torch.tensor([[1.0, -2.0], [5.0, 5.0]]))
    v = torch.tensor([[2.2, -2.0, 0.5, 0.0, 0.0], [5.0, 3.8, 0.5, 1.0, 0.0]])
    l0, l1, top = agent.layers
    assert l0.actor.rel_scale.tolist() == pytest.approx([8 * sp.step_reach] * 2)  # H = 8 primitive steps
    assert l1.actor.rel_scale.tolist() == pytest.approx([min(64 * sp.step_reach, 8.0)] * 2)  # capped at the goal box
    rel = _inputs(l0.critic, s, v)[-1]
    torch.testing.assert_close(rel, torch.tensor([[1.2, 0.0], [0.0, -1.2]]) / (8 * sp.step_reach))
    g = torch.tensor([[4.0, -2.0], [5.0, 5.0]])
    torch.testing.assert_close(_inputs(top.actor, s, g)[-1], torch.tensor([[3.0 / 8.0, 0.0], [0.0, 0.0]]))
    assert l0.actor(s, v).shape == (2, 8) and l0.critic(s, v, torch.zeros(2, 8)).shape == (cfg.agent.n_critics, 2)  # (critics, batch)
    # the same offset anywhere gives the same relative input
    shifted = sp.f_goal_to_state(torch.tensor([[-3.0, 1.0], [0.0, 0.0]]))
    v2 = v.clone()
    v2[:, :2] += torch.tensor([[-4.0, 3.0], [-5.0, -5.0]])
    torch.testing.assert_close(_inputs(l0.actor, shifted, v2)[-1], rel)
    assert not can_stack(list(agent.layers))


def test_td3_smooths_the_target_action_within_a_subgoal_layers_reach(conf_dir):
    """TD3's target noise is a fraction of the action's own half range (clipped), and the noisy action stays
    where the actor could put it: a relative subgoal layer's ``f_{S->V}(s') +- reach`` within the box (ant
    reacher's layer 1: x, y reach 2.4 m in an 8 m box), layer 0's joint box. Small draws move the action by
    0.2 of the range; large ones are clipped to 0.5 of it, and an actor pushed to its range's edge is
    clamped there."""
    from hydra import compose, initialize_config_dir

    from envs.ant_maze import AntMazeEnv
    from hac.factory import make_agent as agent_from_config

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant_reacher", "layers=3", "agent=td3", "agent.n_critics=2"])
    sp = AntMazeEnv("open", num_envs=1, max_steps=500, pairs="uniform", seed=0).spaces
    agent = agent_from_config(cfg, sp, 0)
    loss_cfg = LossConfig(algo="td3", target_noise=0.2, target_noise_clip=0.5)
    n = 64
    s2 = sp.f_goal_to_state(torch.rand(n, 2) * 14 - 7)  # some within 2.4 m of the box's edge
    seen = []

    class Spy(torch.nn.Module):  # the target critic: records the smoothed action it is given
        def forward(self, s, g, act):
            seen.append(act)
            return torch.zeros(2, s.shape[0])

    for i, layer in enumerate(agent.layers[:2]):
        a = layer.actor
        dim = a.action_box.dim
        batch = TensorDict({keys.T_STATE: s2, keys.T_GOAL: torch.zeros(n, a.goal_box.dim), keys.T_ACTION: torch.zeros(n, dim),
                            keys.T_REWARD: -torch.ones(n), keys.T_NEXT_STATE: s2, keys.T_DONE: torch.zeros(n, dtype=torch.bool)},
                           batch_size=[n])
        with torch.no_grad():
            lo, hi = a.bounds(s2)
        if i == 1:
            assert a.spread[:2].tolist() == pytest.approx([2.4, 2.4]) and a.a_h[:2].tolist() == pytest.approx([8.0, 8.0])
            base, top = sp.f_state_to_subgoal(s2)[:, :2], (a.a_c + a.a_h)[:2]
            torch.testing.assert_close(lo[:, :2], torch.maximum(base - 2.4, a.a_c[:2] - 8.0))
            torch.testing.assert_close(hi[:, :2], torch.minimum(base + 2.4, top))
            assert bool((base + 2.4 > top).any())  # the box caps some
        else:
            assert torch.equal(a.spread, a.a_h)
        for push in (0.0, 30.0):  # the actor as it is, then driven to the top of its range (tanh saturated)
            with torch.no_grad():
                a.net.biases[-1].add_(push)
            for draw, moved in ((1.0, 0.2), (-1.0, -0.2), (5.0, 0.5), (-5.0, -0.5)):
                seen.clear()
                critic_loss(layer.critic, Spy(), a, batch, loss_cfg, layer.H, noise={"target": torch.full((n, dim), draw)})
                with torch.no_grad():
                    want = torch.maximum(torch.minimum(a(s2, batch[keys.T_GOAL]) + moved * a.spread, hi), lo)
                torch.testing.assert_close(seen[0], want)
                assert bool(((seen[0] >= lo - 1e-5) & (seen[0] <= hi + 1e-5)).all())
                if push and draw > 0:
                    torch.testing.assert_close(seen[0], hi)  # at the edge, pushed further: clamped to the range


def _rows_per_member(layer):
    """Wrap the critic ensemble's forward to record the rows each call scores, by member (None: all at once)."""
    net, calls = layer.critic.net, []
    forward = net.forward

    def counted(x, detach=False, member=None):
        calls.append((member, x.reshape(-1, x.shape[-1]).shape[0]))
        return forward(x, detach, member)

    net.forward = counted
    return calls


@pytest.mark.parametrize("critic, reduce", [("sigmoid", "min"), ("distributional", "q0.9")])
def test_a_capped_pessimistic_q_is_exact_below_the_cap_and_asks_the_other_critics_only_there(critic, reduce):
    """``cap`` (the PRM's edges): rows whose first critic already reads a distance at or past the cap skip the
    rest of the ensemble; below the cap the value is the full ensemble's, and past it still at or past the cap."""
    env = PointMazeEnv(num_envs=1, seed=0)
    objective = "q" if critic == "distributional" else "logit"
    torch.manual_seed(0)
    sp = env.spaces
    layer = HACLayer(0, sp.state, sp.goal, sp.action, 8, LossConfig(critic=critic, actor_objective=objective), n_critics=3)
    for w in layer.critic.net.weights:  # spread the untrained critics' values over (-H, 0)
        w.data.mul_(3.0)
    s, g, a = torch.rand(2000, 2) * 10, torch.rand(2000, 2) * 10, torch.rand(2000, 2) * 2 - 1
    with torch.no_grad():
        full = -layer.Q(s, g, a, reduce=reduce)
        cap = float(full.median()) if critic == "sigmoid" else 0.5  # (the quantile's distances are whole actions: most 0)
        calls = _rows_per_member(layer)
        capped = -layer.Q(s, g, a, reduce=reduce, cap=cap)
    below = full < cap
    assert 0.3 < float(below.float().mean()) < 0.85
    assert torch.allclose(capped[below], full[below], atol=1e-5)
    assert bool((capped[~below] >= cap - 1e-5).all()) and bool((capped[~below] <= full[~below] + 1e-5).all())
    assert calls[0] == (0, 2000) and [m for m, _ in calls] == [0, 1, 2]
    assert calls[1][1] < 2000 and calls[2][1] <= calls[1][1] and calls[2][1] >= int(below.sum())
    with torch.no_grad():  # the mean is not pessimistic: a cap changes nothing there
        assert torch.equal(layer.Q(s, g, a, reduce="mean", cap=cap), layer.Q(s, g, a, reduce="mean"))


def test_fourier_features_add_sin_and_cos_of_the_normalised_inputs_to_both_networks():
    """``agent.fourier_freqs: [1, 2]``: each network's input is ``x``, then ``sin(pi f x)`` and ``cos(pi f x)`` for
    each frequency, ``x`` the normalised inputs; a layer with them builds and trains."""
    from hac.networks import Features, _inputs

    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    feats = Features(3, (1.0, 2.0))
    x = torch.tensor([[0.25, -0.5, 1.0]])
    z = torch.pi * torch.tensor([0.25, 0.5, -0.5, -1.0, 1.0, 2.0])  # each input times 1 and 2, in that order
    assert feats.out_dim == 15
    assert torch.allclose(feats(x), torch.cat([x, torch.sin(z)[None], torch.cos(z)[None]], -1), atol=1e-6)
    layer = HACLayer(0, sp.state, sp.goal, sp.action, 5, LossConfig(), fourier_freqs=(1.0, 2.0), batch_size=16)
    s = torch.tensor([[2.5, 8.0]])
    x = torch.cat([*_inputs(layer.actor, s, s)], -1)
    assert layer.actor.features.out_dim == 4 * 5 and torch.allclose(layer.actor.features(x)[:, 4:12:2], torch.sin(torch.pi * x), atol=1e-6)
    _, batch = _batch(32, done=True)
    layer.add(batch)
    assert torch.isfinite(layer.update()["critic_loss"])


def test_sac_s_temperature_steps_at_lr_alpha_or_else_at_the_actor_s_rate():
    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    cfg = LossConfig(algo="sac", actor_objective="q")
    for lr_alpha, want in ((None, 0.01), (0.002, 0.002)):
        layer = HACLayer(0, sp.state, sp.goal, sp.action, 5, cfg, n_critics=2, lr_actor=0.01, lr_alpha=lr_alpha)
        (group,) = [g for g in layer.optimizer.param_groups if any(p is layer.log_alpha for p in g["params"])]
        assert group["lr"] == want
