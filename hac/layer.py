"""One HAC layer: a goal-conditioned actor-critic with its own TorchRL replay buffer."""

from __future__ import annotations

import contextlib
import copy
import math

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from envs.keys import TRANSITION_KEYS
from envs.spaces import Box
from hac.loss import UPDATE_DTYPES, LossConfig, actor_loss, critic_loss, noise_shapes, validate
from hac.networks import Actor, BoundedCritic, CategoricalCritic


class HACLayer(nn.Module):
    """Layer ``i``: ``pi_i(s, g) -> a`` and ``Q_i(s, g, a)`` in [-H, 0], trained off-policy.

    ``goal_box`` is G for the top layer and V below; ``action_box`` is A for layer 0 and V above.
    ``reach`` (with ``f_state_to_action``) makes subgoals relative to the state: see ``Actor``.
    ``relative`` ``(f_state_pos, f_goal_pos, scale)`` also feeds the networks the goal's position
    relative to the state's (``networks._inputs``).
    ``target_tau`` None means no target networks (as in the original HAC); a value in (0, 1]
    keeps Polyak-averaged copies (TD3 uses 0.005). ``policy_delay`` updates the actor every that
    many critic updates (TD3: 2). ``loss.algo`` "sac" gives a Gaussian actor and a learned
    temperature ``log_alpha`` (starting at ``log(alpha_init)``, stepped at ``lr_alpha``, default
    ``lr_actor``); ``loss.critic`` "distributional" a ``CategoricalCritic``.
    """

    def __init__(
        self,
        index: int,
        state_box: Box,
        goal_box: Box,
        action_box: Box,
        H: int,
        loss: LossConfig,
        n_critics: int = 1,
        hidden: int = 64,
        depth: int = 3,
        lr_actor: float = 1e-3,
        lr_critic: float = 1e-3,
        target_tau: float | None = None,
        policy_delay: int = 1,
        buffer_size: int = 1_000_000,
        batch_size: int = 1024,
        device: str | torch.device = "cpu",
        generator: torch.Generator | None = None,
        noise_generator: torch.Generator | None = None,
        reach: torch.Tensor | None = None,
        f_state_to_action=None,
        fourier_freqs: tuple[float, ...] = (),
        relative: tuple | None = None,
        alpha_init: float = 0.1,
        lr_alpha: float | None = None,
        update_dtype: str = "float32",
    ):
        super().__init__()
        validate(loss)
        if update_dtype not in UPDATE_DTYPES:
            raise ValueError(f"agent.update_dtype must be one of {', '.join(UPDATE_DTYPES)}, got {update_dtype!r}")
        if update_dtype == "bfloat16" and torch.device(device).type == "cuda" and not torch.cuda.is_bf16_supported():
            raise ValueError("agent.update_dtype=bfloat16: this GPU has no bfloat16 support; use agent.update_dtype=float32")
        self.update_dtype = update_dtype
        self.index, self.H, self.loss_cfg = index, H, loss
        self.goal_box, self.action_box = goal_box, action_box
        sac = loss.algo == "sac"
        self.actor = Actor(state_box, goal_box, action_box, hidden, depth, reach, f_state_to_action, fourier_freqs, relative,
                           gaussian=sac)
        critic_cls = CategoricalCritic if loss.critic == "distributional" else BoundedCritic
        self.critic = critic_cls(state_box, goal_box, action_box, H, n_critics, hidden, depth, fourier_freqs, relative)
        if sac:
            if alpha_init <= 0:
                raise ValueError(f"agent.alpha_init must be > 0, got {alpha_init}")
            self.log_alpha = nn.Parameter(torch.full((1,), math.log(alpha_init)))
        self.target_tau = target_tau
        if target_tau is not None:
            if not sac:  # SAC bootstraps from the online actor's samples: no target actor
                self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
            self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.to(device)
        # one optimiser, one step for both networks (fused: one kernel for all parameters)
        fused = torch.device(device).type in ("cpu", "cuda")
        groups = [{"params": self.actor.parameters(), "lr": lr_actor}, {"params": self.critic.parameters(), "lr": lr_critic}]
        if sac:
            groups.append({"params": [self.log_alpha], "lr": lr_actor if lr_alpha is None else lr_alpha})
        self.optimizer = torch.optim.Adam(groups, fused=fused)
        self.policy_delay = policy_delay
        self.generator = generator  # replay sampling (CPU indices)
        self.noise_generator = noise_generator  # TD3's target noise, on the layer's device (None: torch's global RNG)
        self.batch_size = batch_size
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(buffer_size, device=device), generator=generator)
        self.n_updates = 0

    def pi(self, s: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        """``(B, dim S), (B, dim goal) -> (B, dim action)``"""
        return self.actor(s, g)

    def reduce_level(self, reduce: str | None) -> float | None:
        """The quantile level of a ``"q<level>"`` reduce (None for ``mean``, ``min`` and None); a ValueError for a
        reduce this layer's critic cannot give (a planner checks its ``ensemble_reduce`` with it when set up)."""
        if not (isinstance(reduce, str) and reduce.startswith("q")):
            if reduce not in (None, "mean", "min"):
                raise ValueError(f"the critic ensemble's reduce must be mean, min or q<level> (e.g. q0.9), got {reduce!r}")
            return None
        if not isinstance(self.critic, CategoricalCritic):
            raise ValueError(f"a quantile distance ({reduce!r}) needs a distributional critic (agent.critic=distributional): "
                             "with this one pick ensemble_reduce=min or mean")
        level = float(reduce[1:])
        if not 0 < level < 1:
            raise ValueError(f"the quantile level must be in (0, 1), got {reduce!r}")
        return level

    def Q(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, reduce: str | None = "mean",
          cap: float | None = None) -> torch.Tensor:
        """``(B,)`` Q value (ensemble ``mean`` or ``min``; ``None`` keeps ``(n, B)``). A distributional
        critic also gives ``"q<level>"`` (e.g. ``"q0.9"``): minus the ``level``-quantile of the actions
        still to go, the ensemble's most pessimistic (a planner's cautious distance).

        ``cap`` (with ``min`` or ``q<level>``, the pessimistic reduces): only distances ``-Q < cap`` need be
        exact. The critics are then asked one at a time, each only on the rows whose distance still reads
        below ``cap``; a row at or past it keeps the value it has, still ``>= cap`` (what the PRM needs of a
        pair that is no edge)."""
        level = self.reduce_level(reduce)
        if cap is not None and reduce is not None and reduce != "mean" and self.critic.net.n > 1 and s.dim() == 2:
            return self._capped(s, g, a, level, cap)
        if level is not None:
            return self.critic.quantile(s, g, a, level).min(0).values
        q = self.critic(s, g, a)
        if reduce is None:
            return q
        return q.min(0).values if reduce == "min" else q.mean(0)

    def _capped(self, s: torch.Tensor, g: torch.Tensor, a: torch.Tensor, level: float | None, cap: float) -> torch.Tensor:
        """``Q`` with ``cap`` (see ``Q``): member by member, on the rows still below ``cap``."""
        def member(m: int, rows) -> torch.Tensor:
            if level is None:
                return self.critic(s[rows], g[rows], a[rows], member=m)[0]
            return self.critic.quantile(s[rows], g[rows], a[rows], level, member=m)[0]

        q = member(0, slice(None))
        for m in range(1, self.critic.net.n):
            rows = torch.nonzero(q > -cap).reshape(-1)
            if not len(rows):
                break
            q[rows] = torch.minimum(q[rows], member(m, rows))
        return q

    def forward(self, batch, noise: dict[str, torch.Tensor] | None, actor_step: bool) -> dict[str, torch.Tensor]:
        """This layer's losses on ``batch`` (a TensorDict or a dict of its tensors): the critic's TD
        loss, its ``q`` (n, B) and target ``y`` (B,), and on an ``actor_step`` the actor's loss. ``noise``: the loss's
        standard normal draws (``draw_noise``, shapes from ``hac.loss.noise_shapes``). ``update`` calls it as it is;
        ``hac.stacked`` calls it for all layers at once (with their parameters joined in place of
        this layer's: every output gains a leading layer dimension)."""
        sac = self.loss_cfg.algo == "sac"
        t_actor = getattr(self, "target_actor", self.actor)  # SAC, or no target networks: the online actor
        t_critic = self.target_critic if self.target_tau is not None else self.critic
        log_alpha = self.log_alpha if sac else None
        c_loss, q, y = critic_loss(self.critic, t_critic, t_actor, batch, self.loss_cfg, self.H, noise, log_alpha)
        out = {"critic_loss": c_loss, "q": q.detach(), "y": y}
        if actor_step:
            out["actor_loss"] = actor_loss(self.actor, self.critic, batch, self.loss_cfg, noise, log_alpha)
        return out

    def draw_noise(self, batch) -> dict[str, torch.Tensor]:
        """The standard normal draws this layer's loss needs for ``batch`` (``hac.loss.noise_shapes``:
        none for DDPG, TD3's target noise, SAC's two action samples), from its ``noise_generator``."""
        shapes = noise_shapes(batch, self.action_box.dim, self.loss_cfg.algo)
        dev = self.actor.a_c.device
        return {name: torch.randn(shape, generator=self.noise_generator, device=dev) for name, shape in shapes.items()}

    def update(self, batch: TensorDict | None = None) -> dict[str, torch.Tensor]:
        """One gradient step of critic and (every ``policy_delay`` steps) actor on a sampled batch.

        Both losses are summed and trained by one backward pass: the actor's loss sees the critic's
        weights as constants, and the critic's target is computed without gradients, so each network
        gets exactly its own gradient. The actor is improved against the critic from before this step.
        Returns tensors of the step's statistics. ``batch``: use it instead of sampling one.
        """
        if batch is None:
            batch = self.buffer.sample(self.batch_size)
        self.n_updates += 1
        actor_step = self.n_updates % self.policy_delay == 0
        noise = self.draw_noise(batch)
        with self.autocast():
            out = self(batch, noise, actor_step)
        loss = out["critic_loss"] + out["actor_loss"] if actor_step else out["critic_loss"]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if actor_step and self.target_tau is not None:
            self._polyak()
        stats = {"critic_loss": out["critic_loss"].detach(), "q_mean": out["q"].mean(), "target_mean": out["y"].mean()}
        if actor_step:
            stats["actor_loss"] = out["actor_loss"].detach()
        if hasattr(self, "log_alpha"):
            stats["alpha"] = self.log_alpha.detach().exp()[0]
        return stats

    def autocast(self):
        """The context the update's forward pass runs in: with ``update_dtype`` "bfloat16", ``torch.autocast``
        on the layer's device (matmuls in bfloat16, accumulated in float32; the networks hand float32 on,
        ``EnsembleMLP``), else none. The Bellman target, target networks and all, leaves it (``hac.loss.critic_loss``):
        float32 as without it. The backward pass runs outside it, as autocast wants."""
        if self.update_dtype == "float32":
            return contextlib.nullcontext()
        return torch.autocast(self.actor.a_c.device.type, dtype=torch.bfloat16)

    @torch.no_grad()
    def _polyak(self) -> None:
        for net, target in self.target_pairs():
            torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), self.target_tau)

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        """``(network, its Polyak-averaged target)`` for each target this layer keeps."""
        return [(getattr(self, name), getattr(self, f"target_{name}")) for name in ("actor", "critic")
                if hasattr(self, f"target_{name}")]

    def sample_batches(self, n: int) -> TensorDict:
        """``n`` training batches at once, ``(n, batch_size)``: one draw from the buffer instead of
        ``n`` (uniform with replacement, so the same distribution as ``n`` separate draws)."""
        flat = self.buffer.sample(n * self.batch_size).select(*TRANSITION_KEYS)
        return flat.reshape(n, self.batch_size)

    def add(self, transitions: TensorDict) -> None:
        if transitions.numel() > 0:
            self.buffer.extend(transitions)

    # -- the replay buffer in a checkpoint ------------------------------------------------------
    def buffer_state(self) -> dict:
        """The replay buffer's ``state_dict`` with only its filled rows: a checkpoint grows with what
        was collected, not with ``buffer_size`` (an ant's 3 empty 1M-row buffers are 700 MB)."""
        state = self.buffer.state_dict()
        rows, n = self.buffer._storage._storage, state["_storage"]["_len"]  # TorchRL's rows (None: nothing yet)
        if self.buffer._storage.initialized and rows is not None and n < rows.shape[0]:
            state["_storage"]["_storage"] = rows[:n].clone().state_dict()  # a clone: a view saves all the storage under it
        return state

    def load_buffer_state(self, state: dict) -> None:
        """Restore ``buffer_state()`` (or a full TorchRL ``state_dict``) into this layer's empty buffer,
        back at its full capacity so that writing goes on where it stopped."""
        if len(self.buffer) or self.buffer._storage.initialized:
            raise ValueError("load_buffer_state needs an empty buffer: load a checkpoint into a freshly built agent")
        storage, n = self.buffer._storage, state["_storage"]["_len"]
        if n > storage.max_size:
            raise ValueError(f"the saved replay buffer of layer {self.index} holds {n} transitions, more than its "
                             f"buffer_size {storage.max_size}: resume with agent.buffer_size >= {n}")
        self.buffer.load_state_dict(state)
        rows, cap = storage._storage, storage.max_size
        if not storage.initialized:  # saved before its first write: the first extend sets the storage up
            return
        if rows.shape[0] < cap:  # (rows past the saved ones are never read: uninitialised, as TorchRL's own)
            full = rows.apply(lambda v: v.new_empty((cap, *v.shape[1:])), batch_size=[cap])
            full[: rows.shape[0]] = rows
            storage._storage = rows = full
        if storage.device not in (None, "auto"):
            storage._storage = rows.to(storage.device)
