"""The bounded-Q actor-critic losses of one HAC layer: DDPG as in the original, TD3 or SAC, with a
sigmoid critic (``Q = -H sigmoid(z)``) or a distributional one (a categorical distribution over the
0..H actions still to go, ``hac.networks.CategoricalCritic``).

Pure functions of the networks and a batch (random draws come in as tensors, ``noise_shapes``), so
the per-layer update (``HACLayer.update``) and the all-layers update (``hac.stacked``, the same
functions with the layers' parameters joined) share them; the Bellman target is clipped to [-H, 0].
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from envs import keys

ALGOS = ("ddpg", "td3", "sac")
CRITICS = ("sigmoid", "distributional")
CRITIC_LOSSES = ("mse", "bce")
UPDATE_DTYPES = ("float32", "bfloat16")  # the matmuls of an update (HACLayer.autocast)


class LossConfig(NamedTuple):
    gamma: float = 0.98
    # "ddpg": mean over the critic ensemble; "td3": min, with target smoothing; "sac": a Gaussian
    # actor, min over the ensemble, the entropy bonus alpha * H(pi) with alpha learned
    algo: str = "ddpg"
    target_noise: float = 0.2  # TD3: std of target-policy noise, as a fraction of the action's own half-range (a relative
                               # subgoal layer's: its reach, not the box's: on the ant reacher the box's 8 m against a 2.4 m reach)
    target_noise_clip: float = 0.5
    actor_reg: float = 0.0  # weight of the squared pre-tanh activation (keeps the actor off its bounds)
    # "q": maximise Q (the original). "logit": minimise the critic's pre-sigmoid logit z (Q = -H sigmoid(z)),
    # which has the same maximiser but keeps a gradient where Q saturates at -H; there the plain objective
    # is flat, and a top-layer actor stuck at a corner of the subgoal bounds never leaves it.
    actor_objective: str = "logit"
    critic: str = "sigmoid"  # "sigmoid" | "distributional"
    # the sigmoid critic's regression: "mse": (Q - y)^2 (the original); "bce": cross-entropy of sigmoid(z) = -Q / H against
    # -y / H, whose gradient in z, sigmoid(z) + y / H, never vanishes: MSE's carries sigmoid'(z), so a logit driven far
    # (the top layer's actor pushes it, actor_objective=logit) can no longer be pulled back by any target
    critic_loss: str = "mse"
    # SAC: the entropy the temperature aims at; None: -2 dim(action) (FourRooms: 90% on 5 of 5 seeds at 72k-100k
    # env steps, where SAC's usual -dim(action) got to 0.68-0.88 by 150k, 2 seeds)
    target_entropy: float | None = None


def validate(cfg: LossConfig) -> None:
    """A clear error for settings that do not go together."""
    if cfg.algo not in ALGOS:
        raise ValueError(f"agent.algo must be one of {', '.join(ALGOS)}, got {cfg.algo!r}")
    if cfg.critic not in CRITICS:
        raise ValueError(f"agent.critic must be one of {', '.join(CRITICS)}, got {cfg.critic!r}")
    if cfg.critic_loss not in CRITIC_LOSSES:
        raise ValueError(f"agent.critic_loss must be one of {', '.join(CRITIC_LOSSES)}, got {cfg.critic_loss!r}")
    if cfg.critic == "distributional" and cfg.critic_loss != "mse":
        raise ValueError("agent.critic_loss applies to the sigmoid critic: agent.critic=distributional has its own cross-entropy")
    if cfg.actor_objective not in ("q", "logit"):
        raise ValueError(f"agent.actor_objective must be 'q' or 'logit', got {cfg.actor_objective!r}")
    if cfg.critic == "distributional" and cfg.actor_objective == "logit":
        raise ValueError("agent.critic=distributional has no sigmoid logit to descend: set agent.actor_objective=q")
    if cfg.algo == "sac" and cfg.actor_objective == "logit":  # the entropy is in Q's units, not the logit's
        raise ValueError("agent.algo=sac weighs its entropy against Q: set agent.actor_objective=q (or use agent=sac)")


def bellman_target(reward: torch.Tensor, done: torch.Tensor, next_q: torch.Tensor, gamma: float, H: int) -> torch.Tensor:
    """``y = clip(r + gamma * (1 - done) * Q(s', g, pi(s', g)), -H, 0)``, all ``(B,)`` (or broadcast)."""
    return (reward + gamma * (1.0 - done.float()) * next_q).clamp(-float(H), 0.0)


def categorical_target(probs: torch.Tensor, values: torch.Tensor, H: int) -> torch.Tensor:
    """The distribution over d = 0..H of the Bellman-shifted atoms: ``probs (..., H + 1)`` of the
    next state's atoms, ``values (..., H + 1)`` what each atom becomes (``bellman_target`` of ``-j``,
    in [-H, 0]). Each ``-value`` falls between two atoms and is split between them in proportion to
    its nearness (C51's projection; with gamma 1 and r = -1 it is the exact shift d -> d + 1).
    Returns ``(..., H + 1)``, summing to 1."""
    b = (-values).clamp(0.0, float(H))
    grid = torch.arange(H + 1, dtype=probs.dtype, device=probs.device)
    w = (1.0 - (b.unsqueeze(-1) - grid).abs()).clamp(min=0.0)  # (..., source atom, target atom)
    return (probs.unsqueeze(-1) * w).sum(-2)


def noise_shapes(batch, action_dim: int, algo: str) -> dict[str, tuple[int, ...]]:
    """The standard normal draws a loss needs, by name: TD3's target-policy noise (``target``);
    SAC's next-state (``target``) and current-state (``actor``) action samples. All shaped as the
    batch's actions."""
    shape = (*batch[keys.T_NEXT_STATE].shape[:-1], action_dim)
    return {"ddpg": {}, "td3": {"target": shape}, "sac": {"target": shape, "actor": shape}}[algo]


def _log_alpha(log_alpha: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``log_alpha`` (``(1,)``, or ``(L,)`` stacked) shaped to broadcast against ``like`` (``(B,)`` or ``(L, B)``)."""
    if log_alpha is None:
        raise ValueError("SAC's losses need the layer's temperature: pass log_alpha=")
    return log_alpha.reshape(-1, *[1] * (like.dim() - 1))


def _need(noise: dict | None, name: str, algo: str) -> torch.Tensor:
    if noise is None or name not in noise:
        raise ValueError(f"{algo}'s losses need the {name!r} noise draws: pass noise= (HACLayer.draw_noise)")
    return noise[name]


def critic_loss(critic, target_critic, target_actor, batch, cfg: LossConfig, H: int, noise: dict | None = None,
                log_alpha: torch.Tensor | None = None):
    """The critic's TD loss summed over the ensemble; returns ``(loss, q (n, B), y (B,))``. With
    networks stacked over L layers (``hac.stacked``) every shape gains a leading L: the loss is ``(L,)``.

    Sigmoid critic: mean squared error to ``y`` (``critic_loss`` "bce": the cross-entropy of ``sigmoid(z)`` to
    ``-y / H``, the same minimiser). Distributional: cross-entropy to the shifted, clipped
    next-state distribution (``categorical_target``); ``q`` and ``y`` are then expectations.
    ``noise``: the draws of ``noise_shapes``. SAC: ``target_actor`` is the online actor (SAC keeps no
    target actor) and ``log_alpha`` the temperature; the entropy bonus joins the target."""
    s, g, a = batch[keys.T_STATE], batch[keys.T_GOAL], batch[keys.T_ACTION]
    s2 = batch[keys.T_NEXT_STATE]
    dist = cfg.critic == "distributional"
    with torch.no_grad(), torch.autocast(s2.device.type, enabled=False):  # the target in float32 (update_dtype=bfloat16)
        logp2 = None
        if cfg.algo == "sac":
            a2, logp2, _ = target_actor.sample(s2, g, _need(noise, "target", "sac"))
        else:
            a2 = target_actor(s2, g)
        if cfg.algo == "td3":  # target smoothing in the actor's own range at s2 (a relative subgoal layer's: its reach)
            lo, hi = target_actor.bounds(s2)
            eps = (_need(noise, "target", "td3") * cfg.target_noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            a2 = torch.maximum(torch.minimum(a2 + eps * target_actor.spread, hi), lo)
        bonus = 0.0 if logp2 is None else -_log_alpha(log_alpha, logp2).exp() * logp2  # (B,): the soft value's entropy term
        if dist:
            p2 = target_critic.log_probs(s2, g, a2).exp()  # (n, B, H + 1)
            if cfg.algo == "ddpg":
                p2 = p2.mean(-3)
            else:  # per sample, the member with the lowest expectation (TD3's and SAC's min)
                pick = (p2 * target_critic.atoms).sum(-1).argmin(-2, keepdim=True)  # (1, B)
                p2 = p2.gather(-3, pick.unsqueeze(-1).expand(*pick.shape, H + 1)).squeeze(-3)
            shape = p2.shape[:-1]
            r = batch[keys.T_REWARD].reshape(shape).unsqueeze(-1)
            d = batch[keys.T_DONE].reshape(shape).unsqueeze(-1)
            shifted = target_critic.atoms + (bonus.unsqueeze(-1) if logp2 is not None else 0.0)
            target = categorical_target(p2, bellman_target(r, d, shifted, cfg.gamma, H), H)  # (B, H + 1)
            y = (target * target_critic.atoms).sum(-1)
        else:
            q2 = target_critic(s2, g, a2)
            q2 = q2.mean(-2) if cfg.algo == "ddpg" else q2.min(-2).values  # over the ensemble
            y = bellman_target(batch[keys.T_REWARD].reshape(q2.shape), batch[keys.T_DONE].reshape(q2.shape),
                               q2 + bonus, cfg.gamma, H)
    if dist:
        logp = critic.log_probs(s, g, a)  # (n, B, H + 1)
        q = (logp.detach().exp() * critic.atoms).sum(-1)
        return -(target.unsqueeze(-3) * logp).sum(-1).mean(-1).sum(-1), q, y
    if cfg.critic_loss == "bce":
        z = critic.logits(s, g, a)
        p = (-y / H).clamp(0.0, 1.0).unsqueeze(-2).expand_as(z)  # the target as sigmoid(z)'s share of -H
        return F.binary_cross_entropy_with_logits(z, p, reduction="none").mean(-1).sum(-1), -H * torch.sigmoid(z.detach()), y
    q = critic(s, g, a)
    return ((q - y.unsqueeze(-2)) ** 2).mean(-1).sum(-1), q, y


def actor_loss(actor, critic, batch, cfg: LossConfig, noise: dict | None = None, log_alpha: torch.Tensor | None = None):
    """``-mean Q(s, g, pi(s, g))`` or ``mean z(s, g, pi(s, g))`` (see ``actor_objective``; mean over
    the ensemble), plus the optional pre-tanh penalty. The critic's weights are constants here, so
    this loss can be summed with the critic's and both trained by one backward pass. Stacked
    networks (``hac.stacked``): one loss per layer, ``(L,)``.

    SAC: the action is sampled (``noise['actor']``), the objective takes the ensemble's min, and
    ``alpha * log pi`` joins it; the temperature's own loss ``-log_alpha * (log pi + target_entropy)``
    (log pi a constant there) is added, so the one backward pass also steps ``log_alpha``."""
    s, g = batch[keys.T_STATE], batch[keys.T_GOAL]
    if cfg.algo == "sac":
        a, logp, pre = actor.sample(s, g, _need(noise, "actor", "sac"))
    else:
        pre = actor.pre_tanh(s, g)
        a = actor.squash(s, pre)
    if cfg.actor_objective == "logit":
        z = critic.logits(s, g, a, detach=True)
        loss = z.mean((-2, -1))  # (SAC takes actor_objective=q only: ``validate``)
    else:
        q = critic(s, g, a, detach=True)
        loss = -q.min(-2).values.mean(-1) if cfg.algo == "sac" else -q.mean((-2, -1))
    if cfg.actor_reg > 0:
        loss = loss + cfg.actor_reg * (pre**2).mean((-2, -1))
    if cfg.algo == "sac":
        target = -2.0 * actor.action_box.dim if cfg.target_entropy is None else float(cfg.target_entropy)
        la = _log_alpha(log_alpha, logp)
        loss = loss + (la.detach().exp() * logp).mean(-1)
        loss = loss - (la * (logp.detach() + target)).mean(-1)
    return loss
