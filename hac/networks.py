"""Actor and bounded critic of one HAC layer (Levy et al. 2019: 3x64 ReLU MLPs).

Inputs are rescaled to [-1, 1] from each space's bounds, so one learning rate suits mazes of any
size. The critic ensemble is one batched MLP (weights ``(n, in, out)``), so n critics cost one call.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from envs.spaces import Box


def normalize(x: torch.Tensor, box: Box) -> torch.Tensor:
    """Map ``x`` from ``box`` to [-1, 1]."""
    return (x - box.center) / box.half_range


LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def squashed_gaussian_log_prob(u: torch.Tensor, eps: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """``log p(tanh(u))`` summed over the last dim, for ``u = mean + exp(log_std) * eps``:
    ``sum(-eps^2 / 2 - log_std - log(2 pi) / 2) - sum log(1 - tanh(u)^2)``, the latter in the
    stable form ``2 (log 2 - u - softplus(-2u))``."""
    gauss = (-0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
    return gauss - (2.0 * (math.log(2.0) - u - torch.nn.functional.softplus(-2.0 * u))).sum(-1)



class Features(nn.Module):
    """Input encoding of normalised inputs: ``x`` itself, plus ``sin/cos(pi * f * x)`` for each
    frequency ``f`` (Fourier features; they let a small MLP fit the sharp edges walls put in Q)."""

    def __init__(self, in_dim: int, freqs: tuple[float, ...] = ()):
        super().__init__()
        self.register_buffer("freqs", torch.tensor(freqs, dtype=torch.float32) * math.pi)
        self.out_dim = in_dim * (1 + 2 * len(freqs))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.freqs.numel() == 0:
            return x
        z = (x.unsqueeze(-1) * self.freqs).flatten(-2)
        return torch.cat([x, torch.sin(z), torch.cos(z)], -1)


class EnsembleMLP(nn.Module):
    """``n`` independent ReLU MLPs evaluated in one batched matmul: ``(..., in) -> (n, ..., out)``.

    Given the parameters of ``L`` layers' ensembles end to end (weights ``(L * n, in, out)``:
    ``hac.stacked`` calls the networks so),
    ``(L, B, in) -> (L, n, B, out)``: the same code, one batched matmul for all L * n networks.
    """

    def __init__(self, n: int, in_dim: int, out_dim: int, hidden: int, depth: int):
        super().__init__()
        dims = [in_dim] + [hidden] * depth + [out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for d_in, d_out in zip(dims[:-1], dims[1:]):
            bound = 1.0 / math.sqrt(d_in)
            self.weights.append(nn.Parameter(torch.empty(n, d_in, d_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n, 1, d_out).uniform_(-bound, bound)))
        self.n = n

    @property
    def stacked_layers(self) -> int | None:
        """``L`` when the parameters are those of L layers (see the class docstring), else None."""
        m = next(iter(self.weights._parameters.values())).shape[0]
        if m % self.n:
            raise ValueError(f"weights of {m} networks are not whole ensembles of {self.n}")
        return None if m == self.n else m // self.n

    def forward(self, x: torch.Tensor, detach: bool = False, member: int | None = None) -> torch.Tensor:
        """``detach``: use the weights as constants (gradients flow to ``x`` only). ``member``: only that
        network of the ensemble, ``(1, ..., out)`` (not with stacked parameters)."""
        n, L, d_in = self.n, self.stacked_layers, x.shape[-1]
        if member is not None and L is not None:
            raise ValueError("an ensemble member alone is not supported with stacked parameters")
        if L is None:
            batch = x.shape[:-1]
            single = n == 1 or member is not None  # plain addmm: about half the cost of a batched matmul for one network
            h = x.reshape(-1, d_in) if single else x.reshape(1, -1, d_in).expand(n, -1, -1)
        else:
            batch, single = x.shape[1:-1], False
            h = x if n == 1 and x.dim() == 3 else x.reshape(L, 1, -1, d_in).expand(L, n, -1, d_in).reshape(L * n, -1, d_in)
        last, pick = len(self.weights) - 1, member or 0
        # the ParameterLists' own dicts: iterating the lists costs more than a small layer's matmul
        for k, (w, b) in enumerate(zip(self.weights._parameters.values(), self.biases._parameters.values())):
            if detach:
                w, b = w.detach(), b.detach()
            h = torch.addmm(b[pick], h, w[pick]) if single else torch.baddbmm(b, h, w)
            if k < last:
                h = torch.relu(h)
        if member is not None:
            n = 1
        h = h.float()  # under autocast (agent.update_dtype=bfloat16) the matmuls give bfloat16: what follows stays float32
        return h.reshape(n, *batch, h.shape[-1]) if L is None else h.reshape(L, n, *batch, h.shape[-1])


def _inputs(m: nn.Module, s: torch.Tensor, g: torch.Tensor) -> list[torch.Tensor]:
    """The normalised state and goal, plus (with ``m.rel_scale``) the goal's position relative to
    the state's, in units of ``rel_scale`` (m): what a layer must cover, the same wherever it is."""
    parts = [(s - m.s_c) / m.s_h, (g - m.g_c) / m.g_h]
    if m.rel_scale is not None:
        parts.append((m.f_goal_pos(g) - m.f_state_pos(s)) / m.rel_scale)
    return parts


def _register_relative(m: nn.Module, relative: tuple | None) -> int:
    """``relative``: ``(f_state_pos, f_goal_pos, scale)`` or None; returns the extra input width."""
    m.f_state_pos, m.f_goal_pos = (relative[0], relative[1]) if relative else (None, None)
    m.register_buffer("rel_scale", None if relative is None else relative[2].clone().float())
    return 0 if relative is None else int(relative[2].numel())


class Actor(nn.Module):
    """``pi(s, g)``: tanh output scaled to the action box (primitive actions or subgoals).

    With ``reach`` (a subgoal layer), the subgoal is ``f_{S->V}(s) + reach * tanh(.)`` clipped to
    the box: the layer only proposes subgoals the layer below can physically get to. ``relative``
    adds the goal's position relative to the state's to the inputs (see ``_inputs``).

    The ``relative_action`` buffer (True with ``reach``; not saved) lets ``hac.stacked`` run a layer
    without ``reach`` through the same code as one with it: there it is False and ``reach`` is
    ``a_h``, which gives ``a_c + a_h * tanh(.)`` exactly.

    ``gaussian`` (SAC): the network also outputs a log standard deviation, and ``sample`` draws
    ``squash(mean + std * eps)`` with its log-density; ``forward`` stays the mean's action (test time).
    """

    def __init__(self, state: Box, goal: Box, action: Box, hidden: int = 64, depth: int = 3,
                 reach: torch.Tensor | None = None, f_state_to_action=None, freqs: tuple[float, ...] = (),
                 relative: tuple | None = None, gaussian: bool = False):
        super().__init__()
        self.state_box, self.goal_box, self.action_box = state, goal, action
        self.gaussian = gaussian
        extra = _register_relative(self, relative)
        self.features = Features(state.dim + goal.dim + extra, freqs)
        self.net = EnsembleMLP(1, self.features.out_dim, action.dim * (2 if gaussian else 1), hidden, depth)
        self.f_state_to_action = f_state_to_action
        self.register_buffer("reach", None if reach is None else reach.clone().float())
        self.register_buffer("relative_action", torch.tensor(reach is not None), persistent=False)
        for name, t in (("s_c", state.center), ("s_h", state.half_range), ("g_c", goal.center),
                        ("g_h", goal.half_range), ("a_c", action.center), ("a_h", action.half_range)):
            self.register_buffer(name, t.clone().float())

    def _out(self, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        x = torch.cat(_inputs(self, s, g), -1)
        out = self.net(self.features(x))
        return out[0] if self.net.stacked_layers is None else out[:, 0]

    def pre_tanh(self, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """The pre-tanh action (a Gaussian actor's mean)."""
        out = self._out(s, g)
        return out[..., : self.action_box.dim] if self.gaussian else out

    def gaussian_params(self, s: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A Gaussian actor's pre-tanh mean and log std, the latter squashed into [LOG_STD_MIN, LOG_STD_MAX]."""
        if not self.gaussian:
            raise ValueError("this actor is deterministic (agent.algo ddpg/td3): it has no Gaussian to sample")
        mean, raw = self._out(s, g).chunk(2, dim=-1)
        return mean, LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw) + 1.0)

    def sample(self, s: torch.Tensor, g: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(action, log_prob, mean)`` for standard normal draws ``eps`` (shaped as the action):
        ``u = mean + std * eps``, the action ``squash(u)``, and ``log_prob`` the log-density of
        ``tanh(u)`` (the action normalised to [-1, 1] per dimension; the box's scale is a constant
        and the clip to the box is ignored): ``log N(u) - sum log(1 - tanh(u)^2)``."""
        mean, log_std = self.gaussian_params(s, g)
        u = mean + log_std.exp() * eps
        return self.squash(s, u), squashed_gaussian_log_prob(u, eps, log_std), mean


    def squash(self, s: torch.Tensor, pre: torch.Tensor) -> torch.Tensor:
        """Pre-tanh activation -> action in the box."""
        if self.reach is None:
            return self.a_c + self.a_h * torch.tanh(pre)
        v = self._base(s) + self.reach * torch.tanh(pre)
        return torch.maximum(torch.minimum(v, self.a_c + self.a_h), self.a_c - self.a_h)

    def _base(self, s: torch.Tensor) -> torch.Tensor:
        """What ``reach`` is measured from: ``f_{S->V}(s)`` for a relative subgoal layer, else the box's centre."""
        return torch.where(self.relative_action, self.f_state_to_action(s), self.a_c)

    def bounds(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The actions the actor can give at ``s``, per dimension ``(low, high)``: the box, or (with ``reach``)
        ``f_{S->V}(s) +- reach`` within it."""
        lo, hi = self.a_c - self.a_h, self.a_c + self.a_h
        if self.reach is None:
            return lo.expand(*s.shape[:-1], -1), hi.expand(*s.shape[:-1], -1)
        base = self._base(s)
        return torch.maximum(base - self.reach, lo), torch.minimum(base + self.reach, hi)

    @property
    def spread(self) -> torch.Tensor:
        """The action's own half range per dimension: the box's, or (a relative subgoal layer) its reach, at most the box's."""
        if self.reach is None:
            return self.a_h
        return torch.where(self.relative_action, torch.minimum(self.reach, self.a_h), self.a_h)

    def forward(self, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return self.squash(s, self.pre_tanh(s, g))


class BoundedCritic(nn.Module):
    """``Q(s, g, a) = -H * sigmoid(x + q_offset)`` in (-H, 0), for an ensemble of ``n`` critics.

    ``q_offset = -ln(H / 0.067 - 1)`` makes an untrained critic read about -0.067: optimistic,
    as in the original HAC code. Returns ``(n, ...)``.
    """

    def __init__(self, state: Box, goal: Box, action: Box, H: int, n: int = 1, hidden: int = 64, depth: int = 3,
                 freqs: tuple[float, ...] = (), relative: tuple | None = None):
        super().__init__()
        self.H = H
        self.q_offset = -math.log(H / 0.067 - 1.0)
        extra = _register_relative(self, relative)
        self.features = Features(state.dim + goal.dim + extra + action.dim, freqs)
        self.net = EnsembleMLP(n, self.features.out_dim, 1, hidden, depth)
        for name, t in (("s_c", state.center), ("s_h", state.half_range), ("g_c", goal.center),
                        ("g_h", goal.half_range), ("a_c", action.center), ("a_h", action.half_range)):
            self.register_buffer(name, t.clone().float())

    def logits(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, detach: bool = False,
               member: int | None = None) -> torch.Tensor:
        """``z`` with ``Q = -H * sigmoid(z)``: Q falls as z rises, and z's gradient never vanishes.
        ``detach``: the critic's weights act as constants (for the actor's loss). ``member``: that critic only."""
        x = torch.cat([*_inputs(self, s, g), (a - self.a_c) / self.a_h], -1)
        return self.net(self.features(x), detach, member)[..., 0] + self.q_offset

    def forward(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, detach: bool = False,
                member: int | None = None) -> torch.Tensor:
        return -self.H * torch.sigmoid(self.logits(s, g, a, detach, member))


class CategoricalCritic(nn.Module):
    """A distributional ``Q``: a categorical distribution over the number of this layer's actions
    still to go, ``d in {0, ..., H}`` (SoRB's choice: HAC's Q counts actions to the goal, capped at
    H), for an ensemble of ``n``. ``Q = E[-d]`` lies in [-H, 0] by construction. Returns
    ``(n, ...)`` like ``BoundedCritic``; ``log_probs`` gives the distribution ``(n, ..., H + 1)``.

    The logits start with an offset on ``d = 0`` that makes an untrained critic read about -0.067,
    optimistic as ``BoundedCritic``.
    """

    def __init__(self, state: Box, goal: Box, action: Box, H: int, n: int = 1, hidden: int = 64, depth: int = 3,
                 freqs: tuple[float, ...] = (), relative: tuple | None = None):
        super().__init__()
        self.H = H
        extra = _register_relative(self, relative)
        self.features = Features(state.dim + goal.dim + extra + action.dim, freqs)
        self.net = EnsembleMLP(n, self.features.out_dim, H + 1, hidden, depth)
        offset = torch.zeros(H + 1)
        offset[0] = math.log(H * (H + 1) / 2 / 0.067 - H)  # E[d] = (sum_j j) / (e^c + H) = 0.067
        self.register_buffer("logit_offset", offset)
        self.register_buffer("atoms", -torch.arange(H + 1, dtype=torch.float32))  # the values -d
        for name, t in (("s_c", state.center), ("s_h", state.half_range), ("g_c", goal.center),
                        ("g_h", goal.half_range), ("a_c", action.center), ("a_h", action.half_range)):
            self.register_buffer(name, t.clone().float())

    def log_probs(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, detach: bool = False,
                  member: int | None = None) -> torch.Tensor:
        """``log P(d = j)``, ``(n, ..., H + 1)``. ``detach``: the weights act as constants. ``member``: that
        critic only (``(1, ..., H + 1)``)."""
        x = torch.cat([*_inputs(self, s, g), (a - self.a_c) / self.a_h], -1)
        return torch.log_softmax(self.net(self.features(x), detach, member) + self.logit_offset, -1)

    def logits(self, s, g, a, detach: bool = False):
        raise ValueError("the distributional critic has no sigmoid logit: use agent.actor_objective=q with agent.critic=distributional")

    def quantile(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, level: float, member: int | None = None) -> torch.Tensor:
        """``-d_level``: minus the ``level``-quantile of the steps to go (``level`` 0.9: a pessimistic
        distance), ``(n, ...)``."""
        cdf = self.log_probs(s, g, a, member=member).exp().cumsum(-1)
        return -(cdf < level).sum(-1).clamp(max=self.H).float()

    def forward(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, detach: bool = False,
                member: int | None = None) -> torch.Tensor:
        return (self.log_probs(s, g, a, detach, member).exp() * self.atoms).sum(-1)
