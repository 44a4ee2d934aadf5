"""The planners, executor and evaluation on the MuJoCo ant: the maze's geometry in metres with a
scripted critic (no training), a tiny trained checkpoint through every planner, and how episodes end."""

import json

import pytest
import torch
from hydra import compose, initialize_config_dir

from envs.ant_maze import AntMazeEnv
from hac.oracle import OracleAgent
from planners import PLANNERS
from planners.base import Budget, PlanningContext, Status
from planners.comparison import cross_room_pairs
from planners.distance import LearnedDistance

H = 9
# PRM edges below 1.5 m: the oracle's buffer states keep 0.5 m from every cell edge
KW = {"vanilla": {}, "rrt": {"interp_dist": 1.0, "interp_retries": 2}, "prm": {"n_nodes": 400, "max_dist": 6.0},
      "rrt_top": {"interp_dist": 1.0, "interp_retries": 2, "smooth": True, "smooth_layer": 2, "smooth_threshold": 1.2}}


@pytest.fixture(scope="module")
def ant_world():
    env = AntMazeEnv(num_envs=1, cell=3.0, seed=0)  # HAC's four rooms, 15 m inside
    agent = OracleAgent(env, 3, H, buffer_states=800, seed=1)  # the geodesic in metres as the critic
    return env, agent, PlanningContext(agent, goal_valid=env.is_free)


def test_cross_room_pairs_are_in_metres_and_in_different_rooms(ant_world):
    env, _, _ = ant_world
    s, g = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, 50, 2024)
    assert s.shape == g.shape == (50, 2)
    assert bool((env.room_of(s) != env.room_of(g)).all()) and bool((env.room_of(s) >= 0).all())
    assert bool(env.is_free(s).all()) and bool(env.is_free(g).all())
    assert float(s.abs().max()) < 7.5  # metres: the maze spans -7.5 .. 7.5 m inside its walls
    assert float(env.geodesic(s, g).median()) > 5.0  # cross-room: metres apart, around walls


@pytest.mark.parametrize("name", ["vanilla", "rrt", "prm", "rrt_top"])
def test_planners_give_free_connected_waypoint_chains_on_the_ant_maze(ant_world, name):
    env, agent, ctx = ant_world
    planner = PLANNERS[name.split("_")[0]](**KW[name]).setup(ctx)
    starts, goals = cross_room_pairs(env.sample_start, env.sample_free, env.room_of, 3, 7)
    dist = LearnedDistance(agent)
    for s, g in zip(starts, goals):
        state = agent.spaces.f_goal_to_state(s)  # the ant standing at rest at the start
        plan = planner.solve(state, g, budget=Budget(max_time=None, max_iterations=4000), rng=torch.Generator().manual_seed(0))
        assert plan.status is Status.EXACT, name
        w = plan.waypoints
        assert w.shape[-1] == 2 and torch.equal(w[-1], g)
        assert bool(env.is_free(w).all())
        pts = torch.cat([s.unsqueeze(0), w])
        m = plan.layer
        d = dist(m, agent.spaces.f_goal_to_state(pts[:-1]), agent.to_layer_goal(m, pts[1:]))
        assert bool((d < agent.H).all()), d  # each hop within one window of the executing layer
        if name == "rrt_top":  # shortcut by the top layer's check (the oracle's top layer reaches the goal in one action)
            assert m == 2 and bool((d < 1.2).all()), d
        if name in ("rrt", "prm"):
            # every hop is short in metres: around the walls, not through them
            hop_geo = env.geodesic(pts[:-1], pts[1:])
            hop_line = (pts[1:] - pts[:-1]).norm(dim=-1)
            assert bool((hop_geo <= hop_line * 1.05 + 0.05).all()), (hop_geo, hop_line)
            assert len(w) >= 2  # a cross-room query needs a detour through a door


def test_rrt_interpolates_in_metres(ant_world):
    """Layer 1's subgoal moves at most interp_dist metres from the node; the seed's third-of-the-way too."""
    env, agent, ctx = ant_world
    s = agent.spaces.f_goal_to_state(torch.tensor([-5.0, 5.0]))
    g = agent.spaces.f_goal_to_subgoal(torch.tensor([-1.0, 5.0]))  # 4 m east, same room
    for kw, expect in (({"interp_dist": 0.5}, 0.5), ({"interp_dist": None, "interp_frac": 0.333}, None)):
        rrt = PLANNERS["rrt"](**kw).setup(ctx)
        rrt.dist.reset_stats()
        v, frac, gap = rrt._propose(1, s, g)
        full = float((agent.pi(1, s[None], g[None])[0, :2] - s[:2]).norm())
        step = float((v[:2] - s[:2]).norm())
        assert step == pytest.approx(expect if expect is not None else full * 0.333, rel=1e-3)
        assert frac == pytest.approx(step / full, rel=1e-3) and gap == pytest.approx(full, rel=1e-3)


def test_oracle_refuses_to_execute_on_the_ant(conf_dir, tmp_path):
    from analysis.evaluate_run import EvalConfigError, evaluate_from_config

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("evaluate", overrides=["logger=none", "agent=oracle", "env=ant", "episodes=1", "progress=false"])
    with pytest.raises(EvalConfigError, match="no gait"):
        evaluate_from_config(cfg, tmp_path)


TINY = ["env=ant", "layers=3", "debug=ci", "train.num_envs=4", "env.max_steps=50", "train.steps_per_batch=50",
        "train.total_steps=400", "train.learning_starts=100", "train.eval_every=400", "train.eval_episodes=2",
        "train.checkpoint_every=400", "agent.batch_size=32", "train.save_buffers=true"]


@pytest.fixture(scope="module")
def tiny_ant(tmp_path_factory):
    from pathlib import Path

    from analysis.train_run import train_from_config

    conf_dir = str(Path(__file__).resolve().parents[1] / "conf")
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=TINY)
    return conf_dir, train_from_config(cfg, tmp_path_factory.mktemp("tiny_ant")).last_checkpoint


PLANS = {"vanilla": [], "rrt": ["budget.max_time=0.2"], "rrt_paper": ["budget.max_time=0.2"],
         "rrt_smooth": ["planner=rrt", "planner.smooth=true", "planner.smooth_layer=1", "budget.max_time=0.2"],
         "prm": ["planner.n_nodes=100"]}


@pytest.mark.parametrize("label", list(PLANS))
def test_a_trained_ant_goes_through_every_planner_and_the_executor(tiny_ant, tmp_path, label):
    from analysis.evaluate_run import evaluate_from_config

    conf_dir, ckpt = tiny_ant
    planner = label if label in ("vanilla", "rrt", "rrt_paper", "prm") else "rrt"
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("evaluate", overrides=["logger=none", "episodes=3", "progress=false", f"checkpoint={ckpt}",
                                             f"planner={planner}", "execute.max_steps=40", "execute.replan=true",
                                             "execute.stuck_window=10", *PLANS[label]])
    r = evaluate_from_config(cfg, tmp_path)
    assert r["env"] == "ant" and r["layers"] == 3
    s, e = r["summary"], r["episodes"]
    assert sum(s["outcomes"].values()) == 3 and set(e["outcome"]) <= {"reached", "flipped", "stuck", "timed_out"}
    assert s["flip_rate"] + s["stuck_rate"] + s["timed_out_rate"] == pytest.approx(1 - s["success_rate"])
    assert all(len(w) >= 2 and len(w[0]) == 2 for w in e["walked"])  # walked paths in G (x, y), start included
    assert e["walked"][0][0] == pytest.approx(e["start"][0], abs=1e-3)
    assert all(len(w[0]) == 2 for w in e["waypoints"])  # waypoints in G
    assert s["solves"] >= 3  # first plans, plus re-plans
    if label == "rrt_paper":
        assert r["label"] == "rrt_paper" and r["config"]["planner"]["goal_bias"] == 0.85
    saved = json.loads((tmp_path / "evaluation.json").read_text())
    assert saved["summary"]["outcomes"] == s["outcomes"]


def test_an_ant_evaluation_recording_shows_the_maze_top_down_and_the_torso_in_3d(tiny_ant, tmp_path):
    from rerun.chunk import RrdReader

    from analysis.evaluate_run import evaluate_from_config

    conf_dir, ckpt = tiny_ant
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("evaluate", overrides=["logger=none", "episodes=2", "progress=false", f"checkpoint={ckpt}", "planner=rrt",
                                             "budget.max_time=0.2", "execute.max_steps=20", "viz=rerun", "viz.per_cell=2"])
    evaluate_from_config(cfg, tmp_path)
    entities = {str(c.entity_path) for c in RrdReader(str(tmp_path / "recording.rrd")).stream()}
    assert {"/maze/walls", "/maze/qmap/layer_2", "/episodes/0/tree/nodes", "/episodes/0/plan", "/episodes/0/path"} <= entities
    assert {"/world/walls", "/episodes/0/torso3d"} <= entities
    assert (tmp_path / "plan_episode0.png").stat().st_size > 1000


def test_a_flip_ends_the_episode_as_a_failure(tiny_ant):
    """The tiny agent's gait tilts the torso within a few actions: with ``fail_up=0.999`` every tilt
    is a failure, which the executor records as ``flipped`` (and ends the episode there)."""
    from omegaconf import OmegaConf

    from hac.checkpoint import load_checkpoint
    from hac.factory import make_agent
    from hac.policy import HierarchicalPolicy
    from hac.specs import with_policy_state
    from planners.executor import execute

    _, ckpt = tiny_ant
    state = load_checkpoint(ckpt)
    cfg = OmegaConf.create(state["config"])
    env = AntMazeEnv(num_envs=2, cell=3.0, max_steps=40, fail_up=0.999, seed=0)
    agent = make_agent(cfg, env.spaces, 0)
    agent.load_state_dict(state["agent"])
    planner = PLANNERS["vanilla"]().setup(PlanningContext(agent, goal_valid=env.is_free))
    starts, goals = torch.tensor([[-4.5, 4.5], [4.5, -4.5]]), torch.tensor([[4.5, 4.5], [-4.5, -4.5]])
    ex = execute(planner, agent, with_policy_state(env, HierarchicalPolicy(agent)), starts, goals,
                 budget=Budget(max_time=1.0), rng=torch.Generator(), max_steps=40)
    assert ex.outcome == ["flipped", "flipped"] and bool(ex.failed.all()) and not bool(ex.success.any())
    assert bool((ex.ended < 40).all())  # ended at the flip, not at the time limit


def test_an_evaluation_sweep_on_an_ant_checkpoint_is_tracked_under_the_ants_experiment(tiny_ant):
    from omegaconf import OmegaConf

    from analysis.sweep_tracking import _experiment_name

    _, ckpt = tiny_ant
    cfg = OmegaConf.create({"planner": {"name": "rrt"}, "env": {"name": "four_rooms"}, "checkpoint": str(ckpt)})
    assert _experiment_name(cfg) == "evaluate_ant"  # not the evaluate config's default env
    cfg.checkpoint = None
    assert _experiment_name(cfg) == "evaluate_four_rooms"  # agent=oracle: the env of the config
