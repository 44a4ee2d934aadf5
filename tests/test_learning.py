"""Learning really happens: short runs in CI, the full targets under ``-m slow``."""

import pytest
import torch
from hydra import compose, initialize_config_dir

from analysis.qmap_probe import QMapProbe, default_qmap_goal
from analysis.train_run import train_from_config
from hac.checkpoint import load_checkpoint
from hac.evaluator import make_test_pairs, run_test_episodes
from hac.factory import make_agent, make_env, make_policy
from hac.specs import with_policy_state


def _cfg(conf_dir, overrides):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("train", overrides=["logger=none", "train.progress=false", *overrides])


def _untrained_success(cfg):
    torch.manual_seed(cfg.seed)
    env = make_env(cfg, cfg.train.eval_episodes, cfg.seed + 7)
    agent = make_agent(cfg, env.spaces, cfg.seed)
    policy = make_policy(cfg, agent, cfg.seed)
    starts, goals = make_test_pairs(env.sample_pairs, cfg.train.eval_episodes, cfg.train.eval_seed)
    limit = cfg.agent.H ** cfg.layers
    return run_test_episodes(policy, with_policy_state(env, policy), starts, goals, limit).success_rate


def _qmap_corr(cfg, checkpoint=None) -> list[float]:
    """Rank correlation of each layer's -Q with the geodesic distance, for a fixed goal."""
    torch.manual_seed(cfg.seed)
    env = make_env(cfg, 1, 0)
    agent = make_agent(cfg, env.spaces, cfg.seed)
    if checkpoint is not None:
        agent.load_state_dict(load_checkpoint(checkpoint)["agent"])
    return QMapProbe(env.walls, default_qmap_goal(env), env.geodesic, per_cell=2)(agent)[1]


@pytest.mark.parametrize("agent", [[], ["agent=sac"], ["agent.critic=distributional", "agent.actor_objective=q"]],
                         ids=["ddpg", "sac", "distributional"])
def test_short_training_beats_the_untrained_agent(conf_dir, tmp_path, agent):
    cfg = _cfg(conf_dir, ["env=two_rooms", "layers=2", "agent.H=4", "seed=0", "train.total_steps=8000",
                          "train.num_envs=8", "train.learning_starts=1000", "train.updates_per_batch=60",
                          "train.eval_every=2000", "agent.batch_size=128",
                          "train.collector=sync", "train.evaluator=inline", *agent])  # bit-reproducible
    before = _untrained_success(cfg)
    corr_before = _qmap_corr(cfg)
    res = train_from_config(cfg, tmp_path)
    assert res.best_success >= before + 0.3, (before, res.curve)
    assert res.best_success >= 0.6, res.curve
    corr_after = _qmap_corr(cfg, res.last_checkpoint)  # the Q-maps learned the maze (layer 0 at least)
    # (an untrained critic can correlate by chance: 0.83 for the distributional one at seed 0; then it must end near 1)
    gained = corr_after[0] >= corr_before[0] + 0.2 or corr_after[0] >= 0.95
    assert gained and corr_after[0] >= 0.6, (corr_before, corr_after)


CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here: the CPU tests run the same code")


@CUDA
@pytest.mark.parametrize("collector", ["sync", "async"])
def test_short_training_learns_on_cuda(conf_dir, tmp_path, collector):
    """device=cuda: updates, critics and buffers on the GPU (the sync collector's env too; the async
    worker acts on the CPU and its batches are copied over once each)."""
    cfg = _cfg(conf_dir, ["env=two_rooms", "layers=2", "agent.H=4", "seed=0", "train.total_steps=8000", "device=cuda",
                          "train.num_envs=8", "train.learning_starts=1000", "train.updates_per_batch=60",
                          "train.eval_every=2000", "agent.batch_size=128", f"train.collector={collector}",
                          "train.evaluator=inline"])
    res = train_from_config(cfg, tmp_path)
    assert res.best_success >= 0.6, res.curve
    assert res.env_steps >= 8000


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_four_rooms_three_layers_learns(conf_dir, tmp_path, seed):
    """The issue's target: resize-1 FourRooms, 3 layers, >= 90% test success (the bench measures its time)."""
    cfg = _cfg(conf_dir, [f"seed={seed}", "train.total_steps=400000", "train.stop_success=0.9"])
    corr_before = _qmap_corr(cfg)
    res = train_from_config(cfg, tmp_path)
    assert res.best_success >= 0.9, res.curve
    corr_after = _qmap_corr(cfg, res.last_checkpoint)  # the paper's Q-map check: layers 0 and 1 learned the maze
    before, after = sum(corr_before[:2]) / 2, sum(corr_after[:2]) / 2  # (layer 2 is flat: one action reaches all)
    assert after >= 0.75 and after >= before + 0.3, (corr_before, corr_after)
