"""One gradient step for every layer at once, when the layers' networks have the same shapes.

In the point maze every layer maps (s, g) of the same sizes to an action of the same size, so the k
actors (and the k critics) can run as one batched matmul per network layer. On a small CPU the
update cost is mostly per-operation overhead, so this is about k times fewer operations for the
same mathematics: each layer's loss, gradient and optimiser step are exactly those of
``HACLayer.update`` on the same batch.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from envs import keys
from hac.layer import HACLayer
from hac.loss import bellman_target


def _net_params(nets) -> list[tuple[tuple, tuple]]:
    """Per MLP layer, the k networks' weight and bias parameters (the same objects for the whole run:
    optimisers, Polyak averaging and ``load_state_dict`` all update them in place)."""
    return list(zip(zip(*[list(n.weights) for n in nets]), zip(*[list(n.biases) for n in nets])))


def _stack_mlp(params, detach: bool = False):
    """``_net_params`` of k ``EnsembleMLP`` of n networks each -> list of ``(k*n, in, out)``, ``(k*n, 1, out)``."""
    out = []
    for ws, bs in params:
        w, b = torch.cat(ws), torch.cat(bs)
        out.append((w.detach(), b.detach()) if detach else (w, b))
    return out


def _run(params, x: torch.Tensor) -> torch.Tensor:
    """``x (k*n, B, in) -> (k*n, B, out)`` through stacked ReLU layers."""
    last = len(params) - 1
    for i, (w, b) in enumerate(params):
        x = torch.baddbmm(b, x, w)
        if i < last:
            x = torch.relu(x)
    return x


def _buf(layers, module: str, name: str) -> torch.Tensor:
    return torch.stack([getattr(getattr(la, module), name) for la in layers]).unsqueeze(1)  # (k, 1, d)


def _constants(layers: list[HACLayer]) -> dict:
    """What does not change between updates, computed once per set of layers: the stacked input /
    output normalisers, the relative-subgoal masks and reaches, and the parameter lists (the
    tensors are updated in place, so the lists stay valid). Kept on the first layer; build the
    layers on their device before the first update."""
    key = tuple(id(la) for la in layers)
    cache = layers[0].__dict__.setdefault("_stack_cache", {})
    c = cache.get(key)
    if c is None or any(a is not b for a, b in zip(c["layers"], layers)):
        k = len(layers)
        dev = layers[0].actor.s_c.device
        c = {name: _buf(layers, "actor", name) for name in ("s_c", "s_h", "g_c", "g_h", "a_c", "a_h")}
        c["relative"] = torch.tensor([la.actor.reach is not None for la in layers], device=dev).view(k, 1, 1)
        c["reach"] = torch.stack([la.actor.reach if la.actor.reach is not None else la.actor.a_h for la in layers]).unsqueeze(1)
        c["params"] = [p for la in layers for g in la.optimizer.param_groups for p in g["params"]]
        c["online_params"], c["target_params"] = [], []
        if layers[0].target_tau is not None:
            for la in layers:
                for net, target in ((la.actor, la.target_actor), (la.critic, la.target_critic)):
                    c["online_params"] += list(net.parameters())
                    c["target_params"] += list(target.parameters())
        for name in ("actor", "critic", "target_actor", "target_critic"):
            nets = [getattr(la, name if layers[0].target_tau is not None else name.removeprefix("target_")).net for la in layers]
            c[f"{name}_params"] = _net_params(nets)
        c["layers"] = list(layers)
        cache[key] = c
    return c


def _joint_optimizer(layers: list[HACLayer], c: dict) -> torch.optim.Optimizer:
    """One Adam over every layer's parameters, one parameter group per distinct set of
    hyperparameters (2 groups, actors and critics, when the layers share learning rates), so a
    step is 2 fused kernels instead of 2 per layer. Each parameter's state is the very dict its
    layer's optimiser holds, so checkpoints keep working per layer; rebuilt whenever a layer's
    optimiser got new state or groups (``load_state_dict``)."""
    opts = [la.optimizer for la in layers]
    ident = [o.state for o in opts] + [g for o in opts for g in o.param_groups]
    old = c.get("joint_ident")
    if old is None or len(old) != len(ident) or any(a is not b for a, b in zip(old, ident)):
        groups: dict[tuple, list] = {}
        for o in opts:
            for g in o.param_groups:
                hyper = tuple(sorted((k, v) for k, v in g.items() if k != "params"))
                groups.setdefault(hyper, []).extend(g["params"])
        joint = torch.optim.Adam([{"params": ps, **dict(h)} for h, ps in groups.items()], fused=opts[0].defaults.get("fused"))
        for o in opts:
            for g in o.param_groups:
                for p in g["params"]:
                    joint.state[p] = o.state[p]  # shared: Adam fills these dicts in place
        c["joint"], c["joint_ident"] = joint, ident
    return c["joint"]


def can_stack(layers: list[HACLayer]) -> bool:
    """True when every layer's actor and critic have the same shapes and settings."""
    a = layers[0]
    same = lambda f: all(f(la) == f(a) for la in layers)  # noqa: E731
    return (len(layers) > 1
            and all(la.actor.rel_scale is None for la in layers)  # the stacked pass has no relative inputs
            and same(lambda la: [tuple(w.shape) for w in la.actor.net.weights])
            and same(lambda la: [tuple(w.shape) for w in la.critic.net.weights])
            and same(lambda la: (la.actor.features.freqs.numel(), la.critic.features.freqs.numel()))
            and same(lambda la: (la.H, la.loss_cfg, la.target_tau is None, la.policy_delay, la.batch_size)))


def stacked_update(layers: list[HACLayer], batches: list[TensorDict] | TensorDict | None = None) -> list[dict[str, torch.Tensor]]:
    """``HACLayer.update`` for all layers in one pass (see the module docstring); ``can_stack`` must hold.

    ``batches``: one batch per layer (a list, or already stacked as ``(k, batch_size)``); None samples them."""
    k, first = len(layers), layers[0]
    cfg, H = first.loss_cfg, first.H
    n = first.critic.net.n
    if batches is None:
        batches = [la.buffer.sample(la.batch_size) for la in layers]
    b = batches if isinstance(batches, TensorDictBase) else torch.stack(batches)  # (k, B)
    s, g, a, s2 = b[keys.T_STATE], b[keys.T_GOAL], b[keys.T_ACTION], b[keys.T_NEXT_STATE]
    has_targets = first.target_tau is not None
    c = _constants(layers)
    actor0, critic0 = first.actor, first.critic
    s_c, s_h, g_c, g_h, a_c, a_h, relative, reach = (c[name] for name in ("s_c", "s_h", "g_c", "g_h", "a_c", "a_h", "relative", "reach"))
    f_s = actor0.f_state_to_action

    def pre_tanh(params, s_, g_):
        x = actor0.features(torch.cat([(s_ - s_c) / s_h, (g_ - g_c) / g_h], -1))  # (k, B, in)
        return _run(params, x)  # (k, B, da)

    def squash(s_, pre):
        base = torch.where(relative, f_s(s_) if f_s is not None else a_c, a_c)
        scale = torch.where(relative, reach, a_h)
        return torch.maximum(torch.minimum(base + scale * torch.tanh(pre), a_c + a_h), a_c - a_h)

    def logits(params, s_, g_, a_):
        x = critic0.features(torch.cat([(s_ - s_c) / s_h, (g_ - g_c) / g_h, (a_ - a_c) / a_h], -1))
        x = x.unsqueeze(1).expand(k, n, *x.shape[1:]).reshape(k * n, *x.shape[1:])
        return (_run(params, x)[..., 0] + critic0.q_offset).reshape(k, n, -1)  # (k, n, B)

    with torch.no_grad():
        a2 = squash(s2, pre_tanh(_stack_mlp(c["target_actor_params"]), s2, g))
        if cfg.algo == "td3":
            noise = torch.randn(a2.shape, generator=first.noise_generator, device=a2.device)  # layer 0's stream for all
            noise = (noise * cfg.target_noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            a2 = torch.maximum(torch.minimum(a2 + noise * a_h, a_c + a_h), a_c - a_h)
        q2 = -H * torch.sigmoid(logits(_stack_mlp(c["target_critic_params"]), s2, g, a2))
        q2 = q2.min(1).values if cfg.algo == "td3" else q2.mean(1)  # (k, B)
        y = bellman_target(b[keys.T_REWARD].reshape(k, -1), b[keys.T_DONE].reshape(k, -1), q2, cfg.gamma, H)
    critic_params = _stack_mlp(c["critic_params"])
    q = -H * torch.sigmoid(logits(critic_params, s, g, a))  # (k, n, B)
    c_loss = ((q - y.unsqueeze(1)) ** 2).mean(-1).sum(-1)  # (k,) as critic_loss per layer
    for la in layers:
        la.n_updates += 1
    actor_step = first.n_updates % first.policy_delay == 0
    loss = c_loss.sum()
    if actor_step:
        pre = pre_tanh(_stack_mlp(c["actor_params"]), s, g)
        z = logits([(w.detach(), bb.detach()) for w, bb in critic_params], s, g, squash(s, pre))
        a_loss = z.mean((1, 2)) if cfg.actor_objective == "logit" else (H * torch.sigmoid(z)).mean((1, 2))
        if cfg.actor_reg > 0:
            a_loss = a_loss + cfg.actor_reg * (pre**2).mean((1, 2))
        loss = loss + a_loss.sum()
    for p in c["params"]:
        p.grad = None  # what zero_grad(set_to_none=True) does, without walking the modules again
    loss.backward()
    _joint_optimizer(layers, c).step()
    if actor_step and has_targets:  # every layer's Polyak average in one foreach call
        with torch.no_grad():  # else every target weight drags an ever longer autograd history along
            torch._foreach_lerp_(c["target_params"], c["online_params"], first.target_tau)
    stats = []
    for i in range(k):
        st = {"critic_loss": c_loss[i].detach(), "q_mean": q[i].detach().mean(), "target_mean": y[i].mean()}
        if actor_step:
            st["actor_loss"] = a_loss[i].detach()
        stats.append(st)
    return stats
