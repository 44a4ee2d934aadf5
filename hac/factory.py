"""``make_*`` factories: the only code below the entry points that reads the Hydra config."""

from __future__ import annotations

import torch
from omegaconf import DictConfig
from torchrl.envs import Compose, InitTracker, TensorDictPrimer, TransformedEnv

from envs.registry import ENVS
from hac.agent import HACAgent
from hac.layer import HACLayer
from hac.loss import LossConfig
from hac.policy import Exploration, HierarchicalPolicy
from hac.transitions import HindsightGoals


def episode_limit(cfg: DictConfig) -> int:
    """The env's step limit: ``env.max_steps``, or H ** layers (what the hierarchy can take)."""
    return int(cfg.env.max_steps) if cfg.env.max_steps is not None else int(cfg.agent.H) ** int(cfg.layers)


def updates_per_layer(cfg: DictConfig) -> list[int]:
    """``train.updates_per_batch`` as one count per layer (an int applies to every layer)."""
    u = cfg.train.updates_per_batch
    return [int(u)] * int(cfg.layers) if isinstance(u, int) else [int(x) for x in u]


def make_env(cfg: DictConfig, num_envs: int, seed: int):
    e = cfg.env
    return ENVS[e.name](map=e.map, resize_factor=e.resize_factor, num_envs=num_envs, max_steps=episode_limit(cfg),
                        goal_threshold=e.goal_threshold, n_substeps=e.n_substeps, action_noise=e.action_noise,
                        seed=seed, device=cfg.device)


def make_agent(cfg: DictConfig, spaces, seed: int) -> HACAgent:
    a, k = cfg.agent, int(cfg.layers)
    loss = LossConfig(gamma=a.gamma, algo=a.algo, actor_reg=a.actor_reg, actor_objective=a.actor_objective)
    layers = []
    for i in range(k):
        layers.append(HACLayer(
            index=i, state_box=spaces.state, goal_box=spaces.goal if i == k - 1 else spaces.subgoal,
            action_box=spaces.action if i == 0 else spaces.subgoal, H=a.H, loss=loss, n_critics=a.n_critics,
            hidden=a.hidden, depth=a.depth, lr_actor=a.lr_actor, lr_critic=a.lr_critic, target_tau=a.target_tau,
            policy_delay=a.policy_delay, buffer_size=a.buffer_size, batch_size=a.batch_size, device=cfg.device,
            generator=torch.Generator().manual_seed(seed + 100 + i),  # replay sampling draws CPU indices
            reach=spaces.subgoal_reach(a.H**i) if (i > 0 and a.relative_subgoals) else None,
            f_state_to_action=spaces.f_state_to_subgoal, fourier_freqs=tuple(a.fourier_freqs),
        ))
    return HACAgent(layers, spaces, a.H)


def make_policy(cfg: DictConfig, agent: HACAgent, seed: int) -> HierarchicalPolicy:
    x = cfg.agent.exploration
    return HierarchicalPolicy(agent, Exploration(x.random_prob, x.noise, x.lambda_test),
                              generator=torch.Generator(device=cfg.device).manual_seed(seed + 1))


def make_hindsight_goals(cfg: DictConfig) -> HindsightGoals:
    return HindsightGoals(cfg.agent.hindsight_goals.strategy, cfg.agent.hindsight_goals.n_goals)


def with_policy_state(env, policy: HierarchicalPolicy) -> TransformedEnv:
    """The env plus ``is_init`` and the policy's carried per-layer state (reset to zeros)."""
    return TransformedEnv(env, Compose(InitTracker(), TensorDictPrimer(policy.state_spec(env.batch_size))))


def default_qmap_goal(env) -> torch.Tensor:
    """A fixed Q-map goal: the centre of the free cell farthest (geodesic) from the first free cell."""
    from envs.grid_maze import free_cells

    centres = free_cells(env.walls.cpu()).float() + 0.5
    d = env.geodesic(centres[:1].expand_as(centres), centres)
    return centres[int(torch.argmax(torch.where(torch.isfinite(d), d, -1.0)))]


def make_training_viz(cfg: DictConfig, env, out_dir, run_id: str | None):
    """``viz=rerun``: the training run's recording (``<out_dir>/recording.rrd``); ``viz=none``: None."""
    v = cfg.viz
    if v.backend == "none":
        return None
    if v.backend != "rerun":
        raise ValueError(f"viz.backend must be 'rerun' or 'none', got {v.backend!r}")
    from analysis.qmap import QMapProbe
    from analysis.rerun_viz import RerunRecorder
    from analysis.training_viz import TrainingViz

    goal = torch.tensor(list(v.goal), dtype=torch.float32) if v.goal is not None else default_qmap_goal(env)
    probe = QMapProbe(env.walls, goal, env.geodesic, v.per_cell)
    rec = RerunRecorder(f"{out_dir}/recording.rrd", env.walls, int(cfg.layers), int(cfg.agent.H), v.per_cell, recording_id=run_id)
    return TrainingViz(rec, probe, int(cfg.agent.H), out_dir, v.every)
