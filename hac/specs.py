"""Typed specs of what a run builds: the agent (``AgentSpec``) and what a worker process acts with
(``ActingSpec``: the env's spec, the agent's, the torch threads). ``hac.factory`` reads them from the
Hydra config; everything below it, worker processes included, gets these specs, never the config.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torchrl.envs import Compose, InitTracker, TensorDictPrimer, TransformedEnv

from envs.registry import EnvSpec
from hac.agent import HACAgent
from hac.layer import HACLayer
from hac.loss import LossConfig
from hac.policy import Exploration, HierarchicalPolicy


@dataclass(frozen=True)
class AgentSpec:
    """A k-layer HAC agent's shapes and learning settings (``conf/agent/*.yaml``, plus ``layers`` and
    ``device``). ``build(spaces, seed)`` gives the agent; ``policy(agent, seed)`` its acting policy."""

    layers: int
    H: int
    loss: LossConfig = LossConfig()
    n_critics: int = 1
    hidden: int = 64
    depth: int = 3
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    lr_alpha: float | None = None
    alpha_init: float = 0.1
    target_tau: float | None = None
    policy_delay: int = 1
    buffer_size: int = 1_000_000
    batch_size: int = 1024
    relative_subgoals: bool = True
    relative_inputs: bool = False
    fourier_freqs: tuple[float, ...] = ()
    exploration: Exploration = field(default_factory=Exploration)
    device: str = "cpu"
    update_dtype: str = "float32"

    def build(self, spaces, seed: int) -> HACAgent:
        """The agent, its layers' replay-sampling and TD3-noise streams seeded from ``seed``."""
        k, H = self.layers, self.H
        layers = []
        for i in range(k):
            layers.append(HACLayer(
                index=i, state_box=spaces.state, goal_box=spaces.goal if i == k - 1 else spaces.subgoal,
                action_box=spaces.action if i == 0 else spaces.subgoal, H=H, loss=self.loss, n_critics=self.n_critics,
                hidden=self.hidden, depth=self.depth, lr_actor=self.lr_actor, lr_critic=self.lr_critic,
                target_tau=self.target_tau, policy_delay=self.policy_delay, buffer_size=self.buffer_size,
                batch_size=self.batch_size, device=self.device, alpha_init=self.alpha_init, lr_alpha=self.lr_alpha,
                generator=torch.Generator().manual_seed(seed + 100 + i),  # replay sampling draws CPU indices
                noise_generator=torch.Generator(device=self.device).manual_seed(seed + 200 + i),
                reach=spaces.subgoal_reach(H**i) if (i > 0 and self.relative_subgoals) else None,
                f_state_to_action=spaces.f_state_to_subgoal, fourier_freqs=tuple(self.fourier_freqs),
                relative=_relative_inputs(spaces, i, k, H) if self.relative_inputs else None,
                update_dtype=self.update_dtype,
            ))
        return HACAgent(layers, spaces, H)

    def policy(self, agent: HACAgent, seed: int) -> HierarchicalPolicy:
        """The hierarchy's acting policy (training exploration; tests switch it off), seeded from ``seed``."""
        return HierarchicalPolicy(agent, self.exploration, generator=torch.Generator(device=self.device).manual_seed(seed + 1))


def _relative_inputs(spaces, i: int, k: int, H: int) -> tuple:
    """Layer i's relative goal input: goal position (in G) minus the state's, per the distance its
    H ** (i + 1) primitive steps can cover (at most the goal box's half range)."""
    top = i == k - 1
    f_goal_pos = (lambda g: g) if top else spaces.f_subgoal_to_goal
    scale = torch.minimum(spaces.subgoal_reach(H ** (i + 1))[:2], spaces.goal.half_range)
    return spaces.f_state_to_goal, f_goal_pos, scale


def with_policy_state(env, policy: HierarchicalPolicy) -> TransformedEnv:
    """The env plus ``is_init`` and the policy's carried per-layer state (reset to zeros)."""
    return TransformedEnv(env, Compose(InitTracker(), TensorDictPrimer(policy.state_spec(env.batch_size))))


@dataclass(frozen=True)
class ActingSpec:
    """What a process acts with: the env's spec, the agent's, and its torch threads. Picklable: the
    async collector's workers and the evaluator process get this."""

    env: EnvSpec
    agent: AgentSpec
    num_threads: int = 1


def acting(spec: ActingSpec, num_envs: int, seed: int, test: bool = False) -> tuple[TransformedEnv, HierarchicalPolicy]:
    """The one way to build an acting hierarchy: a batched env of ``num_envs`` carrying the policy
    state, and the policy (fresh weights: load a checkpoint's or receive the trainer's). ``test``:
    the env draws the test pairs (``EnvSpec.build``). Used by the collector workers, the evaluator
    process and ``bench/``."""
    torch.set_num_threads(spec.num_threads)
    env = spec.env.build(num_envs, seed, test=test)
    policy = spec.agent.policy(spec.agent.build(env.spaces, seed), seed)
    return with_policy_state(env, policy), policy
