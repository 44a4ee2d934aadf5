"""Resume guarantees (README, "Checkpoints and resume"):

- sync collector + inline evaluator + ``train.save_buffers=true``: a run stopped and resumed ends
  bit-identical to the run that was never stopped (weights, optimiser state, RNG, buffers, curve);
- every path (the async defaults too): what a checkpoint holds is restored exactly at resume.
"""

import threading

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDictBase

from analysis.train_run import build_trainer, train_from_config
from hac.checkpoint import load_checkpoint, save_checkpoint
from hac.errors import ConfigError

POINT = ["debug=ci", "layers=2", "train.num_envs=4", "train.learning_starts=200", "train.eval_every=500",
         "train.checkpoint_every=500", "train.eval_episodes=4", "agent.batch_size=32"]
ANT = ["env=ant", "layers=3", "debug=ci", "train.num_envs=4", "env.max_steps=50", "train.steps_per_batch=50",
       "train.learning_starts=100", "train.eval_every=200", "train.eval_episodes=2", "train.checkpoint_every=200",
       "agent.batch_size=32"]
CASES = {"four_rooms": (POINT, 1000, 1300), "four_rooms_td3": ([*POINT, "agent=td3"], 1000, 1300), "ant": (ANT, 200, 400),
         "four_rooms_lr_decay": ([*POINT, "train.lr_decay=[200,1200,0.25]"], 1000, 1300)}  # resumes mid-decay


def _cfg(conf_dir, base, extra=()):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("train", overrides=[*base, *extra])


def assert_same(a, b, where="state"):
    """Exact equality of nested checkpoint contents (tensors bit for bit)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape, where
        assert torch.equal(a, b), where
    elif isinstance(a, TensorDictBase):
        assert set(a.keys(True, True)) == set(b.keys(True, True)), where
        for k in a.keys(True, True):
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, dict):
        assert set(a) == set(b), f"{where}: keys {set(a) ^ set(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def filled_rows(buffers: list[dict]) -> list[int]:
    """How many rows each saved replay buffer holds (a checkpoint keeps only the filled ones)."""
    out = []
    for buf in buffers:
        st = buf["_storage"]
        assert {v.shape[0] for v in st["_storage"].values()} == {st["_len"]}
        out.append(st["_len"])
    return out


@pytest.mark.parametrize("env", CASES)
def test_a_resumed_run_ends_identical_to_the_uninterrupted_run(conf_dir, tmp_path, env):
    base, stop, end = CASES[env]
    base = [*base, "train.save_buffers=true"]
    full = train_from_config(_cfg(conf_dir, base, [f"train.total_steps={end}"]), tmp_path / "full")
    part = train_from_config(_cfg(conf_dir, base, [f"train.total_steps={stop}"]), tmp_path / "part")
    assert stop <= part.env_steps < full.env_steps  # really stopped part-way
    res = train_from_config(_cfg(conf_dir, base, [f"train.total_steps={end}", f"train.resume={part.last_checkpoint}"]),
                            tmp_path / "resumed")
    a, b = load_checkpoint(full.last_checkpoint), load_checkpoint(res.last_checkpoint)
    assert min(filled_rows(a["buffers"])) > 0 and filled_rows(a["buffers"]) == filled_rows(b["buffers"])
    for key in ("agent", "optim", "rng", "buffers"):
        assert_same(a[key], b[key], key)
    assert a["counters"]["env_steps"] == b["counters"]["env_steps"]
    assert a["counters"]["best_success"] == b["counters"]["best_success"]
    assert [(p[0], p[2]) for p in a["curve"]] == [(p[0], p[2]) for p in b["curve"]]  # steps, success (not wall time)
    assert len(a["curve"]) >= 3


def test_async_resume_restores_everything_saved(conf_dir, tmp_path):
    """The async defaults promise no determinism, but a resume must start from exactly what was saved."""
    base = [*POINT, "train.collector=async", "train.evaluator=async", "train.save_buffers=true"]
    first = train_from_config(_cfg(conf_dir, base, ["train.total_steps=1000"]), tmp_path / "a")
    saved = load_checkpoint(first.last_checkpoint)
    trainer = build_trainer(_cfg(conf_dir, base, [f"train.resume={first.last_checkpoint}"]), tmp_path / "b")
    try:
        now = trainer.state()
    finally:
        trainer.evaluator.close()
    assert min(filled_rows(saved["buffers"])) > 0 and filled_rows(saved["buffers"]) == filled_rows(now["buffers"])
    for key in ("agent", "optim", "counters", "curve", "rng", "buffers"):
        assert_same(saved[key], now[key], key)
    assert trainer.agent.layers[0].buffer._rng is trainer.agent.layers[0].generator  # sampling uses the restored stream


@pytest.mark.parametrize("evaluator", ["async", "inline"])
def test_a_test_run_pending_at_the_checkpoint_is_run_again_at_resume(conf_dir, tmp_path, monkeypatch, evaluator):
    """A stop between a test run's start and its result (the async evaluator's result comes a batch or two
    later) must not lose that curve point: the checkpoint keeps the submitted weights and the resume tests
    those weights again, before anything new, in the point's place, and trains on as if it had not."""
    import hac.training
    from hac.evaluator import AsyncEvaluator

    base = [*POINT, "train.evaluator=async", "train.total_steps=1000"]
    first = train_from_config(_cfg(conf_dir, base), tmp_path / "a")
    saved = load_checkpoint(first.last_checkpoint)
    assert saved["pending_tests"] == []  # a run that ends waits for its test runs
    step, _, success = saved["curve"][-1]
    trainer = build_trainer(_cfg(conf_dir, base, [f"train.evaluator={evaluator}"]), tmp_path / "b")
    try:
        untrained = {k: v.clone() for k, v in trainer.agent.state_dict().items()}
        trainer._tested[7] = {"w": torch.ones(1)}
        assert_same(trainer.state()["pending_tests"], [(7, {"w": torch.ones(1)})])  # what a checkpoint saves
    finally:
        if trainer.evaluator is not None:
            trainer.evaluator.close()
    # as if the run had stopped with that test out: the point not in the curve, its weights pending; the
    # checkpoint's own weights other ones (untrained), so a test of the wrong weights shows; its best below the
    # point's, so the point's weights must become best.pt
    cut = {**saved, "agent": untrained, "curve": saved["curve"][:-1], "counters": {**saved["counters"], "best_success": -1.0}}
    plain, pending = save_checkpoint(cut, tmp_path / "plain.pt"), save_checkpoint({**cut, "pending_tests": [(step, saved["agent"])]},
                                                                                   tmp_path / "pending.pt")
    tested = []  # (tag, weights) of each test run started
    submit, run = AsyncEvaluator.submit, hac.training.run_test_episodes
    monkeypatch.setattr(AsyncEvaluator, "submit", lambda self, tag, w: (tested.append((tag, w)), submit(self, tag, w))[1])
    monkeypatch.setattr(hac.training, "run_test_episodes", lambda policy, *a: (
        tested.append((None, {k: v.clone() for k, v in policy.agent.state_dict().items()})), run(policy, *a))[1])
    more = [f"train.evaluator={evaluator}", "train.collector=sync", "train.total_steps=1100"]
    waiting = build_trainer(_cfg(conf_dir, base, [*more, f"train.resume={pending}"]), tmp_path / "w")
    try:  # a stop before the re-run is queued (the collector's start can take a while) keeps it pending
        assert_same(waiting.state()["pending_tests"], [(step, saved["agent"])])
    finally:
        if waiting.evaluator is not None:
            waiting.evaluator.close()
    res = train_from_config(_cfg(conf_dir, base, [*more, f"train.resume={pending}"]), tmp_path / "c")
    assert [p.env_steps for p in res.curve][:len(saved["curve"])] == [p[0] for p in saved["curve"]]  # back, in place
    assert res.curve[len(saved["curve"]) - 1].success == success
    assert tested and tested[0][0] in (step, None)
    assert_same(tested[0][1], saved["agent"], "the weights tested again")
    best = load_checkpoint(tmp_path / "c" / "checkpoints" / "best.pt")
    assert_same(best["agent"], saved["agent"], "best.pt")
    assert best["pending_tests"] == []
    # the re-run changes nothing else: the run ends as the same resume without a pending test does
    ref = train_from_config(_cfg(conf_dir, base, [*more, f"train.resume={plain}"]), tmp_path / "d")
    a, b = load_checkpoint(ref.last_checkpoint), load_checkpoint(res.last_checkpoint)
    for key in ("agent", "optim", "rng"):
        assert_same(a[key], b[key], key)


@pytest.mark.parametrize("algo", ["hac", "td3", "sac"])  # DDPG draws no noise in its update; TD3 and SAC do
def test_layer_updates_in_threads_give_the_one_thread_run_bit_for_bit(conf_dir, tmp_path, monkeypatch, algo):
    """``train.update_threads=2``: the ant's layers (not stackable) update in two threads at once, and the
    run ends exactly where the one-thread run does (each layer's own batches, networks and generators)."""
    from hac.layer import HACLayer
    threads, update = set(), HACLayer.update

    def traced(self, batch=None):
        threads.add(threading.current_thread().name)
        return update(self, batch)

    monkeypatch.setattr(HACLayer, "update", traced)
    runs = {}
    for n in (1, 2):
        threads.clear()
        extra = [f"agent={algo}", "agent.n_critics=2", "train.total_steps=400", f"train.update_threads={n}"]
        res = train_from_config(_cfg(conf_dir, ANT, extra), tmp_path / str(n))
        runs[n] = (load_checkpoint(res.last_checkpoint), set(threads))
    (one, seen_one), (two, seen_two) = runs[1], runs[2]
    assert seen_one == {"MainThread"}
    assert len(seen_two) == 2 and all(name.startswith("hac-update") for name in seen_two)  # really in two threads
    for key in ("agent", "optim", "rng"):
        assert_same(one[key], two[key], key)
    assert [(p[0], p[2]) for p in one["curve"]] == [(p[0], p[2]) for p in two["curve"]]


def test_update_threads_below_one_is_refused(conf_dir, tmp_path):
    with pytest.raises(ConfigError, match="train.update_threads must be an integer >= 1, got 0"):
        train_from_config(_cfg(conf_dir, POINT, ["train.update_threads=0"]), tmp_path)


def test_a_failing_threaded_update_lets_the_other_layers_finish_before_last_pt(conf_dir, tmp_path, monkeypatch):
    """An error (or Ctrl-C) in one layer's thread surfaces only once the other threads are done: ``last.pt``
    never saves a layer in the middle of its updates."""
    import time

    from hac.layer import HACLayer
    from hac.training import Trainer
    update, checkpoint, seen = HACLayer.update, Trainer._checkpoint, []

    def failing(self, batch=None):
        if self.index == 0:
            raise RuntimeError("layer 0 broke")
        time.sleep(0.05)  # the others are still at it when layer 0 fails
        return update(self, batch)

    def recording(self, name):
        seen.append([la.n_updates for la in self.agent.layers])
        return checkpoint(self, name)

    monkeypatch.setattr(HACLayer, "update", failing)
    monkeypatch.setattr(Trainer, "_checkpoint", recording)
    cfg = _cfg(conf_dir, ANT, ["train.total_steps=400", "train.update_threads=2", "train.updates_per_batch=5"])
    trainer = build_trainer(cfg, tmp_path)
    with pytest.raises(RuntimeError, match="layer 0 broke"):
        trainer.run()
    assert seen and seen[-1][0] == 0 and seen[-1][1] == 5  # layer 1 finished its 5 before last.pt was written
    assert all(n % 5 == 0 for n in seen[-1])  # and no layer stopped part-way
    assert (tmp_path / "checkpoints" / "last.pt").exists()


def test_max_wall_time_stops_the_run_with_a_checkpoint_that_resumes(conf_dir, tmp_path):
    """``train.max_wall_time``: the run stops after the batch that crosses it, writes ``last.pt``, and the
    same command with ``train.resume`` goes on from there."""
    res = train_from_config(_cfg(conf_dir, POINT, ["train.total_steps=4000", "train.max_wall_time=0.001"]), tmp_path / "a")
    assert 0 < res.env_steps < 4000
    saved = load_checkpoint(res.last_checkpoint)
    assert saved["counters"]["env_steps"] == res.env_steps
    more = train_from_config(_cfg(conf_dir, POINT, ["train.total_steps=4000", f"train.resume={res.last_checkpoint}"]),
                             tmp_path / "b")
    assert more.env_steps >= 4000
