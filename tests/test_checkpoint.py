import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from analysis.train_run import build_trainer, train_from_config
from hac.checkpoint import load_checkpoint, save_checkpoint
from tests.helpers import make_agent

TINY = ["debug=ci", "layers=2", "train.total_steps=1000", "train.num_envs=4", "train.learning_starts=200",
        "train.eval_every=500", "train.checkpoint_every=500", "train.eval_episodes=4", "agent.batch_size=32"]


def _cfg(conf_dir, extra=()):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("train", overrides=[*TINY, *extra])


def test_save_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "ck.pt"
    save_checkpoint({"a": 1}, path)

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(RuntimeError):
        save_checkpoint({"a": 2}, path)
    assert load_checkpoint(path) == {"a": 1}  # the old checkpoint survives a failed write
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]  # no temporary left behind


def test_a_stop_during_a_write_waits_for_the_complete_file(tmp_path, monkeypatch):
    """SIGTERM mid-write (a scheduler's stop while best.pt is written) used to abort the write."""
    import os
    import signal

    def stop(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    real_save = torch.save

    def save_with_a_stop(obj, f):
        os.kill(os.getpid(), signal.SIGTERM)  # arrives while the file is being written
        real_save(obj, f)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        monkeypatch.setattr(torch, "save", save_with_a_stop)
        with pytest.raises(KeyboardInterrupt, match="signal 15"):  # the stop still takes effect, after
            save_checkpoint({"a": torch.arange(1000)}, tmp_path / "ck.pt")
        assert signal.getsignal(signal.SIGTERM) is stop
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert torch.equal(load_checkpoint(tmp_path / "ck.pt")["a"], torch.arange(1000))
    assert [p.name for p in tmp_path.iterdir()] == ["ck.pt"]


def test_missing_checkpoint_says_what_to_give(tmp_path):
    with pytest.raises(FileNotFoundError, match="train.resume"):
        load_checkpoint(tmp_path / "nope.pt")


def test_resume_round_trip(conf_dir, tmp_path):
    first = train_from_config(_cfg(conf_dir), tmp_path / "a")
    state = load_checkpoint(first.last_checkpoint)
    assert state["counters"]["env_steps"] == first.env_steps >= 1000
    assert {"agent", "optim", "rng", "config", "curve"} <= set(state)
    assert all(o["n_updates"] > 0 for o in state["optim"])
    # resuming restores the exact weights, optimiser state, counters and RNG, then continues
    res = train_from_config(_cfg(conf_dir, [f"train.resume={first.last_checkpoint}", "train.total_steps=1500"]),
                            tmp_path / "b")
    assert res.env_steps > first.env_steps
    resumed = load_checkpoint(res.last_checkpoint)
    assert len(resumed["curve"]) > len(state["curve"])
    assert resumed["optim"][0]["n_updates"] > state["optim"][0]["n_updates"]
    assert resumed["curve"][: len(state["curve"])] == state["curve"]


def test_bad_resume_value(conf_dir, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        train_from_config(_cfg(conf_dir, ["train.resume=/no/such/file.pt"]), tmp_path)


def _rows(n: int, start: int = 0) -> TensorDict:
    x = torch.arange(start, start + n, dtype=torch.float32)
    return TensorDict({"a": x[:, None].expand(n, 3).clone(), ("nested", "flag"): (x % 2 == 0)[:, None]}, [n])


@pytest.mark.parametrize("filled", [7, 0, 10_013])  # part-filled; never written; full and wrapped around
def test_a_buffer_saves_only_its_filled_rows_and_resumes_writing_and_sampling_where_it_stopped(tmp_path, filled):
    """A checkpoint holds ``_len`` rows, not ``buffer_size``; loaded back, the buffer is at full
    capacity again, writes on at its cursor and samples the same indices as the buffer never saved."""
    def layer():
        return make_agent(1, 5).layers[0]  # buffer_size 10_000

    ref, src = layer(), layer()
    for la in (ref, src):
        la.generator = torch.Generator().manual_seed(3)
        la.buffer.set_rng(generator=la.generator)
        if filled:
            la.add(_rows(filled))
    path = save_checkpoint({"buf": src.buffer_state()}, tmp_path / "b.pt")
    saved = load_checkpoint(path)["buf"]
    kept = min(filled, 10_000)
    assert {v.shape[0] for v in saved["_storage"]["_storage"].values()} <= {kept}  # only the filled rows
    if filled < 10_000:
        assert path.stat().st_size < 20_000
    dst = layer()
    dst.load_buffer_state(saved)
    dst.generator = torch.Generator()
    dst.generator.set_state(saved["_rng"][0])
    dst.buffer.set_rng(generator=dst.generator)
    for la in (ref, dst):
        la.add(_rows(5, start=filled))
    assert dst.buffer._storage._storage.shape[0] == 10_000  # full capacity again
    n = min(filled + 5, 10_000)
    assert len(dst.buffer) == len(ref.buffer) == n
    assert torch.equal(dst.buffer[:n]["a"], ref.buffer[:n]["a"])
    assert torch.equal(dst.buffer[:n]["nested", "flag"], ref.buffer[:n]["nested", "flag"])
    assert torch.equal(dst.buffer.sample(64)["a"], ref.buffer.sample(64)["a"])
    with pytest.raises(ValueError, match="empty buffer"):
        dst.load_buffer_state(saved)


def test_a_saved_buffer_larger_than_buffer_size_gets_a_clear_error():
    from envs.point_maze import PointMazeEnv
    from hac.layer import HACLayer
    from hac.loss import LossConfig

    sp = PointMazeEnv(num_envs=1, seed=0).spaces
    src = HACLayer(0, sp.state, sp.goal, sp.action, 5, LossConfig(), buffer_size=100)
    src.add(_rows(50))
    dst = HACLayer(0, sp.state, sp.goal, sp.action, 5, LossConfig(), buffer_size=20)
    with pytest.raises(ValueError, match="holds 50 transitions, more than its buffer_size 20: resume with agent.buffer_size >= 50"):
        dst.load_buffer_state(src.buffer_state())


def test_stop_success_ends_the_run_at_the_first_test_that_reaches_it(conf_dir, tmp_path, monkeypatch):
    """``train.stop_success``: the run stops at the first test run whose success reaches it (its ``last.pt`` at that
    point), long before ``total_steps``; without it the same run goes on to ``total_steps``."""
    import hac.training

    real = hac.training.run_test_episodes
    calls = []

    def second_test_succeeds(*a, **kw):
        res = real(*a, **kw)
        calls.append(1)
        return res._replace(success_rate=1.0 if len(calls) >= 2 else 0.0)

    monkeypatch.setattr(hac.training, "run_test_episodes", second_test_succeeds)
    res = train_from_config(_cfg(conf_dir, ["train.total_steps=4000", "train.stop_success=0.9"]), tmp_path / "stop")
    assert len(calls) == 2 and [p.success for p in res.curve] == [0.0, 1.0]
    assert res.curve[-1].env_steps <= res.env_steps < res.curve[-1].env_steps + 4 * 200 < 4000  # (a batch at most after it)
    assert load_checkpoint(res.last_checkpoint)["counters"]["env_steps"] == res.env_steps
    calls.clear()
    full = train_from_config(_cfg(conf_dir, ["train.total_steps=4000"]), tmp_path / "full")
    assert full.env_steps >= 4000 and len(calls) > 2


@pytest.mark.parametrize("save_buffers", [False, True])
def test_a_resume_starts_with_empty_buffers_unless_they_were_saved(conf_dir, tmp_path, monkeypatch, save_buffers):
    """``train.save_buffers`` (default false): a checkpoint without it holds no replay buffers and the resumed run's
    buffers start empty (it learns on from the weights); with it they come back as they were."""
    import hac.training

    flag = [f"train.save_buffers={str(save_buffers).lower()}"]
    first = train_from_config(_cfg(conf_dir, flag), tmp_path / "a")
    state = load_checkpoint(first.last_checkpoint)
    assert ("buffers" in state) is save_buffers
    trainer_cls = hac.training.Trainer
    load, after_load = trainer_cls.load_state, []

    def recording(self, st):
        load(self, st)
        after_load.append([len(la.buffer) for la in self.agent.layers])

    monkeypatch.setattr(trainer_cls, "load_state", recording)
    train_from_config(_cfg(conf_dir, [*flag, f"train.resume={first.last_checkpoint}", "train.total_steps=1500"]), tmp_path / "b")
    saved = [b["_storage"]["_len"] for b in state.get("buffers", [])]
    if save_buffers:
        assert after_load[0] == saved and min(saved) > 0
    else:
        assert after_load == [[0, 0]]


def test_the_trainer_logs_the_share_of_failed_test_episodes_only_for_an_env_with_failures(conf_dir, tmp_path):
    """``test/failed`` beside ``test/success``: the share of test episodes that ended in the env's failure, logged
    only when the env has failures (``EvalResult.failed`` not None); the point maze has none, so a run logs none."""
    from hac.evaluator import EvalResult

    trainer = build_trainer(_cfg(conf_dir), tmp_path)
    logged, log = [], trainer.tracker.log_metrics
    trainer.tracker.log_metrics = lambda metrics, step: (logged.append(dict(metrics)), log(metrics, step))
    four = torch.tensor([False, False, True, False])
    trainer._record(0, EvalResult(0.25, four, torch.tensor([5, 5, 2, 5]), None, torch.tensor([True, False, False, True])), None)
    assert logged[-1]["test/failed"] == 0.5 and logged[-1]["test/success"] == 0.25
    trainer._record(1, EvalResult(0.25, four, torch.tensor([5, 5, 2, 5])), None)
    assert "test/failed" not in logged[-1]
    logged.clear()
    trainer.run()
    tests = [m for m in logged if "test/success" in m]
    assert tests and not any("test/failed" in m for m in tests)


def test_updates_per_batch_as_a_list_gives_each_layer_its_own_count(conf_dir, tmp_path):
    """``train.updates_per_batch=[2, 5]``: layer 0 updates twice a batch and layer 1 five times (the layers then
    update one by one, not stacked), each batch once learning has started."""
    res = train_from_config(_cfg(conf_dir, ["train.updates_per_batch=[2,5]"]), tmp_path)
    n0, n1 = (o["n_updates"] for o in load_checkpoint(res.last_checkpoint)["optim"])
    assert n0 > 0 and n0 % 2 == 0 and n1 == n0 // 2 * 5
