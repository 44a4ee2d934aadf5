import pytest
import torch
from hydra import compose, initialize_config_dir

from analysis.train_run import train_from_config
from hac.checkpoint import load_checkpoint, save_checkpoint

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
