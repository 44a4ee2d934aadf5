import math

import torch
from tensordict import TensorDict

from envs.four_rooms import PointMazeEnv
from hac import keys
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
    _, q, y = critic_loss(layer.critic, layer.critic, layer.actor, batch, cfg, 5)
    q2 = layer.critic(s, s, layer.actor(s, s)).min(0).values
    assert torch.allclose(y, (-1 + 0.98 * q2).clamp(-5, 0), atol=1e-6)
