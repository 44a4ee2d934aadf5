"""One gradient step for every layer at once, when the layers' networks have the same shapes.

In the point maze every layer maps (s, g) of the same sizes to an action of the same size, so the k
layers' losses can run as one pass: ``HACLayer.forward`` (the per-layer losses of ``hac.loss``) of
one template layer, called with every layer's parameters joined along their first dimension in
place of its own (the networks and losses then take a leading layer dimension: ``EnsembleMLP``). On a
small CPU the update cost is mostly per-operation overhead, so this is about k times fewer
operations for the same mathematics: each layer's loss, gradient and optimiser step are exactly
those of ``HACLayer.update`` on the same batch. (``torch.vmap`` over ``HACLayer.forward`` gives the
same numbers, but its batching rules made a step 20-30% slower here; ``torch.func.functional_call``
too, but its name lookups cost 10% of a step, so ``_Swap`` looks the slots up once.)
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from envs.keys import TRANSITION_KEYS
from hac.layer import HACLayer


class _Swap:
    """Calls a module with other tensors in place of some of its parameters and buffers, as
    ``torch.func.functional_call`` does, with each slot (its owner's parameter or buffer table)
    looked up once instead of at every call."""

    def __init__(self, module: torch.nn.Module, names: list[str]):
        self.names, self.slots = list(names), []
        for name in self.names:
            path, _, leaf = name.rpartition(".")
            owner = module.get_submodule(path)
            self.slots.append((owner._parameters if leaf in owner._parameters else owner._buffers, leaf))

    def __call__(self, tensors: dict[str, torch.Tensor], fn):
        saved = [table[leaf] for table, leaf in self.slots]
        try:
            for (table, leaf), name in zip(self.slots, self.names):
                table[leaf] = tensors[name]
            return fn()
        finally:
            for (table, leaf), t in zip(self.slots, saved):
                table[leaf] = t


def _stacked_buffers(layers: list[HACLayer], template: HACLayer) -> dict[str, torch.Tensor]:
    """The buffers that differ between layers (the boxes' centres and half ranges, ``reach``,
    ``relative_action``), stacked as ``(k, 1, d)`` so they broadcast over ``(k, B, d)``; those the
    layers share stay the template's. A layer without ``reach`` brings ``a_h`` (see ``Actor``)."""
    k, per_layer = len(layers), []
    for la in layers:
        b = dict(la.named_buffers())
        for net in ("actor", "target_actor"):
            if f"{net}.a_h" in b and getattr(la, net).reach is None:
                b[f"{net}.reach"] = b[f"{net}.a_h"]
        per_layer.append(b)
    out = {}
    for name, ref in template.named_buffers():
        values = [b[name] for b in per_layer]
        if any(v.shape != ref.shape or not torch.equal(v, ref) for v in values):
            out[name] = torch.stack(values).reshape(k, *[1] * max(0, 2 - ref.dim()), *ref.shape)
    return out


def can_stack(layers: list[HACLayer]) -> bool:
    """True when every layer's actor and critic have the same shapes and settings."""
    a = layers[0]
    same = lambda f: all(f(la) == f(a) for la in layers)  # noqa: E731
    return (len(layers) > 1
            and all(la.actor.rel_scale is None for la in layers)  # relative inputs: a python branch per layer
            and same(lambda la: [tuple(w.shape) for w in la.actor.net.weights])
            and same(lambda la: [tuple(w.shape) for w in la.critic.net.weights])
            and same(lambda la: tuple(la.action_box.center.shape))  # f_{S->V}(s) and A alike (relative_action)
            and same(lambda la: (la.actor.features.freqs.tolist(), la.critic.features.freqs.tolist()))
            and same(lambda la: (la.H, la.loss_cfg, la.target_tau is None, la.policy_delay, la.batch_size, la.update_dtype)))


class StackedUpdate:
    """``HACLayer.update`` for all ``layers`` in one pass; ``can_stack(layers)`` must hold.

    The template module is a layer with relative subgoals, if any (its python code runs for every
    layer; a layer without them brings ``relative_action`` False and ``reach`` = ``a_h``, see ``Actor``).
    Parameters are stacked anew at each step (so gradients reach every layer's own tensors, which
    its optimiser state, Polyak averaging and ``load_state_dict`` update in place); the buffers,
    which do not change, once: build it after the layers are on their device. The step itself is
    one Adam over all layers (``_joint_optimizer``).
    """

    def __init__(self, layers: list[HACLayer]):
        if not can_stack(layers):
            raise ValueError("these layers' networks differ in shape or settings: update them one by one")
        self.layers = list(layers)
        self.template = next((la for la in self.layers if la.actor.reach is not None), self.layers[0])
        self.names = [n for n, _ in self.template.named_parameters()]
        self._own = [[dict(la.named_parameters())[n] for la in self.layers] for n in self.names]  # the same tensors all run
        self.buffers = _stacked_buffers(self.layers, self.template)
        self.params = [p for la in self.layers for g in la.optimizer.param_groups for p in g["params"]]
        self.online, self.targets = [], []
        if self.template.target_tau is not None:
            for la in self.layers:
                for net, target in la.target_pairs():
                    self.online += list(net.parameters())
                    self.targets += list(target.parameters())
        self._swap = _Swap(self.template, self.names + list(self.buffers))
        self._joint, self._joint_ident, self._joint_lrs = None, None, None

    def _stacked_params(self) -> dict[str, torch.Tensor]:
        return {n: torch.cat(ps) for n, ps in zip(self.names, self._own)}  # (k * n, ...): see EnsembleMLP

    def step(self, batches: list[TensorDict] | TensorDict | None = None) -> dict[str, torch.Tensor]:
        """One update of every layer; ``batches``: one batch per layer (a list, or already stacked as
        ``(k, batch_size)``); None samples them. Returns the statistics of ``HACLayer.update``, each
        a ``(k,)`` tensor: entry i is layer i's."""
        layers, first = self.layers, self.layers[0]
        if batches is None:
            batches = [la.buffer.sample(la.batch_size) for la in layers]
        b = batches if isinstance(batches, TensorDictBase) else torch.stack(batches)  # (k, B)
        batch = {name: b[name] for name in TRANSITION_KEYS}
        for la in layers:
            la.n_updates += 1
        actor_step = first.n_updates % first.policy_delay == 0
        noise = first.draw_noise(batch)  # layer 0's stream for all
        state = {**self._stacked_params(), **self.buffers}
        with first.autocast():
            out = self._swap(state, lambda: self.template(batch, noise, actor_step))
        loss = out["critic_loss"].sum() + out["actor_loss"].sum() if actor_step else out["critic_loss"].sum()
        for p in self.params:
            p.grad = None  # what zero_grad(set_to_none=True) does, without walking the modules again
        loss.backward()
        self._joint_optimizer().step()
        if actor_step and self.targets:  # every layer's Polyak average in one foreach call
            with torch.no_grad():  # else every target weight drags an ever longer autograd history along
                torch._foreach_lerp_(self.targets, self.online, first.target_tau)
        stats = {"critic_loss": out["critic_loss"].detach(), "q_mean": out["q"].mean((1, 2)), "target_mean": out["y"].mean(1)}
        if actor_step:
            stats["actor_loss"] = out["actor_loss"].detach()
        if hasattr(first, "log_alpha"):
            stats["alpha"] = torch.cat([la.log_alpha.detach() for la in layers]).exp()
        return stats

    def _joint_optimizer(self) -> torch.optim.Optimizer:
        """One Adam over every layer's parameters, one parameter group per distinct set of
        hyperparameters (2 groups, actors and critics, when the layers share learning rates), so a
        step is 2 fused kernels instead of 2 per layer. Each parameter's state is the very dict its
        layer's optimiser holds, so checkpoints keep working per layer; rebuilt whenever a layer's
        optimiser got new state or groups (``load_state_dict``) or new learning rates."""
        opts = [la.optimizer for la in self.layers]
        ident = [o.state for o in opts] + [g for o in opts for g in o.param_groups]
        lrs = [g["lr"] for o in opts for g in o.param_groups]  # a schedule's new rates (train.lr_decay) rebuild it too
        old = self._joint_ident
        if old is None or len(old) != len(ident) or any(a is not b for a, b in zip(old, ident)) or lrs != self._joint_lrs:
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
            self._joint, self._joint_ident, self._joint_lrs = joint, ident, lrs
        return self._joint
