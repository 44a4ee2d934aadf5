"""``make_*`` factories: the only code below the entry points that reads the Hydra config.

They turn it into the typed specs of ``hac.specs`` (``env_spec``, ``agent_spec``, ``acting_spec``)
and build from those; worker processes get the specs.
"""

from __future__ import annotations

import dataclasses
import functools
import os

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf

from envs.registry import EnvSpec
from hac.agent import HACAgent
from hac.errors import ConfigError
from hac.loss import LossConfig
from hac.policy import Exploration, HierarchicalPolicy
from hac.specs import ActingSpec, AgentSpec, acting
from hac.transitions import HindsightGoals


def episode_limit(cfg: DictConfig) -> int:
    """The env's step limit: ``env.max_steps``, or H ** layers (what the hierarchy can take)."""
    return int(cfg.env.max_steps) if cfg.env.max_steps is not None else int(cfg.agent.H) ** int(cfg.layers)


def updates_per_layer(cfg: DictConfig) -> list[int]:
    """``train.updates_per_batch`` as one count per layer (an int applies to every layer), per batch
    the trainer receives: with N async or ray collector workers a batch holds 1/N of the frames, and gets
    1/N of the updates (rounded up), so the updates per env step stay the same."""
    u = cfg.train.updates_per_batch
    per_layer = [int(u)] * int(cfg.layers) if isinstance(u, int) else [int(x) for x in u]
    workers = int(cfg.train.get("collector_workers", 1)) if cfg.train.collector in ("async", "ray") else 1
    return [-(-x // workers) for x in per_layer]


def env_spec(cfg: DictConfig) -> EnvSpec:
    """The run's env: ``env.*``, the episode limit, ``device``."""
    return EnvSpec(str(cfg.env.name), OmegaConf.to_container(cfg.env, resolve=True), episode_limit(cfg), str(cfg.device))


def agent_spec(cfg: DictConfig) -> AgentSpec:
    """The run's agent: ``agent.*``, ``layers``, ``device``."""
    a = cfg.agent
    x = a.exploration
    return AgentSpec(
        layers=int(cfg.layers), H=int(a.H),
        loss=LossConfig(gamma=a.gamma, algo=a.algo, actor_reg=a.actor_reg, actor_objective=a.actor_objective,
                        critic=str(a.get("critic", "sigmoid")), target_entropy=a.get("target_entropy"),
                        critic_loss=str(a.get("critic_loss", "mse"))),
        n_critics=a.n_critics, hidden=a.hidden, depth=a.depth, lr_actor=a.lr_actor, lr_critic=a.lr_critic,
        lr_alpha=a.get("lr_alpha"), alpha_init=float(a.get("alpha_init", 0.1)),
        target_tau=a.target_tau, policy_delay=a.policy_delay, buffer_size=a.buffer_size, batch_size=a.batch_size,
        relative_subgoals=bool(a.relative_subgoals), relative_inputs=bool(a.get("relative_inputs", False)),
        fourier_freqs=tuple(a.fourier_freqs), exploration=Exploration(_per_layer(x.random_prob), _per_layer(x.noise), x.lambda_test,
                                                                     bool(x.get("in_reach", False))),
        device=str(cfg.device), update_dtype=str(a.get("update_dtype", "float32")))


def _per_layer(v):
    """A number, or a config list as a tuple (one value per layer)."""
    return tuple(float(x) for x in v) if isinstance(v, ListConfig | list | tuple) else float(v)


def acting_spec(cfg: DictConfig, device: str | None = None) -> ActingSpec:
    """What a worker process acts with (``hac.specs.acting``); ``device``: another than the run's
    (the collector workers act on the CPU whatever device the trainer updates on)."""
    spec = ActingSpec(env_spec(cfg), agent_spec(cfg), int(cfg.num_threads))
    if device is None or device == spec.agent.device:
        return spec
    return dataclasses.replace(spec, env=dataclasses.replace(spec.env, device=device),
                               agent=dataclasses.replace(spec.agent, device=device))


def make_env(cfg: DictConfig, num_envs: int, seed: int, test: bool = False):
    """The batched env; ``test``: the one test pairs are drawn from (``EnvSpec.build``: ``env.test_pairs``
    when set, else the pairs a switch leads to, else ``env.pairs``; it never switches)."""
    return build_checked(env_spec(cfg), num_envs, seed, test)


def build_checked(spec: EnvSpec, num_envs: int, seed: int, test: bool = False):
    """``spec.build(...)``, an env's refusal of a setting raised as the user's ``ConfigError``."""
    try:
        return spec.build(num_envs, seed, test=test)
    except ValueError as e:  # the env refused one of the settings given: the user's to change
        raise ConfigError(str(e)) from None


def make_agent(cfg: DictConfig, spaces, seed: int) -> HACAgent:
    return agent_spec(cfg).build(spaces, seed)


def make_policy(cfg: DictConfig, agent: HACAgent, seed: int) -> HierarchicalPolicy:
    return agent_spec(cfg).policy(agent, seed)


def agent_from_checkpoint(state: dict, device: str) -> tuple[HACAgent, EnvSpec]:
    """A trained checkpoint's agent (its weights and, where saved, its replay buffers; eval mode)
    on ``device``, and its run's env spec, both from the run's own saved config."""
    run_cfg = OmegaConf.create(state["config"])
    run_cfg.device = device
    spec = env_spec(run_cfg)
    agent = make_agent(run_cfg, build_checked(spec, 1, 0).spaces, int(run_cfg.seed))
    agent.load_state_dict(state["agent"])
    for layer, buf in zip(agent.layers, state.get("buffers", [])):
        layer.load_buffer_state(buf)
    return agent.eval(), spec


def make_hindsight_goals(cfg: DictConfig) -> HindsightGoals:
    return HindsightGoals(cfg.agent.hindsight_goals.strategy, cfg.agent.hindsight_goals.n_goals)


def make_collector_factory(cfg: DictConfig, env, policy: HierarchicalPolicy, frames_per_batch: int):
    """``start_step -> hac.training.Collection`` (the collector, how to push new weights to it, how
    to close it) for ``train.collector`` (the builders: ``hac.collectors``).

    ``sync``: TorchRL's ``Collector`` over ``env`` in this process, with ``policy`` itself (runs are
    bit-reproducible and resume bit-identically). ``async``: a ``MultiAsyncCollector`` whose worker
    process builds its own env and acting copy of the hierarchy from an ``ActingSpec``, steps them
    while this process runs the updates, and receives the new weights through shared memory after
    each batch. ``ray``: TorchRL's ``RayCollector``, the same workers as Ray actors, on this machine
    or a cluster (``train.ray``). HAC is off-policy: the data is at most a batch or so stale.
    ``train.collector_workers`` = N > 1 (async, ray) splits the envs over N workers (each yields its
    own batches of ``num_envs / N`` envs, so a batch is ``frames_per_batch / N`` frames), for when
    the physics, not this process's updates, is what limits a run (on 2 cores the ant's updates are).
    The workers' env and exploration streams are seeded from ``seed`` and the start step (a resumed
    run draws new ones), so async and ray runs depend on timing and are not bit-reproducible.
    The workers act on the CPU (``device`` is the trainer's: updates, critics, planners).
    """
    from hac import collectors

    kind, workers = cfg.train.collector, int(cfg.train.get("collector_workers", 1))
    if kind == "sync":
        def make_sync(start_step: int):
            if hasattr(env, "env_steps"):  # a pairs switch counts the run's env steps, a resumed run's too
                env.env_steps = int(start_step)
            return collectors.sync_collection(env, policy, frames_per_batch)
        return make_sync
    if kind not in ("async", "ray"):
        raise ValueError(f"train.collector must be 'sync', 'async' or 'ray', got {kind!r}")
    spec, seed = acting_spec(cfg, device="cpu"), int(cfg.seed)  # the closure holds these, not the config
    per_worker, frames = env.batch_size.numel() // workers, frames_per_batch // workers
    ray_args = ray_options(cfg) if kind == "ray" else None

    def make(start_step: int):
        seeds = [seed + 1_000 + int(start_step) + 100_003 * w for w in range(workers)]
        spec_now = dataclasses.replace(spec, env=spec.env.for_worker(start_step, workers))
        if ray_args is None:
            return collectors.async_collection(spec_now, policy, seeds, per_worker, frames)
        return collectors.ray_collection(spec_now, policy, seeds, per_worker, frames, **ray_args)
    return make


def ray_options(cfg: DictConfig) -> dict:
    """``train.ray``: ``ray.init``'s arguments (``address`` null: a local instance, or the cluster
    ``RAY_ADDRESS`` names) and each collector actor's resources."""
    r = cfg.train.ray
    init = {"address": r.address, "include_dashboard": False, "log_to_driver": bool(r.log_to_driver)}
    if r.address is None and r.num_cpus is not None and not os.environ.get("RAY_ADDRESS"):
        init["num_cpus"] = int(r.num_cpus)  # a local instance's CPUs (null: all this machine's)
    if r.get("runtime_env") is not None:  # e.g. {working_dir: ., pip: [...]}: what a cluster's nodes need
        init["runtime_env"] = OmegaConf.to_container(r.runtime_env, resolve=True)
    resources = {"num_cpus": float(r.cpus_per_worker), "num_gpus": 0, "memory": int(float(r.memory_per_worker_gb) * 2**30)}
    return {"init": init, "worker_resources": resources}


def make_evaluator(cfg: DictConfig, starts: torch.Tensor, goals: torch.Tensor, record: int = 0):
    """``train.evaluator``: ``inline`` -> None (test runs in the trainer, between batches); ``async``
    -> an ``AsyncEvaluator`` whose process builds its own test envs and hierarchy from an ``ActingSpec``
    (on the CPU, like the collector workers, whatever ``device`` the trainer uses)."""
    kind = cfg.train.evaluator
    if kind == "inline":
        return None
    if kind != "async":
        raise ValueError(f"train.evaluator must be 'inline' or 'async', got {kind!r}")
    from hac.evaluator import AsyncEvaluator

    build = functools.partial(evaluator_setup, acting_spec(cfg, device="cpu"), int(starts.shape[0]), int(cfg.seed) + 7)
    return AsyncEvaluator(build, starts.cpu(), goals.cpu(), episode_limit(cfg), record, num_threads=int(cfg.num_threads))


def evaluator_setup(spec: ActingSpec, num_envs: int, seed: int):
    """The evaluator process's test policy and env (one env per test pair)."""
    env, policy = acting(spec, num_envs, seed, test=True)
    return policy, env
