"""``make_*`` factories: the only code below the entry points that reads the Hydra config."""

from __future__ import annotations

import functools

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import Compose, InitTracker, TensorDictPrimer, TransformedEnv

from envs.registry import build_env
from hac.agent import HACAgent
from hac.errors import ConfigError
from hac.layer import HACLayer
from hac.loss import LossConfig
from hac.policy import Exploration, HierarchicalPolicy
from hac.training import Collection
from hac.transitions import HindsightGoals


def episode_limit(cfg: DictConfig) -> int:
    """The env's step limit: ``env.max_steps``, or H ** layers (what the hierarchy can take)."""
    return int(cfg.env.max_steps) if cfg.env.max_steps is not None else int(cfg.agent.H) ** int(cfg.layers)


def updates_per_layer(cfg: DictConfig) -> list[int]:
    """``train.updates_per_batch`` as one count per layer (an int applies to every layer), per batch
    the trainer receives: with N async collector workers a batch holds 1/N of the frames, and gets
    1/N of the updates (rounded up), so the updates per env step stay the same."""
    u = cfg.train.updates_per_batch
    per_layer = [int(u)] * int(cfg.layers) if isinstance(u, int) else [int(x) for x in u]
    workers = int(cfg.train.get("collector_workers", 1)) if cfg.train.collector == "async" else 1
    return [-(-x // workers) for x in per_layer]


def make_env(cfg: DictConfig, num_envs: int, seed: int, test: bool = False):
    """The batched env; ``test``: the one test pairs are drawn from, with ``env.test_pairs`` when set."""
    settings = OmegaConf.to_container(cfg.env, resolve=True)
    if test and settings.get("test_pairs") is not None:
        settings["pairs"] = settings["test_pairs"]
    try:
        return build_env(cfg.env.name, settings, num_envs, episode_limit(cfg), seed, cfg.device)
    except ValueError as e:  # the env refused one of the settings given: the user's to change
        raise ConfigError(str(e)) from None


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
            noise_generator=torch.Generator(device=cfg.device).manual_seed(seed + 200 + i),
            reach=spaces.subgoal_reach(a.H**i) if (i > 0 and a.relative_subgoals) else None,
            f_state_to_action=spaces.f_state_to_subgoal, fourier_freqs=tuple(a.fourier_freqs),
            relative=_relative_inputs(spaces, i, k, int(a.H)) if a.get("relative_inputs", False) else None,
        ))
    return HACAgent(layers, spaces, a.H)


def _relative_inputs(spaces, i: int, k: int, H: int) -> tuple:
    """Layer i's relative goal input: goal position (in G) minus the state's, per the distance its
    H ** (i + 1) primitive steps can cover (at most the goal box's half range)."""
    top = i == k - 1
    f_goal_pos = (lambda g: g) if top else spaces.f_subgoal_to_goal
    scale = torch.minimum(spaces.subgoal_reach(H ** (i + 1))[:2], spaces.goal.half_range)
    return spaces.f_state_to_goal, f_goal_pos, scale


def make_policy(cfg: DictConfig, agent: HACAgent, seed: int) -> HierarchicalPolicy:
    x = cfg.agent.exploration
    return HierarchicalPolicy(agent, Exploration(x.random_prob, x.noise, x.lambda_test),
                              generator=torch.Generator(device=cfg.device).manual_seed(seed + 1))


def make_hindsight_goals(cfg: DictConfig) -> HindsightGoals:
    return HindsightGoals(cfg.agent.hindsight_goals.strategy, cfg.agent.hindsight_goals.n_goals)


def with_policy_state(env, policy: HierarchicalPolicy) -> TransformedEnv:
    """The env plus ``is_init`` and the policy's carried per-layer state (reset to zeros)."""
    return TransformedEnv(env, Compose(InitTracker(), TensorDictPrimer(policy.state_spec(env.batch_size))))


def make_collector_factory(cfg: DictConfig, env, policy: HierarchicalPolicy, frames_per_batch: int):
    """``start_step -> hac.training.Collection`` (the collector, whether it is remote, how to close it)
    for ``train.collector``.

    ``sync``: TorchRL's ``Collector`` over ``env`` in this process, with ``policy`` itself (runs are
    bit-reproducible and resume bit-identically). ``async``: a ``MultiAsyncCollector`` whose one
    worker process builds its own env and acting copy of the hierarchy from the config, steps them
    while this process runs the updates, and receives the new weights through shared memory after
    each batch (``update_policy_weights_``). HAC is off-policy: the data is at most one batch stale.
    ``train.collector_workers`` = N > 1 splits the envs over N such workers (each yields its own
    batches of ``num_envs / N`` envs, so a batch is ``frames_per_batch / N`` frames), for when the
    physics, not this process's updates, is what limits a run (on 2 cores the ant's updates are).
    The worker's env and exploration streams are seeded from ``seed`` and the start step (a resumed
    run draws new ones), so async runs depend on timing and are not bit-reproducible.
    """
    kind, workers = cfg.train.collector, int(cfg.train.get("collector_workers", 1))
    if kind == "sync":
        def make_sync(start_step: int):
            from torchrl.collectors import Collector

            collector = Collector(with_policy_state(env, policy), policy, frames_per_batch=frames_per_batch, total_frames=-1,
                                  reset_at_each_iter=True, auto_register_policy_transforms=False)
            return Collection(collector, remote=False, close=collector.shutdown)
        return make_sync
    if kind != "async":
        raise ValueError(f"train.collector must be 'sync' or 'async', got {kind!r}")
    plain = OmegaConf.to_container(cfg, resolve=True)

    def make_async(start_step: int):
        from torchrl.collectors import MultiAsyncCollector
        from torchrl.weight_update import SharedMemWeightSyncScheme

        seeds = [int(cfg.seed) + 1_000 + int(start_step) + 100_003 * w for w in range(workers)]
        scheme = SharedMemWeightSyncScheme(atomic=True)
        try:
            collector = MultiAsyncCollector(
                [functools.partial(_worker_env, plain, env.batch_size.numel() // workers, s) for s in seeds], policy=policy,
                policy_factory=[functools.partial(_worker_policy, plain, s) for s in seeds],
                weight_sync_schemes={"policy": scheme}, frames_per_batch=frames_per_batch // workers, total_frames=-1,
                reset_at_each_iter=True, num_threads=int(cfg.num_threads))
        except BaseException:  # e.g. Ctrl-C while the worker starts
            scheme.shutdown()
            raise

        def close() -> None:  # the scheme after the collector: left to garbage collection at exit, its
            try:                # shutdown starts a queue thread that never starts and the process hangs
                collector.shutdown()
            finally:
                scheme.shutdown()

        return Collection(collector, remote=True, close=close)
    return make_async


def _acting(plain: dict, num_envs: int, seed: int, test: bool = False) -> tuple[TransformedEnv, HierarchicalPolicy]:
    """What a worker process acts with, rebuilt there from the config: a batched env carrying the
    policy state, and the hierarchy's policy (its weights come from the trainer's)."""
    cfg = OmegaConf.create(plain)
    torch.set_num_threads(int(cfg.num_threads))
    env = make_env(cfg, num_envs, seed, test=test)
    policy = make_policy(cfg, make_agent(cfg, env.spaces, seed), seed)
    return with_policy_state(env, policy), policy


def _worker_policy(plain: dict, seed: int) -> HierarchicalPolicy:
    """The async collector worker's acting hierarchy."""
    return _acting(plain, 1, seed)[1]


def _worker_env(plain: dict, num_envs: int, seed: int) -> TransformedEnv:
    """The async collector worker's batched env, carrying the policy state."""
    return _acting(plain, num_envs, seed)[0]


def make_evaluator(cfg: DictConfig, starts: torch.Tensor, goals: torch.Tensor, record: int = 0):
    """``train.evaluator``: ``inline`` -> None (test runs in the trainer, between batches); ``async``
    -> an ``AsyncEvaluator`` whose process builds its own test envs and hierarchy from the config."""
    kind = cfg.train.evaluator
    if kind == "inline":
        return None
    if kind != "async":
        raise ValueError(f"train.evaluator must be 'inline' or 'async', got {kind!r}")
    from hac.evaluator import AsyncEvaluator

    plain = OmegaConf.to_container(cfg, resolve=True)
    build = functools.partial(_evaluator_setup, plain, int(starts.shape[0]), int(cfg.seed) + 7)
    return AsyncEvaluator(build, starts.cpu(), goals.cpu(), episode_limit(cfg), record, num_threads=int(cfg.num_threads))


def _evaluator_setup(plain: dict, num_envs: int, seed: int):
    """The evaluator process's test policy and env (one env per test pair)."""
    env, policy = _acting(plain, num_envs, seed, test=True)
    return policy, env
