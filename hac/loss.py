"""The bounded-Q actor-critic losses of one HAC layer (DDPG as in the original, or TD3).

Pure functions of the networks and a batch (random draws come in as tensors), so the per-layer
update (``HACLayer.update``) and the all-layers update (``hac.stacked``, the same functions with
the layers' parameters joined) share them; the Bellman target is clipped to [-H, 0].
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from envs import keys


class LossConfig(NamedTuple):
    gamma: float = 0.98
    algo: str = "ddpg"  # "ddpg": mean over the critic ensemble; "td3": min, with target smoothing
    target_noise: float = 0.2  # TD3: std of target-policy noise, as a fraction of the action half-range
    target_noise_clip: float = 0.5
    actor_reg: float = 0.0  # weight of the squared pre-tanh activation (keeps the actor off its bounds)
    # "q": maximise Q (the original). "logit": minimise the critic's pre-sigmoid logit z (Q = -H sigmoid(z)),
    # which has the same maximiser but keeps a gradient where Q saturates at -H; there the plain objective
    # is flat, and a top-layer actor stuck at a corner of the subgoal bounds never leaves it.
    actor_objective: str = "logit"


def bellman_target(reward: torch.Tensor, done: torch.Tensor, next_q: torch.Tensor, gamma: float, H: int) -> torch.Tensor:
    """``y = clip(r + gamma * (1 - done) * Q(s', g, pi(s', g)), -H, 0)``, all ``(B,)``."""
    return (reward + gamma * (1.0 - done.float()) * next_q).clamp(-float(H), 0.0)


def target_noise_shape(batch, action_dim: int) -> tuple[int, ...]:
    """The shape of TD3's target-policy noise for ``batch``: that of the target action."""
    return (*batch[keys.T_NEXT_STATE].shape[:-1], action_dim)


def critic_loss(critic, target_critic, target_actor, batch, cfg: LossConfig, H: int, noise: torch.Tensor | None = None):
    """Mean squared TD error over the ensemble; returns ``(loss, q (n, B), y (B,))``. With networks
    stacked over L layers (``hac.stacked``) every shape gains a leading L: the loss is ``(L,)``.

    ``noise``: TD3's standard normal draws, shaped as the target action (``target_noise_shape``)."""
    s, g, a = batch[keys.T_STATE], batch[keys.T_GOAL], batch[keys.T_ACTION]
    s2 = batch[keys.T_NEXT_STATE]
    with torch.no_grad():
        a2 = target_actor(s2, g)
        if cfg.algo == "td3":
            if noise is None:
                raise ValueError("TD3's critic loss needs the target noise draws: pass noise= (HACLayer.target_noise)")
            half = target_actor.a_h
            noise = (noise * cfg.target_noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip) * half
            a2 = torch.maximum(torch.minimum(a2 + noise, target_actor.a_c + half), target_actor.a_c - half)
        q2 = target_critic(s2, g, a2)
        q2 = q2.min(-2).values if cfg.algo == "td3" else q2.mean(-2)  # over the ensemble
        y = bellman_target(batch[keys.T_REWARD].reshape(q2.shape), batch[keys.T_DONE].reshape(q2.shape), q2, cfg.gamma, H)
    q = critic(s, g, a)
    return ((q - y.unsqueeze(-2)) ** 2).mean(-1).sum(-1), q, y


def actor_loss(actor, critic, batch, cfg: LossConfig):
    """``-mean Q(s, g, pi(s, g))`` or ``mean z(s, g, pi(s, g))`` (see ``actor_objective``; mean over
    the ensemble), plus the optional pre-tanh penalty. The critic's weights are constants here, so
    this loss can be summed with the critic's and both trained by one backward pass. Stacked
    networks (``hac.stacked``): one loss per layer, ``(L,)``."""
    s, g = batch[keys.T_STATE], batch[keys.T_GOAL]
    pre = actor.pre_tanh(s, g)
    a = actor.squash(s, pre)
    if cfg.actor_objective == "logit":
        loss = critic.logits(s, g, a, detach=True).mean((-2, -1))
    else:
        loss = -critic(s, g, a, detach=True).mean((-2, -1))
    if cfg.actor_reg > 0:
        loss = loss + cfg.actor_reg * (pre**2).mean((-2, -1))
    return loss
