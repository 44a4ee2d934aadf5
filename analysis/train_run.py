"""From a composed Hydra config to a training run (what ``train.py`` calls)."""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from analysis.sweep_tracking import tracker_kwargs
from analysis.tracking import MlflowTracker, NullTracker, resolve_checkpoint
from analysis.training_viz import make_training_viz
from hac.checkpoint import TRAINING_KEYS, load_checkpoint
from hac.config import validate
from hac.errors import ConfigError
from hac.evaluator import make_test_pairs
from hac.factory import (
    episode_limit,
    make_agent,
    make_collector_factory,
    make_env,
    make_evaluator,
    make_hindsight_goals,
    make_policy,
    updates_per_layer,
)
from hac.specs import with_policy_state
from hac.training import Schedule, TestRuns, Trainer, TrainResult


def train_from_config(cfg: DictConfig, out_dir: str | Path) -> TrainResult:
    return build_trainer(cfg, out_dir).run()


SHAPE_KEYS = ("env.name", "env.map", "env.resize_factor", "env.cell", "layers", "agent.H", "agent.hidden", "agent.depth",
              "agent.n_critics", "agent.fourier_freqs", "agent.relative_subgoals", "agent.relative_inputs")


def check_resumable(saved: dict, now: dict, ref) -> None:
    """A checkpoint resumes only a run of the same env, layers and network shapes."""
    def get(d, dotted):
        for part in dotted.split("."):
            d = d.get(part) if isinstance(d, dict) else None
        return d

    diff = [(k, get(saved, k), get(now, k)) for k in SHAPE_KEYS if get(saved, k) != get(now, k)]
    if diff:
        what = ", ".join(f"{k} differs" if isinstance(a, list) or isinstance(b, list) else f"{k}={a!r} there, {b!r} here"
                         for k, a, b in diff)
        raise ConfigError(f"train.resume={ref} is a checkpoint of another setup ({what}): give the same values "
                          f"(e.g. {' '.join(f'{k}={a}' for k, a, _ in diff[:3] if not isinstance(a, list))}) or start a new run")


def _short_episodes(steps_per_batch: int | None, limit: int) -> None:
    """Say so when ``train.steps_per_batch`` cuts the training episodes short: the collector resets every batch."""
    if steps_per_batch is not None and steps_per_batch < limit:
        print(f"note: train.steps_per_batch={steps_per_batch} is below the episode limit ({limit} actions): the collector "
              f"resets the envs every batch, so training episodes end after {steps_per_batch} actions (test episodes still "
              f"get {limit}); for fresher weights with whole episodes lower train.num_envs instead", file=sys.stderr, flush=True)


def _rounded_budget(total: int, frames_per_batch: int) -> None:
    """Say so when ``train.total_steps`` is not a whole number of collector batches (it is rounded up)."""
    if total % frames_per_batch:
        up = -(-total // frames_per_batch) * frames_per_batch
        print(f"note: train.total_steps={total} is rounded up to {up} env steps (whole batches of {frames_per_batch} = "
              "train.num_envs x steps per batch); give a multiple to train exactly that long", file=sys.stderr, flush=True)


def _lr_decay(d) -> tuple[int, int, float] | None:
    """``train.lr_decay`` (null or ``[start, end, factor]``, checked by ``validate``) as ``Schedule`` takes it."""
    return None if d is None else (int(d[0]), int(d[1]), float(d[2]))


def build_trainer(cfg: DictConfig, out_dir: str | Path) -> Trainer:
    """The trainer of ``cfg``, with ``train.resume``'s checkpoint loaded (nothing has run yet; its
    tracker run and evaluator process are open: ``run()`` closes them)."""
    validate(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    limit = episode_limit(cfg)
    t = cfg.train
    env = make_env(cfg, t.num_envs, cfg.seed)
    eval_env_base = make_env(cfg, t.eval_episodes, cfg.seed + 7, test=True)
    agent = make_agent(cfg, env.spaces, cfg.seed)
    policy = make_policy(cfg, agent, cfg.seed)
    starts, goals = make_test_pairs(eval_env_base.sample_pairs, t.eval_episodes, t.eval_seed)

    resume_state, resume_path = None, None
    if t.resume is not None:
        tmp_uri = cfg.logger.get("tracking_uri") if cfg.logger.backend == "mlflow" else None
        resume_path = resolve_checkpoint(str(t.resume), out_dir, tmp_uri)
        resume_state = load_checkpoint(resume_path, map_location=cfg.device, required=TRAINING_KEYS)
        check_resumable(resume_state["config"], OmegaConf.to_container(cfg, resolve=True), t.resume)

    resolved = OmegaConf.to_container(cfg, resolve=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    if cfg.logger.backend == "mlflow":
        kw = tracker_kwargs(cfg.logger.experiment or cfg.env.name, cfg.logger.run_name, resolved,
                            {"env": cfg.env.name, "layers": str(cfg.layers), "seed": str(cfg.seed)})
        tracker = MlflowTracker(tracking_uri=cfg.logger.tracking_uri,
                                resume_run_id=resume_state.get("run_id") if resume_state else None, **kw)
        tracker.log_artifact(out_dir / "config.yaml")
    else:
        tracker = NullTracker()
    frames_per_batch = t.num_envs * (t.steps_per_batch or limit)
    _short_episodes(t.steps_per_batch, limit)
    workers = int(t.get("collector_workers", 1)) if t.collector == "async" else 1
    _rounded_budget(int(t.total_steps), frames_per_batch // workers)  # each async worker yields its own batches
    evaluator = None
    try:  # a failure before training starts must not leave the run RUNNING
        generators = {"env": env.rng, "policy": policy.generator, "her": torch.Generator(device=cfg.device).manual_seed(cfg.seed + 2)}
        generators.update({f"buffer{la.index}": la.generator for la in agent.layers})
        generators.update({f"noise{la.index}": la.noise_generator for la in agent.layers})
        viz = make_training_viz(cfg, eval_env_base, out_dir, tracker.run_id)
        evaluator = make_evaluator(cfg, starts, goals, getattr(viz, "test_episodes", 0) if viz is not None else 0)
        schedule = Schedule(total_steps=t.total_steps, learning_starts=t.learning_starts, updates_per_batch=updates_per_layer(cfg),
                            eval_every=t.eval_every, checkpoint_every=t.checkpoint_every, stop_success=t.stop_success,
                            max_wall_time=t.max_wall_time, stacked_updates=t.stacked_updates, save_buffers=t.save_buffers,
                            update_threads=int(t.get("update_threads", 1)), lr_decay=_lr_decay(t.get("lr_decay")))
        tests = TestRuns(with_policy_state(eval_env_base, policy), starts, goals, limit, evaluator)
        trainer = Trainer(
            agent=agent, policy=policy, make_collector=make_collector_factory(cfg, env, policy, frames_per_batch),
            her=make_hindsight_goals(cfg), schedule=schedule, tests=tests, out_dir=out_dir, tracker=tracker,
            generators=generators, config=resolved, progress=t.progress, viz=viz,
        )
        if resume_state is not None:
            trainer.load_state(resume_state)
    except BaseException:
        if evaluator is not None:
            evaluator.close()
        tracker.close("FAILED")
        raise
    return trainer
