"""``train.lr_decay``: the learning rates' linear decay between two env-step counts."""

import pytest
from hydra import compose, initialize_config_dir

from analysis.train_run import train_from_config
from hac.checkpoint import load_checkpoint
from hac.training import Schedule


def _schedule(decay):
    return Schedule(total_steps=10, learning_starts=0, updates_per_batch=[1], eval_every=1, checkpoint_every=1, lr_decay=decay)


def test_the_factor_is_one_before_start_linear_between_and_the_final_factor_after():
    s = _schedule((100, 300, 0.1))
    got = [s.lr_factor(n) for n in (0, 100, 150, 200, 300, 301, 10**7)]
    assert got == pytest.approx([1.0, 1.0, 0.775, 0.55, 0.1, 0.1, 0.1])
    assert _schedule(None).lr_factor(10**6) == 1.0


@pytest.mark.parametrize("decay", [(300, 100, 0.1), (100, 100, 0.5), (-1, 100, 0.5), (0, 100, 0.0), (0, 100, 1.5)])
def test_a_schedule_that_is_no_decay_is_refused(decay):
    with pytest.raises(ValueError, match="train.lr_decay must be"):
        _schedule(decay)


def test_a_run_trains_at_the_decayed_rates_and_keeps_the_built_ones(conf_dir, tmp_path):
    """The last batch's updates ran at ``factor`` x the configured rates (the checkpoint's optimiser groups), and
    each group keeps the configured rate as ``initial_lr`` for a resumed run to scale again; without the option
    the rates stay as set."""
    base = ["debug=ci", "layers=2", "train.num_envs=4", "train.learning_starts=200", "train.eval_every=100000",
            "agent.batch_size=32", "train.total_steps=1200", "agent.lr_actor=2e-3", "agent.lr_critic=4e-3"]
    rates = {}
    for name, extra in (("decay", ["train.lr_decay=[200,800,0.25]"]), ("none", [])):
        with initialize_config_dir(conf_dir, version_base="1.3"):
            cfg = compose("train", overrides=[*base, *extra])
        res = train_from_config(cfg, tmp_path / name)
        assert res.env_steps > 800
        groups = [g for la in load_checkpoint(res.last_checkpoint)["optim"] for g in la["optimizer"]["param_groups"]]
        rates[name] = [(g["lr"], g.get("initial_lr")) for g in groups]
    assert rates["decay"] == [pytest.approx((5e-4, 2e-3)), pytest.approx((1e-3, 4e-3))] * 2  # actor, critic per layer
    assert [r for r, _ in rates["none"]] == [2e-3, 4e-3] * 2


def test_a_decayed_run_resumed_without_the_decay_trains_at_its_configured_rates_again(conf_dir, tmp_path):
    base = ["debug=ci", "layers=2", "train.num_envs=4", "train.learning_starts=200", "train.eval_every=100000",
            "agent.batch_size=32", "agent.lr_actor=2e-3", "agent.lr_critic=4e-3"]
    with initialize_config_dir(conf_dir, version_base="1.3"):
        part = train_from_config(compose("train", overrides=[*base, "train.total_steps=1000", "train.lr_decay=[0,400,0.5]"]),
                                 tmp_path / "part")
        cfg = compose("train", overrides=[*base, "train.total_steps=1400", f"train.resume={part.last_checkpoint}"])
    res = train_from_config(cfg, tmp_path / "resumed")
    rates = [g["lr"] for la in load_checkpoint(res.last_checkpoint)["optim"] for g in la["optimizer"]["param_groups"]]
    assert rates == [2e-3, 4e-3] * 2
