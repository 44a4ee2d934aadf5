"""train.collector=async: the worker process acts with the trainer's weights, one batch late at most."""

import math

import torch
from hydra import compose, initialize_config_dir

from hac import keys
from hac.checkpoint import load_checkpoint
from hac.experiment import train_from_config
from hac.factory import make_agent, make_collector_factory, make_env, make_policy

QUIET = ["debug=ci", "layers=2", "train.num_envs=4", "train.steps_per_batch=10", "train.collector=async",
         "agent.exploration.random_prob=0", "agent.exploration.noise=0", "agent.exploration.lambda_test=0"]


def _cfg(conf_dir, extra=()):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("train", overrides=[*QUIET, *extra])


def test_async_worker_receives_new_weights(conf_dir):
    cfg = _cfg(conf_dir)
    env = make_env(cfg, 4, 0)
    agent = make_agent(cfg, env.spaces, 0)
    policy = make_policy(cfg, agent, 0)
    collector = make_collector_factory(cfg, env, policy, 40)(0)
    try:
        batches = iter(collector)
        first = next(batches)
        assert first.shape == (4, 10)
        # layer 0 outputs exactly tanh(b) whatever its input once its last layer is zeroed
        net = agent.layers[0].actor.net
        with torch.no_grad():
            net.weights[-1].zero_()
            net.biases[-1].fill_(math.atanh(0.5))
        assert not torch.allclose(first[keys.ACTION], torch.tensor(0.5))
        collector.update_policy_weights_()
        next(batches)  # collected while the weights arrived
        after = next(batches)
        torch.testing.assert_close(after[keys.ACTION], torch.full_like(after[keys.ACTION], 0.5))
    finally:
        collector.shutdown()


def test_async_training_runs_and_checkpoints(conf_dir, tmp_path):
    res = train_from_config(_cfg(conf_dir, ["train.total_steps=600", "train.learning_starts=100",
                                            "train.eval_every=300", "train.eval_episodes=4"]), tmp_path)
    assert res.env_steps >= 600
    assert res.last_checkpoint.exists()
    state = load_checkpoint(res.last_checkpoint)
    assert all(o["n_updates"] > 0 for o in state["optim"])  # updates ran on the worker's data
