import pytest
from hydra import compose, initialize_config_dir

from hac.config import ConfigError, validate
from hac.factory import episode_limit, make_agent, make_env


def _compose(conf_dir, overrides):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("train", overrides=overrides)


@pytest.mark.parametrize("env", ["four_rooms", "four_rooms_55", "two_rooms"])
@pytest.mark.parametrize("layers", [1, 2, 3])
def test_every_env_and_layer_count_composes_and_builds(conf_dir, env, layers):
    cfg = _compose(conf_dir, [f"env={env}", f"layers={layers}"])
    validate(cfg)
    assert episode_limit(cfg) == cfg.agent.H**layers
    e = make_env(cfg, 2, 0)
    agent = make_agent(cfg, e.spaces, 0)
    assert agent.k == layers
    assert agent.layers[0].action_box.dim == 2


def test_original_hac_settings_compose(conf_dir):
    cfg = _compose(conf_dir, ["agent=hac_original"])
    validate(cfg)
    assert cfg.agent.target_tau is None and cfg.agent.actor_objective == "q" and cfg.agent.batch_size == 1024


def test_relative_subgoals_keep_each_layer_within_its_reach_and_the_original_settings_do_not(conf_dir):
    """``agent.relative_subgoals: true`` (ours): layer i > 0 proposes ``f_{S->V}(s) +- subgoal_reach(H^i)``, clipped to
    the box, however hard its actor pushes; ``agent=hac_original``: absolute subgoals anywhere in the box and no
    target networks (``target_tau: null``)."""
    import torch

    for overrides, relative in (([], True), (["agent=hac_original"], False)):
        cfg = _compose(conf_dir, ["layers=3", *overrides])
        sp = make_env(cfg, 1, 0).spaces
        agent = make_agent(cfg, sp, 0)
        s = sp.f_goal_to_state(torch.tensor([[2.5, 2.5], [8.5, 5.5]]))
        g = torch.tensor([[9.5, 9.5], [1.5, 1.5]])
        for i in (1, 2):
            actor = agent.layers[i].actor
            with torch.no_grad():
                actor.net.biases[-1].fill_(30.0)  # saturate the actor toward the box's high corner
            v = agent.pi(i, s, g)
            lo, hi = actor.bounds(s)
            if relative:
                reach = sp.subgoal_reach(agent.H**i)
                assert torch.allclose(actor.reach, reach)
                box_lo, box_hi = sp.subgoal.low, sp.subgoal.high
                base = sp.f_state_to_subgoal(s)
                assert torch.allclose(hi, torch.minimum(base + reach, box_hi)) and torch.allclose(lo, torch.maximum(base - reach, box_lo))
                assert torch.allclose(v, hi, atol=1e-4)  # pushed as far as the reach lets it, no farther
                if i == 1:  # 5 cells: short of the box's corner from (2.5, 2.5)
                    assert bool((v[0, :2] < box_hi[:2] - 0.5).all())
            else:
                assert actor.reach is None and torch.allclose(v, sp.subgoal.high.expand_as(v), atol=1e-4)
        assert all(hasattr(la, "target_critic") for la in agent.layers) == relative


def test_td3_agent_composes(conf_dir):
    cfg = _compose(conf_dir, ["agent=td3"])
    validate(cfg)
    assert cfg.agent.algo == "td3" and cfg.agent.n_critics == 2 and cfg.agent.H == 5


def test_debug_config_shrinks_the_run(conf_dir):
    cfg = _compose(conf_dir, ["debug=ci"])
    assert cfg.train.total_steps <= 10_000 and cfg.logger.backend == "none"


@pytest.mark.parametrize("override, msg", [
    ("layers=0", "layers must be an integer >= 1, got 0"),
    ("agent.H=-2", "agent.H must be an integer >= 1, got -2"),
    ("env.name=nope", "unknown env.name 'nope'"),
    ("env.goal_threshold=0", "env.goal_threshold must be > 0"),
    ("agent.algo=ppo", "agent.algo must be one of"),
    ("agent.exploration.lambda_test=1.5", "lambda_test is a probability"),
    ("agent.hindsight_goals.strategy=random", "strategy must be one of"),
    ("train.num_envs=0", "train.num_envs must be an integer >= 1"),
    ("agent.gamma=0", "agent.gamma must be in (0, 1]"),
    ("device=tpu", "device must be cpu or cuda"),
    ("train.updates_per_batch=[1,2]", "a list of 3 of them (one per layer)"),
    ("env=ant env.timestep=0.1", "env.timestep must be in (0, 0.05] s, got 0.1"),
    ("env=ant env.gear=0", "env.gear must be > 0"),
    ("env=ant env.fail_up=1.5", "env.fail_up must be in [-1, 1)"),
    ("env=ant env.test_pairs=doors", "env.test_pairs must be null (as env.switch_pairs_to with a switch, else env.pairs) or one of"),
    ("env=ant env.switch_pairs_to=doors", "env.switch_pairs_to must be one of"),
    ("env=ant env.switch_pairs_at=-5", "env.switch_pairs_at must be null or an integer >= 0 (env steps), got -5"),
    ("env=ant env.fail_height=0.2", "env.fail_height must be null or above"),
    ("agent.relative_inputs=3", "agent.relative_inputs must be true or false"),
    ("train.collector_workers=0", "train.collector_workers must be an integer >= 1, got 0"),
    ("train.collector=sync train.collector_workers=2", "needs train.collector=async"),
    ("train.num_envs=63 train.collector_workers=2", "must be a multiple of train.collector_workers (2)"),
])
def test_bad_values_fail_with_a_clear_message(conf_dir, override, msg):
    cfg = _compose(conf_dir, override.split())
    with pytest.raises(ConfigError) as e:
        validate(cfg)
    assert msg in str(e.value)


def test_updates_per_batch_per_layer(conf_dir):
    from hac.factory import updates_per_layer

    assert updates_per_layer(_compose(conf_dir, ["layers=2", "train.updates_per_batch=7"])) == [7, 7]
    cfg = _compose(conf_dir, ["layers=2", "train.updates_per_batch=[5,9]"])
    validate(cfg)
    assert updates_per_layer(cfg) == [5, 9]
    cfg = _compose(conf_dir, ["layers=2", "train.updates_per_batch=[5,8]", "train.collector_workers=2"])
    assert updates_per_layer(cfg) == [3, 4]  # each worker's batch is half of one: half the updates, rounded up


def test_td3_needs_two_critics(conf_dir):
    with pytest.raises(ConfigError, match="n_critics >= 2"):
        validate(_compose(conf_dir, ["agent=td3", "agent.n_critics=1"]))


def test_an_env_file_holds_the_env_and_its_tuning_file_the_rest(conf_dir):
    from pathlib import Path

    from omegaconf import OmegaConf

    for path in sorted(Path(conf_dir, "env").glob("*.yaml")):  # a global-package env file may only set env.*
        if path.read_text().startswith("# @package _global_"):
            assert set(OmegaConf.load(path)) <= {"env", "defaults"}, f"{path.name}: agent / train values go in conf/tuning/"
    ant = _compose(conf_dir, ["env=ant"])  # env=ant still brings the ant's agent and training values
    assert ant.agent.relative_inputs and ant.agent.H == 9
    assert (ant.train.num_envs, ant.train.updates_per_batch, ant.agent.n_critics) == (4, 300, 2)
    reacher = _compose(conf_dir, ["env=ant_reacher"])  # the ant's, with its own budget and batch
    assert reacher.agent.relative_inputs and reacher.train.total_steps == 1_500_000 and reacher.env.cell == 4.0
    assert (reacher.train.num_envs, reacher.train.updates_per_batch, reacher.agent.batch_size) == (16, 600, 256)
    assert not _compose(conf_dir, ["env=two_rooms"]).agent.relative_inputs  # no tuning file: the agent's defaults


def test_train_and_evaluate_list_their_shared_defaults_in_the_same_order(conf_dir):
    from pathlib import Path

    from omegaconf import OmegaConf

    def order(name):
        groups = []
        for d in OmegaConf.load(Path(conf_dir, f"{name}.yaml")).defaults:
            key = d if isinstance(d, str) else next(iter(d))
            groups.append(key.removeprefix("optional ").removeprefix("override "))
        return groups

    train, evaluate = order("train"), order("evaluate")
    shared = [g for g in train if g in evaluate]
    assert shared == [g for g in evaluate if g in train]
    assert {"agent", "env", "tuning", "logger", "viz"} <= set(shared)


def test_importing_the_package_registers_no_resolver():
    import subprocess
    import sys

    code = ("import hac, hac.agent, hac.factory, hac.training, planners, analysis.train_run; from omegaconf import OmegaConf; "
            "print(OmegaConf.has_resolver('hac_horizon'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"


def test_workers_get_typed_specs_not_the_config(conf_dir):
    import pickle

    import torch
    from omegaconf import DictConfig

    from hac.factory import acting_spec, agent_spec, make_collector_factory, make_evaluator, make_policy
    from hac.specs import ActingSpec, acting

    cfg = _compose(conf_dir, ["train.collector=async", "train.evaluator=async", "train.num_envs=4"])
    env = make_env(cfg, 4, 0)
    spec = acting_spec(cfg)
    assert spec.agent == agent_spec(cfg) and spec.env.max_steps == episode_limit(cfg)
    assert pickle.loads(pickle.dumps(spec)) == spec
    torch.manual_seed(0)
    built_env, policy = acting(spec, 3, 0)
    assert built_env.batch_size == (3,) and policy.agent.k == cfg.layers
    torch.manual_seed(0)
    ref = make_agent(cfg, env.spaces, 0)
    for p, q in zip(policy.agent.state_dict().values(), ref.state_dict().values()):  # same seed, same weights
        assert p.equal(q)

    def no_config(objs):
        objs = list(objs)
        assert not any(isinstance(o, DictConfig | dict) for o in objs), objs
        return objs

    start = make_collector_factory(cfg, env, make_policy(cfg, ref, 0), 40)  # what the workers are built from
    assert any(isinstance(c, ActingSpec) for c in no_config(c.cell_contents for c in start.__closure__))
    evaluator = make_evaluator(cfg, torch.zeros(2, 2), torch.zeros(2, 2))
    try:
        build = evaluator.build  # the evaluator process builds its policy and env from this
        assert any(isinstance(a, ActingSpec) for a in no_config([*build.args, *build.keywords.values()]))
    finally:
        evaluator.close()


def test_exploration_from_the_config_reaches_the_policy_and_the_workers(conf_dir):
    """``agent.exploration.*`` (per-layer lists, ``in_reach``) is what the trainer's policy and the collector
    workers' spec explore with, not a default."""
    from envs.point_maze import PointMazeEnv
    from hac.factory import acting_spec, make_policy
    from hac.policy import Exploration

    cfg = _compose(conf_dir, ["layers=3", "agent.exploration.in_reach=true", "agent.exploration.random_prob=[0.1,0.2,0.3]",
                              "agent.exploration.noise=[0,0.05,0.1]", "agent.exploration.lambda_test=0.4"])
    want = Exploration((0.1, 0.2, 0.3), (0.0, 0.05, 0.1), 0.4, True)
    assert make_policy(cfg, make_agent(cfg, PointMazeEnv(num_envs=1).spaces, 0), 0).exploration == want
    assert acting_spec(cfg).agent.exploration == want
    one = _compose(conf_dir, ["agent.exploration.random_prob=0.05"])
    assert acting_spec(one).agent.exploration == Exploration(0.05, 0.1, 0.3, False)
    assert acting_spec(_compose(conf_dir, [])).agent.exploration == Exploration()  # the code's defaults are the config's


def test_train_ray_settings_become_ray_init_arguments_and_actor_resources(conf_dir, monkeypatch):
    """``train.ray``: ``num_cpus`` caps a local instance only (no ``address``, no ``RAY_ADDRESS``), ``runtime_env``
    goes to ``ray.init``, and each collector actor asks for ``cpus_per_worker`` and ``memory_per_worker_gb``."""
    from hac.factory import ray_options

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    base = ["train.collector=ray", "train.ray.num_cpus=3", "train.ray.cpus_per_worker=0.5", "train.ray.memory_per_worker_gb=0.25"]
    o = ray_options(_compose(conf_dir, [*base, "train.ray.runtime_env={working_dir:.}"]))
    assert o["init"]["num_cpus"] == 3 and o["init"]["address"] is None and o["init"]["runtime_env"] == {"working_dir": "."}
    assert o["worker_resources"] == {"num_cpus": 0.5, "num_gpus": 0, "memory": 2**28}
    assert "num_cpus" not in ray_options(_compose(conf_dir, [*base, "train.ray.address=auto"]))["init"]  # a cluster's own
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")
    assert "num_cpus" not in ray_options(_compose(conf_dir, base))["init"]
