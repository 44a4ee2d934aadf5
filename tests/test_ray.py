"""train.collector=ray: TorchRL's RayCollector on a local Ray instance, two actors acting with the
trainer's weights; a tiny training joined to that instance by its address finishes and checkpoints."""

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from envs import keys
from hac.checkpoint import load_checkpoint
from hac.factory import make_agent, make_collector_factory, make_env, make_policy

ROOT = Path(__file__).resolve().parents[1]
QUIET = ["debug=ci", "layers=2", "train.num_envs=4", "train.steps_per_batch=10", "train.collector=ray",
         "train.collector_workers=2", "train.ray.memory_per_worker_gb=0.25", "agent.exploration.random_prob=0", "agent.exploration.noise=0",
         "agent.exploration.lambda_test=0"]


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the module (its start costs ~5 s); the collectors join it."""
    ray = pytest.importorskip("ray", reason="train.collector=ray needs the ray package (pip install ray)")
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    except Exception as e:  # noqa: BLE001 - whatever stops Ray from starting on this machine
        pytest.skip(f"a local Ray instance cannot start here: {e}")
    yield ray
    ray.shutdown()


def _cfg(conf_dir, extra=()):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("train", overrides=[*QUIET, *extra])


def _frames_per_worker(collector) -> list[int]:
    stats = collector.stats(workers="per_worker")
    return [stats[f"worker_{w}/frames"] for w in range(stats["workers"])]


def _constant_action(agent, value: float) -> None:
    """Layer 0 outputs exactly tanh(b) = value whatever its input once its last layer is zeroed."""
    net = agent.layers[0].actor.net
    with torch.no_grad():
        net.weights[-1].zero_()
        net.biases[-1].fill_(math.atanh(value))


def test_two_ray_workers_split_the_envs_own_their_seeds_and_act_with_pushed_weights(conf_dir, local_ray):
    cfg = _cfg(conf_dir)
    env = make_env(cfg, 4, 0)
    agent = make_agent(cfg, env.spaces, 0)
    _constant_action(agent, 0.5)  # before the actors exist: they must start from these weights, not fresh ones
    collection = make_collector_factory(cfg, env, make_policy(cfg, agent, 0), 40)(0)
    assert collection.remote
    collector = collection.collector
    try:
        batches = iter(collector)
        first = [next(batches) for _ in range(4)]
        assert all(b.shape == (2, 10) for b in first)  # each actor: half the envs, half the frames
        generators = collector.get_distant_attr("_orig_policy.generator")  # TorchRL needs one kwargs dict per actor
        assert len({g.initial_seed() for g in generators}) == 2  # for each to build its policy from its own seed
        starts = {tuple(b[keys.OBS][:, 0].flatten().tolist()) for b in first}
        assert len(starts) == 4  # two actors seeded apart, each batch from fresh resets
        for b in first:
            torch.testing.assert_close(b[keys.ACTION], torch.full_like(b[keys.ACTION], 0.5))
        _constant_action(agent, -0.25)
        collection.push_weights()
        for _ in range(4):  # at most one batch per actor in flight when the weights were put
            next(batches)
        before = _frames_per_worker(collector)
        for _ in range(8):
            after = next(batches)
            torch.testing.assert_close(after[keys.ACTION], torch.full_like(after[keys.ACTION], -0.25))
        grown = [b - a for a, b in zip(before, _frames_per_worker(collector))]
        assert all(g >= 2 * 20 for g in grown), grown  # both actors made batches in the window checked
    finally:
        collection.close()


def test_a_ray_training_joins_an_existing_cluster_keeps_the_updates_per_env_step_and_checkpoints(local_ray, tmp_path):
    """train.py in its own process, joined to this module's Ray instance by train.ray.address (as to a
    cluster's head); 4 envs x 10 steps a batch over 2 actors: 20 frames a batch, ceil(5 / 2) = 3 updates each."""
    from ray._private.state import jobs

    address = local_ray.get_runtime_context().gcs_address
    drivers = len(jobs())
    cmd = [sys.executable, "train.py", *QUIET, f"train.ray.address={address}", "train.total_steps=400",
           "train.learning_starts=100", "train.eval_every=400", "train.eval_episodes=2", "logger=none",
           f"hydra.run.dir={tmp_path}"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    state = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert state["counters"]["env_steps"] == 400
    batches_updated = 400 // 20 - 100 // 20 + 1
    assert [o["n_updates"] for o in state["optim"]] == [3 * batches_updated] * 2
    assert state["config"]["train"]["collector"] == "ray"
    assert len(jobs()) == drivers + 1  # its driver was a job of this cluster (not of a Ray instance of its own)
