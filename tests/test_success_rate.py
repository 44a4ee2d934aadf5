"""A test success rate is an exact fraction, and the levels a run stops at or reports are read as such:
45 of 50 episodes is 0.9, which ``train.stop_success=0.9`` and the benches' "first at 90%" count as there
(a float32 mean made it 0.89999998: the stop and the 90% mark passed it by)."""

import torch
from hydra import compose, initialize_config_dir

from hac.evaluator import first_reach, make_test_pairs, reached, run_test_episodes, success_rate
from hac.factory import make_agent, make_env, make_policy
from hac.specs import with_policy_state


def test_the_success_rate_is_the_exact_fraction():
    for k, n in [(45, 50), (9, 10), (90, 100), (7, 100), (0, 3), (3, 3)]:
        success = torch.arange(n) < k
        assert success_rate(success) == k / n
        assert reached(success_rate(success), k / n)
    assert float(torch.tensor([True] * 45 + [False] * 5).float().mean()) < 0.9  # what a float32 mean gives


def test_reached_reads_a_float32_rounded_rate_as_its_level_and_nothing_below():
    assert reached(float(torch.tensor(0.9)), 0.9) and float(torch.tensor(0.9)) < 0.9  # curves saved before
    assert not reached(0.88, 0.9) and not reached(0.8999, 0.9)
    assert reached(1.0, 0.9) and reached(0.5, 0.5)


def test_first_reach_is_the_first_point_at_each_level_float32_rounded_or_not():
    from hac.training import CurvePoint

    curve = [CurvePoint(4000, 1.234, 0.2), CurvePoint(8000, 2.5, 0.84), CurvePoint(12000, 3.0, 0.8),
             CurvePoint(16000, 4.0, float(torch.tensor(0.9))), CurvePoint(20000, 5.0, 0.96)]
    assert first_reach(curve) == {"50%": {"wall_time": 2.5, "env_steps": 8000}, "80%": {"wall_time": 2.5, "env_steps": 8000},
                                  "90%": {"wall_time": 4.0, "env_steps": 16000}}
    assert first_reach(curve, (0.1, 0.97)) == {"10%": {"wall_time": 1.23, "env_steps": 4000}, "97%": None}
    assert first_reach([], (0.5,)) == {"50%": None}


def test_test_episodes_report_45_of_50_as_exactly_0_9(conf_dir):
    """45 pairs whose goal is their start (reached at the first step), 5 across the maze in one step (not)."""
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "layers=2"])
    env = make_env(cfg, 50, 0)
    agent = make_agent(cfg, env.spaces, 0)
    policy = make_policy(cfg, agent, 0)
    starts, goals = make_test_pairs(env.sample_pairs, 50, 1)
    far = torch.cdist(starts[45:], starts).argmax(dim=1)  # the start farthest from each of the last 5
    goals = torch.cat([starts[:45], starts[far]])
    assert (goals[45:] - starts[45:]).norm(dim=-1).min() > 2.0  # out of one step's reach
    res = run_test_episodes(policy, with_policy_state(env, policy), starts, goals, 1)
    assert int(res.success.sum()) == 45 and res.success_rate == 0.9


def test_a_run_stops_at_exactly_its_stop_success_and_a_tie_is_no_new_best(conf_dir, tmp_path):
    from analysis.train_run import build_trainer

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "layers=2", "train.stop_success=0.9"])
    trainer = build_trainer(cfg, tmp_path)
    try:
        for rate, stops in [(0.88, False), (0.9, True), (float(torch.tensor(0.9)), True), (0.92, True)]:
            trainer._success = rate
            assert trainer._done() == stops, rate
        # a best saved float32-rounded (0.89999998) is not beaten by an exact 0.9: best.pt keeps its weights
        from hac.evaluator import EvalResult

        best = tmp_path / "checkpoints" / "best.pt"
        nine = torch.arange(10) < 9
        trainer.best_success = float(torch.tensor(0.9))
        trainer._record(0, EvalResult(0.9, nine, torch.full((10,), 5)), None)
        assert not best.exists() and trainer.best_success < 0.9
        trainer._record(1, EvalResult(0.92, nine, torch.full((10,), 5)), None)
        assert best.exists() and trainer.best_success == 0.92
    finally:
        if trainer.evaluator is not None:
            trainer.evaluator.close()
        trainer.tracker.close("FINISHED")
