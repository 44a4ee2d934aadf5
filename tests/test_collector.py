"""train.collector=async: the worker process acts with the trainer's weights, one batch late at most."""

import math

import pytest
import torch
from hydra import compose, initialize_config_dir

from analysis.train_run import build_trainer, train_from_config
from envs import keys
from hac.checkpoint import load_checkpoint
from hac.factory import make_agent, make_collector_factory, make_env, make_policy

QUIET = ["debug=ci", "layers=2", "train.num_envs=4", "train.steps_per_batch=10", "train.collector=async",
         "agent.exploration.random_prob=0", "agent.exploration.noise=0", "agent.exploration.lambda_test=0"]


def _cfg(conf_dir, extra=()):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("train", overrides=[*QUIET, *extra])


def _agent_and_async_collector(cfg):
    """An agent and an async collector (a ``Collection``) of 4 envs x 10 steps a batch acting with its weights."""
    env = make_env(cfg, 4, 0)
    agent = make_agent(cfg, env.spaces, 0)
    return agent, make_collector_factory(cfg, env, make_policy(cfg, agent, 0), 40)(0)


def test_async_worker_receives_new_weights(conf_dir):
    cfg = _cfg(conf_dir)
    agent, collection = _agent_and_async_collector(cfg)
    collector = collection.collector
    assert collection.remote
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
        collection.close()


def test_two_collector_workers_split_the_envs_and_both_get_new_weights(conf_dir):
    cfg = _cfg(conf_dir, ["train.collector_workers=2"])
    agent, collection = _agent_and_async_collector(cfg)
    collector = collection.collector
    assert collection.remote
    try:
        batches = iter(collector)
        a, b = next(batches), next(batches)
        assert a.shape == b.shape == (2, 10)  # each worker: half the envs, half the frames
        assert not torch.equal(a[keys.OBS][:, 0], b[keys.OBS][:, 0])  # two workers, seeded apart
        net = agent.layers[0].actor.net
        with torch.no_grad():
            net.weights[-1].zero_()
            net.biases[-1].fill_(math.atanh(0.5))
        collector.update_policy_weights_()
        # stale batches first (collected while the weights arrived: about two a worker, more on a loaded machine),
        # then four in a row from both workers with the new weights
        streak = 0
        for _ in range(24):
            after = next(batches)
            new = torch.allclose(after[keys.ACTION], torch.full_like(after[keys.ACTION], 0.5), atol=1e-5)
            streak = streak + 1 if new else 0
            if streak == 4:
                break
        assert streak == 4, "the workers kept acting with the old weights"
    finally:
        collection.close()


def test_two_collector_workers_keep_the_updates_per_env_step(conf_dir, tmp_path):
    # 4 envs x 10 steps a batch, split over 2 workers: 20 frames a batch, ceil(5 / 2) = 3 updates each
    res = train_from_config(_cfg(conf_dir, ["train.collector_workers=2", "train.total_steps=400",
                                            "train.learning_starts=100", "train.eval_every=400",
                                            "train.eval_episodes=2"]), tmp_path)
    assert res.env_steps == 400
    batches_updated = 400 // 20 - 100 // 20 + 1
    state = load_checkpoint(res.last_checkpoint)
    assert [o["n_updates"] for o in state["optim"]] == [3 * batches_updated] * 2


def test_async_training_runs_and_checkpoints(conf_dir, tmp_path):
    res = train_from_config(_cfg(conf_dir, ["train.total_steps=600", "train.learning_starts=100",
                                            "train.eval_every=300", "train.eval_episodes=4"]), tmp_path)
    assert res.env_steps >= 600
    assert res.last_checkpoint.exists()
    state = load_checkpoint(res.last_checkpoint)
    assert all(o["n_updates"] > 0 for o in state["optim"])  # updates ran on the worker's data


def test_async_evaluator_gives_the_inline_result_for_the_weights_submitted(conf_dir):
    from hac.evaluator import make_test_pairs, run_test_episodes
    from hac.factory import episode_limit, make_evaluator
    from hac.specs import with_policy_state

    cfg = _cfg(conf_dir, ["train.evaluator=async", "train.eval_episodes=6"])
    env = make_env(cfg, 6, 7)
    starts, goals = make_test_pairs(env.sample_pairs, 6, 3)
    agent = make_agent(cfg, env.spaces, 0)
    policy = make_policy(cfg, agent, 0)
    evaluator = make_evaluator(cfg, starts, goals, record=2)
    try:
        expected = {}
        for tag in ("a", "b"):
            with torch.no_grad():  # two different hierarchies
                for p in agent.parameters():
                    p.add_(torch.randn(p.shape, generator=torch.Generator().manual_seed(len(expected))))
            evaluator.submit(tag, agent.state_dict())
            expected[tag] = run_test_episodes(policy, with_policy_state(env, policy), starts, goals, episode_limit(cfg), 2)
            with torch.no_grad():  # a later change to the trainer's weights must not reach the submitted run
                agent.layers[0].actor.net.biases[-1].fill_(3.0)
        got = evaluator.results(wait=True)
        assert [tag for tag, _ in got] == ["a", "b"] and evaluator.pending == 0
        for tag, res in got:
            assert torch.equal(res.steps, expected[tag].steps) and torch.equal(res.success, expected[tag].success)
            assert res.failed is None and expected[tag].failed is None  # (the point maze has no failures)
            torch.testing.assert_close(res.trajectory, expected[tag].trajectory)
        assert not torch.equal(got[0][1].trajectory, got[1][1].trajectory)
    finally:
        evaluator.close()


def test_training_with_the_async_evaluator_records_every_test_run(conf_dir, tmp_path):
    res = train_from_config(_cfg(conf_dir, ["train.evaluator=async", "train.total_steps=600", "train.learning_starts=100",
                                            "train.eval_every=200", "train.eval_episodes=4"]), tmp_path)
    assert [p.env_steps for p in res.curve] == [0, 200, 400, 600]  # all back before the run ended, in order
    walls = [p.wall_time for p in res.curve]
    assert walls == sorted(walls) and walls[-1] <= res.wall_time
    best = load_checkpoint(tmp_path / "checkpoints" / "best.pt")
    assert best["counters"]["best_success"] == max(p.success for p in res.curve)


def test_best_pt_holds_the_weights_its_test_ran_with_not_those_of_when_the_result_came_back(conf_dir, tmp_path):
    """The async evaluator's results arrive a batch or more after their weights were sent, the trainer updating
    all the while: ``best.pt`` must hold the weights the best test ran with (those submitted at its step)."""
    cfg = _cfg(conf_dir, ["train.evaluator=async", "train.total_steps=800", "train.learning_starts=40", "train.eval_every=200",
                          "train.eval_episodes=4"])
    trainer = build_trainer(cfg, tmp_path)
    sent, at_result = {}, {}
    submit, record = trainer.evaluator.submit, trainer._record

    def spy_submit(step, weights):
        sent[step] = {k: v.clone() for k, v in weights.items()}
        return submit(step, weights)

    def spy_record(step, res, weights):
        at_result[step] = {k: v.detach().clone() for k, v in trainer.agent.state_dict().items()}
        return record(step, res, weights)

    trainer.evaluator.submit, trainer._record = spy_submit, spy_record
    res = trainer.run()
    best_step, best = None, -1.0
    for p in res.curve:  # best.pt is rewritten at each new best
        if p.success > best:
            best_step, best = p.env_steps, p.success
    saved = load_checkpoint(tmp_path / "checkpoints" / "best.pt")["agent"]
    assert saved.keys() == sent[best_step].keys()
    assert all(torch.equal(saved[k], sent[best_step][k]) for k in saved)
    # (the run did update between a submit and its result, so the test tells the two apart)
    lagged = [s for s in sent if any(not torch.equal(sent[s][k], at_result[s][k]) for k in sent[s])]
    assert lagged, "every result came back before the weights changed: the test checks nothing"


def _broken_build():
    raise ValueError("no test env here")


def test_async_evaluator_reports_a_failure_in_its_process():
    from hac.evaluator import AsyncEvaluator

    ev = AsyncEvaluator(_broken_build, torch.zeros(2, 2), torch.ones(2, 2), max_steps=5)
    try:
        ev.submit(0, {})
        with pytest.raises(RuntimeError, match="evaluator process failed") as e:
            ev.results(wait=True)
        assert "no test env here" in str(e.value.__cause__)
    finally:
        ev.close()
