"""The maths of SAC and the distributional critic, on hand-made values."""

import math

import pytest
import torch
from tensordict import TensorDict

from envs import keys
from envs.point_maze import PointMazeEnv
from hac.layer import HACLayer
from hac.loss import LossConfig, actor_loss, bellman_target, categorical_target, critic_loss, validate
from hac.networks import Actor, CategoricalCritic, squashed_gaussian_log_prob
from hac.policy import Exploration, HierarchicalPolicy
from tests.helpers import make_agent

H = 5
ATOMS = -torch.arange(H + 1.0)


def _spaces():
    return PointMazeEnv(num_envs=1, seed=0).spaces


def _onehot(d: int) -> torch.Tensor:
    return torch.nn.functional.one_hot(torch.tensor(d), H + 1).float()


def test_categorical_target_shifts_splits_and_clips_hand_made_distributions():
    step = lambda p, r, done, gamma: categorical_target(  # noqa: E731
        p, bellman_target(torch.tensor(r), torch.tensor(done), ATOMS, gamma, H), H)
    # gamma 1, reward -1: exactly one more action to go
    assert torch.equal(step(_onehot(2), -1.0, False, 1.0), _onehot(3))
    # gamma 0.9: d = 2 becomes 1 + 0.9 * 2 = 2.8 actions, split 0.2 / 0.8 between 2 and 3
    assert torch.allclose(step(_onehot(2), -1.0, False, 0.9), torch.tensor([0, 0, 0.2, 0.8, 0, 0]))
    # a mixture moves atom by atom; mass already at H stays at H (the clip to -H)
    p = torch.tensor([0.5, 0.0, 0.0, 0.0, 0.25, 0.25])
    assert torch.allclose(step(p, -1.0, False, 1.0), torch.tensor([0, 0.5, 0, 0, 0, 0.5]))
    # terminal: all mass at the reward itself (0: reached; -H: a missed subgoal test)
    assert torch.equal(step(p, 0.0, True, 0.98), _onehot(0))
    assert torch.equal(step(p, -float(H), True, 0.98), _onehot(H))
    # always a distribution
    q = torch.softmax(torch.randn(64, H + 1), -1)
    out = categorical_target(q, bellman_target(-torch.ones(64, 1), torch.zeros(64, 1), ATOMS, 0.98, H), H)
    assert torch.allclose(out.sum(-1), torch.ones(64)) and bool((out >= 0).all())


def test_distributional_critic_is_bounded_optimistic_and_its_loss_is_the_cross_entropy_to_the_target():
    sp = _spaces()
    c = CategoricalCritic(sp.state, sp.goal, sp.action, H, n=2)
    s = torch.randn(256, 2) * 50
    q = c(s, s, s)
    assert q.shape == (2, 256) and bool((q <= 0).all() and (q >= -H).all())
    with torch.no_grad():
        for b in c.net.biases:
            b.zero_()
        for w in c.net.weights:
            w.zero_()
    assert torch.allclose(c(s, s, s), torch.full((2, 256), -0.067), atol=1e-4)  # untrained: optimistic, as the sigmoid's
    # the loss against a target critic whose distribution is known
    actor = Actor(sp.state, sp.goal, sp.action)
    target = CategoricalCritic(sp.state, sp.goal, sp.action, H, n=2)
    n = 16
    s = torch.rand(n, 2) * 11
    batch = TensorDict({keys.T_STATE: s, keys.T_GOAL: s + 1, keys.T_ACTION: torch.zeros(n, 2), keys.T_REWARD: -torch.ones(n),
                        keys.T_NEXT_STATE: s, keys.T_DONE: torch.zeros(n, dtype=torch.bool)}, batch_size=[n])
    for algo in ("ddpg", "td3"):
        cfg = LossConfig(algo=algo, critic="distributional", actor_objective="q", gamma=1.0, target_noise=0.0)
        loss, q, y = critic_loss(c, target, actor, batch, cfg, H, noise={"target": torch.zeros(n, 2)})
        with torch.no_grad():
            p2 = target.log_probs(s, s + 1, actor(s, s + 1)).exp()  # (2, n, H + 1)
            if algo == "ddpg":
                p2 = p2.mean(0)
            else:  # the member with the lower expectation, per sample
                p2 = torch.where(((p2 * ATOMS).sum(-1)[0] <= (p2 * ATOMS).sum(-1)[1]).unsqueeze(-1), p2[0], p2[1])
            m = torch.cat([torch.zeros(n, 1), p2[:, :-2], p2[:, -2:].sum(-1, keepdim=True)], -1)  # shift by one, clip at H
            ce = -(m * c.log_probs(s, s + 1, torch.zeros(n, 2))).sum(-1).mean(-1).sum()
        assert torch.allclose(loss, ce, atol=1e-5), algo
        assert torch.allclose(y, (m * ATOMS).sum(-1), atol=1e-5)
        assert q.shape == (2, n) and torch.allclose(q, c(s, s + 1, torch.zeros(n, 2)), atol=1e-6)  # each member's expectation


def test_the_distributional_critic_refuses_the_logit_objective():
    with pytest.raises(ValueError, match="actor_objective=q"):
        validate(LossConfig(critic="distributional", actor_objective="logit"))


def test_sac_log_prob_is_the_tanh_squashed_gaussian_density():
    torch.manual_seed(0)
    mean, log_std = torch.randn(500, 3), torch.rand(500, 3) * 3 - 2
    eps = torch.randn(500, 3)
    u = mean + log_std.exp() * eps
    base = torch.distributions.Normal(mean, log_std.exp())
    ref = torch.distributions.TransformedDistribution(base, [torch.distributions.TanhTransform()])
    x = torch.tanh(u).clamp(-1 + 1e-6, 1 - 1e-6)
    ok = torch.tanh(u).abs() < 0.999  # where torch's inverse tanh is still exact in float32
    got = squashed_gaussian_log_prob(u, eps, log_std)
    assert torch.allclose(got[ok.all(-1)], ref.log_prob(x).sum(-1)[ok.all(-1)], atol=1e-3)
    # the correction's stable form holds far into saturation, where 1 - tanh(u)^2 underflows
    big = torch.tensor([[20.0]])
    assert torch.isfinite(squashed_gaussian_log_prob(big, torch.zeros(1, 1), torch.zeros(1, 1))).all()
    assert math.isclose(float(squashed_gaussian_log_prob(big, torch.zeros(1, 1), torch.zeros(1, 1))),
                        -0.5 * math.log(2 * math.pi) - 2 * (math.log(2) - 20 - math.log1p(math.exp(-40))), rel_tol=1e-5)


def _sac_layer(**kw) -> HACLayer:
    sp = _spaces()
    cfg = LossConfig(algo="sac", actor_objective="q", **kw)
    return HACLayer(0, sp.state, sp.goal, sp.action, H, cfg, n_critics=2, target_tau=0.005, batch_size=16, buffer_size=100)


def _batch(n=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(n, 2, generator=g) * 11
    return TensorDict({keys.T_STATE: s, keys.T_GOAL: torch.rand(n, 2, generator=g) * 11,
                       keys.T_ACTION: torch.rand(n, 2, generator=g) * 2 - 1, keys.T_REWARD: -torch.ones(n), keys.T_NEXT_STATE: s + 0.1,
                       keys.T_DONE: torch.zeros(n, dtype=torch.bool)}, batch_size=[n])


def test_sac_critic_target_is_the_soft_min_value_clipped():
    layer = _sac_layer()
    b = _batch()
    eps = torch.randn(16, 2)
    _, _, y = critic_loss(layer.critic, layer.target_critic, layer.actor, b, layer.loss_cfg, H, noise={"target": eps},
                          log_alpha=layer.log_alpha)
    with torch.no_grad():
        s2, g = b[keys.T_NEXT_STATE], b[keys.T_GOAL]
        a2, logp2, _ = layer.actor.sample(s2, g, eps)
        soft = layer.target_critic(s2, g, a2).min(0).values - layer.log_alpha.exp() * logp2
        assert torch.allclose(y, (-1 + 0.98 * soft).clamp(-H, 0), atol=1e-6)
        assert not torch.allclose(y, (-1 + 0.98 * layer.target_critic(s2, g, a2).min(0).values).clamp(-H, 0))  # the bonus counts


@pytest.mark.parametrize("target_entropy, grows", [(100.0, True), (-100.0, False)])
def test_sac_temperature_rises_when_the_policy_is_less_random_than_its_target(target_entropy, grows):
    layer = _sac_layer(target_entropy=target_entropy)
    before = float(layer.log_alpha.detach())
    for seed in range(5):
        layer.update(_batch(seed=seed))
    assert (float(layer.log_alpha.detach()) > before) == grows
    stats = layer.update(_batch())
    assert math.isclose(float(stats["alpha"]), math.exp(float(layer.log_alpha.detach())), rel_tol=1e-6)


def test_sac_actor_loss_holds_the_temperature_term_and_its_gradient_sign():
    layer = _sac_layer(target_entropy=-2.0)
    b = _batch()
    eps = torch.randn(16, 2)
    loss = actor_loss(layer.actor, layer.critic, b, layer.loss_cfg, {"actor": eps}, layer.log_alpha)
    loss.backward()
    with torch.no_grad():
        a, logp, _ = layer.actor.sample(b[keys.T_STATE], b[keys.T_GOAL], eps)
        q = layer.critic(b[keys.T_STATE], b[keys.T_GOAL], a).min(0).values
        alpha = layer.log_alpha.exp()
        ref = (alpha * logp - q).mean() + 0.0 - (layer.log_alpha * (logp - 2.0)).mean()
    assert torch.allclose(loss, ref, atol=1e-5)
    assert torch.allclose(layer.log_alpha.grad, -(logp - 2.0).mean().reshape(1), atol=1e-5)  # only the temperature's own term
    assert layer.critic.net.weights[0].grad is None  # the critic is a constant in the actor's loss


def test_sac_s_default_target_entropy_is_minus_twice_the_action_dimension():
    layer = _sac_layer()  # target_entropy None: -2 x dim A = -4 on the point maze
    b, eps = _batch(), torch.randn(16, 2)
    actor_loss(layer.actor, layer.critic, b, layer.loss_cfg, {"actor": eps}, layer.log_alpha).backward()
    with torch.no_grad():
        _, logp, _ = layer.actor.sample(b[keys.T_STATE], b[keys.T_GOAL], eps)
    assert torch.allclose(layer.log_alpha.grad, -(logp - 4.0).mean().reshape(1), atol=1e-5)


def _ddpg_layer(objective: str, reg: float) -> HACLayer:
    sp = _spaces()
    cfg = LossConfig(algo="ddpg", actor_objective=objective, actor_reg=reg)
    return HACLayer(0, sp.state, sp.goal, sp.action, H, cfg, n_critics=2, target_tau=0.005, batch_size=16, buffer_size=100)


def test_the_logit_objective_is_the_critic_s_mean_logit_plus_the_pre_tanh_penalty():
    layer, b = _ddpg_layer("logit", 0.05), _batch()
    loss = actor_loss(layer.actor, layer.critic, b, layer.loss_cfg)
    with torch.no_grad():
        s, g = b[keys.T_STATE], b[keys.T_GOAL]
        pre = layer.actor.pre_tanh(s, g)
        ref = layer.critic.logits(s, g, layer.actor.squash(s, pre)).mean() + 0.05 * (pre**2).mean()
    assert torch.allclose(loss, ref, atol=1e-6)


def test_a_critic_that_reads_minus_h_everywhere_gives_the_logit_objective_a_gradient_and_q_none():
    """Why the default minimises the logit: a sigmoid critic saturated at -H (early in training, far goals) has no
    slope in the action, so maximising Q teaches the actor nothing there."""
    grads = {}
    for objective in ("q", "logit"):
        layer, b = _ddpg_layer(objective, 0.0), _batch()
        with torch.no_grad():
            layer.critic.net.biases[-1].fill_(1e4)  # z huge: Q = -H on every action
        actor_loss(layer.actor, layer.critic, b, layer.loss_cfg).backward()
        grads[objective] = sum(float(p.grad.abs().sum()) for p in layer.actor.parameters() if p.grad is not None)
    assert grads["q"] == 0.0 and grads["logit"] > 1e-3


def test_sac_acts_with_its_mean_at_test_time_and_samples_while_exploring():
    agent = make_agent(k=1, H=H, n_critics=2)
    sp = agent.spaces
    layer = HACLayer(0, sp.state, sp.goal, sp.action, H, LossConfig(algo="sac", actor_objective="q"), n_critics=2)
    s, g = torch.rand(64, 2) * 11, torch.rand(64, 2) * 11
    mean, _ = layer.actor.gaussian_params(s, g)
    assert torch.allclose(layer.pi(s, g), sp.action.center + sp.action.half_range * torch.tanh(mean))
    agent.layers[0] = layer
    explore = HierarchicalPolicy(agent, Exploration(random_prob=0.0, noise=0.0, lambda_test=0.0),
                                 generator=torch.Generator().manual_seed(0))
    a, _ = explore._choose(0, s, g, torch.zeros(64, dtype=torch.bool))
    assert not torch.allclose(a, layer.pi(s, g))  # noise 0, yet the Gaussian's own samples differ from the mean
    assert bool((a <= sp.action.high).all() and (a >= sp.action.low).all())
    greedy, _ = HierarchicalPolicy(agent, explore=False)._choose(0, s, g, torch.zeros(64, dtype=torch.bool))
    assert torch.equal(greedy, layer.pi(s, g))


@pytest.mark.parametrize("algo, critic, closs", [("sac", "sigmoid", "mse"), ("ddpg", "distributional", "mse"),
                                                 ("sac", "distributional", "mse"), ("ddpg", "sigmoid", "bce")])
def test_new_layers_learn_a_terminal_reward_and_bootstrap_a_self_loop(algo, critic, closs):
    """Terminal transitions with reward -1 (Q -> -1) and, toward a far goal, non-terminal self-loops
    with reward -1, whose fixed point -1 / (1 - gamma) = -50 the clip holds at -H (Q -> -5)."""
    sp = _spaces()
    layer = HACLayer(0, sp.state, sp.goal, sp.action, H, LossConfig(algo=algo, critic=critic, actor_objective="q", critic_loss=closs),
                     n_critics=2, target_tau=0.05, batch_size=128, buffer_size=1000, lr_critic=3e-3)
    n = 256
    s = torch.rand(n, 2) * 5
    far = s + 6.0
    done = torch.arange(2 * n) < n
    layer.add(TensorDict({keys.T_STATE: torch.cat([s, s]), keys.T_GOAL: torch.cat([s, far]), keys.T_ACTION: torch.zeros(2 * n, 2),
                          keys.T_REWARD: -torch.ones(2 * n), keys.T_NEXT_STATE: torch.cat([s, s]), keys.T_DONE: done},
                         batch_size=[2 * n]))
    for _ in range(400):
        layer.update()
    with torch.no_grad():
        q_end, q_loop = layer.Q(s, s, torch.zeros(n, 2)), layer.Q(s, far, torch.zeros(n, 2))
    assert -1.3 < float(q_end.mean()) < -0.7, float(q_end.mean())
    assert float(q_loop.mean()) < -3.5, float(q_loop.mean())  # bootstrapped toward the clip
    assert bool((q_loop >= -H).all() and (q_end <= 0).all())


def test_a_distributional_layer_gives_planners_a_pessimistic_quantile_distance():
    sp = _spaces()
    layer = HACLayer(0, sp.state, sp.goal, sp.action, H, LossConfig(critic="distributional", actor_objective="q"), n_critics=2)
    probs = torch.tensor([[0.5, 0.0, 0.3, 0.0, 0.2, 0.0], [0.1, 0.1, 0.1, 0.6, 0.1, 0.0]])  # the two members
    layer.critic.log_probs = lambda s, g, a, detach=False, member=None: probs.log().unsqueeze(1).expand(2, len(s), H + 1)
    s = torch.zeros(3, 2)
    assert torch.allclose(layer.Q(s, s, s, reduce="mean"), torch.full((3,), -(1.4 + 2.5) / 2))
    assert torch.equal(layer.Q(s, s, s, reduce="q0.5"), torch.full((3,), -3.0))  # member 0: 0 (cdf 0.5), member 1: 3
    assert torch.equal(layer.Q(s, s, s, reduce="q0.95"), torch.full((3,), -4.0))  # 4 and 4
    assert torch.equal(layer.Q(s, s, s, reduce="q0.25"), torch.full((3,), -2.0))  # 0 and 2
    with pytest.raises(ValueError, match="in \\(0, 1\\)"):
        layer.Q(s, s, s, reduce="q1.5")
    plain = HACLayer(0, sp.state, sp.goal, sp.action, H, LossConfig())
    with pytest.raises(ValueError, match="agent.critic=distributional"):
        plain.Q(s, s, s, reduce="q0.9")
    with pytest.raises(ValueError, match="mean, min or q<level>"):
        plain.Q(s, s, s, reduce="median")


class _FixedLogits(torch.nn.Module):
    """A sigmoid critic whose logits are given: ``Q = -H sigmoid(z)``."""

    def __init__(self, z):
        super().__init__()
        self.z = torch.nn.Parameter(torch.as_tensor(z, dtype=torch.float32))

    def logits(self, s, g, a, detach=False):
        return self.z

    def forward(self, s, g, a, detach=False):
        return -H * torch.sigmoid(self.z)


def test_the_bce_critic_loss_pulls_a_saturated_logit_back_where_the_mse_cannot():
    """``agent.critic_loss=bce``: the cross-entropy of ``sigmoid(z)`` to ``p = -y / H``, so its gradient in z is
    ``(sigmoid(z) - p) / B``, while MSE's carries ``sigmoid'(z)``: at z = -30 (the critic says 0 actions to go) and a
    target of -H it is about -1 / B for BCE and ~0 for MSE. Both share the Bellman target and the minimiser."""
    z = [[-30.0, 0.0, 2.0, math.log(0.2 / 0.8)]]  # (n = 1, B = 4)
    b = TensorDict({keys.T_STATE: torch.zeros(4, 2), keys.T_GOAL: torch.zeros(4, 2), keys.T_ACTION: torch.zeros(4, 2),
                    keys.T_NEXT_STATE: torch.zeros(4, 2), keys.T_REWARD: torch.tensor([-5.0, -1.0, 0.0, -1.0]),
                    keys.T_DONE: torch.tensor([True, False, True, True])}, batch_size=[4])
    target = _FixedLogits([[0.0, 0.0, 0.0, 0.0]])  # next Q -2.5 everywhere
    out = {}
    for closs in ("bce", "mse"):
        critic = _FixedLogits(z)
        loss, q, y = critic_loss(critic, target, lambda s2, g: s2, b, LossConfig(critic_loss=closs), H)
        loss.backward()
        out[closs] = (loss, q, y, critic.z.grad[0])
    y = torch.tensor([-5.0, -1.0 + 0.98 * -2.5, 0.0, -1.0])
    p = -y / H
    assert torch.allclose(out["bce"][2], y) and torch.allclose(out["mse"][2], y)  # the same target
    assert torch.allclose(out["bce"][1], out["mse"][1].detach())  # the same Q reported
    sig = torch.sigmoid(torch.tensor(z[0]))
    assert torch.allclose(out["bce"][3], (sig - p) / 4, atol=1e-6)
    bce = -(p * torch.log(sig.clamp_min(1e-30)) + (1 - p) * torch.log1p(-sig)).mean()
    assert torch.allclose(out["bce"][0], bce, atol=1e-5)
    assert out["bce"][3][0] < -0.24 and abs(out["mse"][3][0]) < 1e-9  # the saturated logit: pulled back only by BCE
    assert abs(out["bce"][3][3]) < 1e-6  # sigmoid(z) = p = 0.2: the minimiser


def test_the_bce_loss_is_the_sigmoid_critic_s_only():
    validate(LossConfig(critic_loss="bce"))
    with pytest.raises(ValueError, match="agent.critic_loss must be one of mse, bce"):
        validate(LossConfig(critic_loss="huber"))
    with pytest.raises(ValueError, match="applies to the sigmoid critic"):
        validate(LossConfig(critic="distributional", actor_objective="q", critic_loss="bce"))


def test_the_config_s_critic_loss_reaches_every_layer(conf_dir):
    from hydra import compose, initialize_config_dir

    from hac.factory import agent_spec

    for value in ("bce", "mse"):
        with initialize_config_dir(conf_dir, version_base="1.3"):
            cfg = compose("train", overrides=[f"agent.critic_loss={value}"])
        agent = agent_spec(cfg).build(_spaces(), seed=0)
        assert [la.loss_cfg.critic_loss for la in agent.layers] == [value] * 3
