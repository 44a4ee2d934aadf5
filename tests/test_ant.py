"""The MuJoCo ant envs (env=ant, env=ant_reacher): geometry, mappings, rewards, flips, resets, a smoke run."""

import math

import mujoco
import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.envs.utils import check_env_specs

from analysis.train_run import train_from_config
from envs import keys
from envs.ant_maze import ANT_FOUR_ROOMS, CELL, AntMazeEnv, flipped
from hac.checkpoint import load_checkpoint
from hac.config import horizon_for


@pytest.fixture(scope="module")
def env():
    return AntMazeEnv(num_envs=3, max_steps=5, seed=0)


@pytest.mark.parametrize("maze", ["four_rooms", "open"])
def test_specs(maze):
    check_env_specs(AntMazeEnv(maze, num_envs=2, max_steps=20, pairs="uniform", seed=0))


@pytest.mark.parametrize("cell", [CELL, 3.0])
def test_cells_and_walls_match_antmaze(cell):
    from gymnasium_robotics.envs.maze.maze_v4 import Maze

    env = AntMazeEnv(num_envs=1, max_steps=5, cell=cell, seed=0)
    maze = Maze([[int(c) for c in row] for row in ANT_FOUR_ROOMS], cell, 0.5)
    assert env.half_extent.tolist() == [3.5 * cell] * 2 and env.spaces.goal.high.tolist() == [2.5 * cell] * 2
    for r, c in [(1, 1), (2, 3), (5, 5), (3, 2)]:
        ours = env.cell_to_xy(torch.tensor([r + 0.5, c + 0.5]))
        assert ours.tolist() == pytest.approx(maze.cell_rowcol_to_xy([r, c]).tolist())
        assert env.xy_to_cell(ours).tolist() == pytest.approx([r + 0.5, c + 0.5])
    # one box per wall cell, centred on that cell
    blocks = {env.model.geom(i).name: env.model.geom_pos[i, :2] for i in range(env.model.ngeom)
              if env.model.geom(i).name.startswith("block_")}
    walls = torch.nonzero(env.walls).tolist()
    assert len(blocks) == len(walls) == sum(row.count("1") for row in ANT_FOUR_ROOMS)
    for r, c in walls:
        assert blocks[f"block_{r}_{c}"].tolist() == pytest.approx(env.cell_to_xy(torch.tensor([r + 0.5, c + 0.5])).tolist())
    sizes = {tuple(x) for x in env.wall_boxes()[1][:, :2].round(decimals=6).tolist()}
    assert sizes == {(cell / 2, cell / 2)}  # each box fills its cell
    # one door (a cell) apart: the geodesic from room centre to room centre goes through it
    a, b = env.cell_to_xy(torch.tensor([[1.5, 1.5]])), env.cell_to_xy(torch.tensor([[1.5, 4.5]]))
    in_cells = float(env.geodesic.cells(torch.tensor([[1.5, 1.5]]), torch.tensor([[1.5, 4.5]])))
    assert in_cells > 3 and float(env.geodesic(a, b)) == pytest.approx(in_cells * cell)


def test_space_mappings(env):
    sp = env.spaces
    g = torch.tensor([[-8.0, 8.0], [1.5, -2.0]])
    s = sp.f_goal_to_state(g)
    assert s.shape == (2, 29)
    assert torch.equal(sp.f_state_to_goal(s), g)
    assert torch.allclose(s[:, 2:15], torch.tensor(env.standing_qpos[2:], dtype=torch.float32).expand(2, 13))
    assert torch.equal(s[:, 15:], torch.zeros(2, 14))  # at rest
    v = sp.f_goal_to_subgoal(g)
    assert torch.equal(sp.f_subgoal_to_goal(v), g)
    assert v[:, 2].tolist() == pytest.approx([env.standing_qpos[2]] * 2) and torch.equal(v[:, 3:], torch.zeros(2, 2))
    state = torch.arange(29.0).unsqueeze(0)  # x, y, z = 0, 1, 2; vx, vy = qvel[0:2] = 15, 16
    assert sp.f_state_to_subgoal(state).tolist() == [[0.0, 1.0, 2.0, 15.0, 16.0]]
    v = torch.tensor([[1.0, 2.0, 0.6, -0.5, 0.7]])
    assert torch.allclose(sp.f_state_to_subgoal(sp.f_subgoal_to_state(v)), v)
    reach = sp.subgoal_reach(8)
    assert reach[:2].tolist() == pytest.approx([sp.step_reach * 8] * 2)
    assert torch.equal(reach[2:], (sp.subgoal.high - sp.subgoal.low)[2:])


def test_queued_reset_puts_a_standing_ant_there(env):
    start = torch.tensor([[-8.0, 8.0], [8.0, -8.0], [0.0, 4.0]])  # the last in the top door
    goal = torch.tensor([[8.0, 8.0], [-8.0, -8.0], [4.0, 0.0]])
    env.queue_reset(start, goal)
    td = env.reset()
    assert torch.equal(td[keys.ACHIEVED_GOAL], start) and torch.equal(td[keys.DESIRED_GOAL], goal)
    assert torch.allclose(td[keys.OBS][:, 2], torch.full((3,), float(env.standing_qpos[2])))
    assert torch.equal(td[keys.OBS][:, 15:], torch.zeros(3, 14))
    with pytest.raises(ValueError, match="inside a wall"):
        env.queue_reset(torch.tensor([[0.0, 0.0]] * 3))  # the maze's centre is a wall cell


def test_sparse_reward_time_limit_and_flip():
    env = AntMazeEnv(num_envs=3, max_steps=3, goal_threshold=0.5, seed=0)
    start = torch.tensor([[-8.0, 8.0], [8.0, -8.0], [8.0, 8.0]])
    env.queue_reset(start, torch.tensor([[-8.0, 8.0], [-8.0, -8.0], [-8.0, -8.0]]))
    td = env.reset()
    d = env._data[2]  # turn ant 2 upside down (180 degrees about x), a metre up
    d.qpos[2], d.qpos[3:7] = 1.0, (0.0, 1.0, 0.0, 0.0)
    mujoco.mj_forward(env.model, d)
    nxt = env.step(td.set(keys.ACTION, torch.zeros(3, 8)))["next"]
    assert nxt[keys.REWARD].squeeze(-1).tolist() == [0.0, -1.0, -1.0]
    assert nxt[keys.TERMINATED].squeeze(-1).tolist() == [True, False, False]
    assert nxt[keys.TRUNCATED].squeeze(-1).tolist() == [False, False, True]  # flipped: the episode ends
    assert nxt[keys.DONE].squeeze(-1).tolist() == [True, False, True]
    assert nxt[keys.FAILED].squeeze(-1).tolist() == [False, False, True]  # the trainer's -H penalty
    assert not bool(td[keys.FAILED].any())
    for _ in range(2):
        nxt = env.step(nxt.set(keys.ACTION, torch.zeros(3, 8)))["next"]
    assert nxt[keys.TRUNCATED].squeeze(-1).tolist()[1] is True  # time limit
    assert nxt[keys.FAILED].squeeze(-1).tolist()[1] is False  # is no failure


def test_flipped_reads_the_torso_up_axis():
    half = math.sqrt(0.5)
    q = torch.zeros(4, 15)
    q[:, 3:7] = torch.tensor([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [half, half, 0, 0], [0.5, 0.5, 0.5, 0.5]])
    # upright, upside down, on its side (90 degrees: not yet flipped), a 120-degree turn about (1,1,1) (up axis horizontal)
    assert flipped(q).tolist() == [False, True, False, False]
    q[3, 3:7] = torch.tensor([0.3, 0.8, 0.5, 0.1]) / torch.tensor([0.3, 0.8, 0.5, 0.1]).norm()
    assert flipped(q).tolist()[3] is True
    # tilted 45 degrees about x (up axis' vertical component cos 45 = 0.71): fails only below a 0.75 bound
    tilt = torch.zeros(1, 15)
    tilt[0, 2], tilt[0, 3:7] = 0.55, torch.tensor([math.cos(math.pi / 8), math.sin(math.pi / 8), 0, 0])
    assert [bool(flipped(tilt, m)) for m in (0.0, 0.7, 0.72, 0.75)] == [False, False, True, True]
    high = tilt.clone()
    high[0, 2] = 1.1
    assert not bool(flipped(high, 0.5)) and bool(flipped(high, 0.5, 1.0)) and not bool(flipped(tilt, 0.5, 1.0))


def test_fail_up_ends_a_tilted_ant_as_failed():
    env = AntMazeEnv(num_envs=2, max_steps=5, fail_up=0.9, seed=0)
    td = env.reset()
    d = env._data[1]
    d.qpos[3:7] = (math.cos(math.pi / 6), math.sin(math.pi / 6), 0, 0)  # tilted 60 degrees: up axis z = 0.5
    d.qpos[2] = 1.0  # well off the floor: still tilted after one action
    mujoco.mj_forward(env.model, d)
    nxt = env.step(td.set(keys.ACTION, torch.zeros(2, 8)))["next"]
    assert nxt[keys.FAILED].squeeze(-1).tolist() == [False, True]
    assert nxt[keys.TRUNCATED].squeeze(-1).tolist() == [False, True]
    with pytest.raises(ValueError, match="fail_height must be null or above"):
        AntMazeEnv(num_envs=1, fail_height=0.3)


def test_fail_height_ends_a_risen_ant_as_failed(conf_dir):
    """``env.fail_height`` (as Gymnasium's ``healthy_z_range``): a torso above it ends the episode as a failure, an
    upright one below it does not; the config's value reaches the env."""
    from hac.factory import make_env

    env = AntMazeEnv(num_envs=2, max_steps=5, fail_height=1.0, seed=0)
    td = env.reset()
    d = env._data[1]
    d.qpos[2] = 2.0  # upright, far above 1 m: still above it after one action
    mujoco.mj_forward(env.model, d)
    nxt = env.step(td.set(keys.ACTION, torch.zeros(2, 8)))["next"]
    assert nxt[keys.FAILED].squeeze(-1).tolist() == [False, True]
    assert nxt[keys.TRUNCATED].squeeze(-1).tolist() == [False, True]
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant", "layers=2", "debug=ci", "env.fail_height=1.0"])
    assert make_env(cfg, 1, 0).fail_height == 1.0


@pytest.mark.parametrize("fail_up", [0.0, 0.9999])
def test_test_episodes_count_the_ones_that_ended_in_a_failure(conf_dir, fail_up):
    """``EvalResult.failed``: the test episodes that ended in the env's failure (the trainer logs their share as
    ``test/failed``). An untrained hierarchy's first actions tilt every ant a little: with ``fail_up`` 0.9999
    each episode fails within the 5 actions and none reaches its goal; upright ones (``fail_up`` 0) never fail."""
    from hac.evaluator import make_test_pairs, run_test_episodes
    from hac.factory import make_agent, make_env, make_policy
    from hac.specs import with_policy_state

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant", "layers=2", "debug=ci", "env.max_steps=5", f"env.fail_up={fail_up}"])
    env = make_env(cfg, 3, 0, test=True)
    starts, goals = make_test_pairs(env.sample_pairs, 3, 1)
    policy = make_policy(cfg, make_agent(cfg, env.spaces, 0), 0)
    res = run_test_episodes(policy, with_policy_state(env, policy), starts, goals, 5)
    assert res.failed is not None and res.failed.shape == (3,)
    if fail_up:
        assert res.failed.all() and not res.success.any()
    else:
        assert not res.failed.any()


def test_room_pairs_start_and_goal_in_different_rooms(env):
    starts, goals = env.sample_pairs(400, torch.Generator().manual_seed(1))
    room = lambda xy: env.rooms[tuple(env.xy_to_cell(xy).floor().long().T)]  # noqa: E731
    assert bool(env.is_free(starts).all()) and bool(env.is_free(goals).all())
    assert bool((room(starts) >= 0).all()) and bool((room(starts) != room(goals)).all())
    assert set(room(goals).tolist()) == {0, 1, 2, 3}
    frac = env.xy_to_cell(starts).frac() * CELL  # a start keeps its margin from every cell edge
    assert bool(((frac >= env.start_margin - 1e-4) & (frac <= CELL - env.start_margin + 1e-4)).all())


def test_mixed_pairs_are_half_room_pairs_half_uniform():
    """``pairs="mixed"``: each pair a room pair or a uniform one with equal odds, so the share of pairs
    within one room is half the uniform draw's (room pairs never share a room)."""
    def same_room(e, n=2000):
        s, g = e.sample_pairs(n, torch.Generator().manual_seed(2))
        room = lambda xy: e.rooms[tuple(e.xy_to_cell(xy).floor().long().T)]  # noqa: E731
        assert bool(e.is_free(s).all()) and bool(e.is_free(g).all())
        return float((room(s) == room(g)).float().mean())

    uniform, mixed, rooms = (same_room(AntMazeEnv(num_envs=1, pairs=p, seed=0)) for p in ("uniform", "mixed", "rooms"))
    assert rooms == 0.0 and uniform > 0.15
    assert abs(mixed - uniform / 2) < 0.04, (mixed, uniform)
    with pytest.raises(ValueError, match="needs a maze with at least two rooms"):
        AntMazeEnv(maze=["111", "101", "111"], num_envs=1, pairs="mixed")


def test_partial_reset_touches_only_masked_envs(env):
    td = env.reset()
    nxt = env.step(td.set(keys.ACTION, torch.ones(3, 8)))["next"]
    mask = torch.tensor([True, False, True]).unsqueeze(-1)
    out = env.reset(nxt.clone().set("_reset", mask))
    assert torch.equal(out[keys.OBS][1], nxt[keys.OBS][1])
    assert env._steps.tolist() == [0, 1, 0]
    assert torch.equal(out[keys.OBS][0, 15:], torch.zeros(14))  # a fresh ant is at rest


def test_ant_qmap_is_the_critic_over_the_maze_in_metres(env, conf_dir):
    from analysis.qmap_probe import QMapProbe, grid_points
    from hac.factory import make_agent

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant", "layers=3"])
    torch.manual_seed(0)
    agent = make_agent(cfg, env.spaces, 0)
    goal = torch.tensor([8.0, -8.0])  # centre of cell (5, 5), bottom-right room
    probe = QMapProbe(env.walls, goal, env.geodesic, 2, env.to_cells, env.from_cells)
    assert probe.goal_cells.tolist() == pytest.approx([5.5, 5.5])
    q, corr = probe(agent)
    cells, free, R, C = grid_points(env.walls, 2)
    assert q.shape == (3, 14, 14) and bool(torch.isnan(q[:, ~free]).all()) and len(corr) == 3
    with torch.no_grad():  # a standing ant at each grid point, in metres
        j = int(torch.nonzero(free.reshape(-1))[7])
        s = env.spaces.f_goal_to_state(env.from_cells(cells[j : j + 1]))
        ref = agent.Q(1, s, env.spaces.f_goal_to_subgoal(goal)[None], agent.pi(1, s, env.spaces.f_goal_to_subgoal(goal)[None]))
    assert torch.allclose(q[1].reshape(-1)[j], ref[0], atol=1e-5)
    # the oracle's map is in metres: 4 m up the same room is 4 m away; the next room is around a wall
    d = env.geodesic(torch.tensor([[8.0, -4.0], [-8.0, -8.0]]), goal.expand(2, 2))
    assert d[0].item() == pytest.approx(4.0, abs=1e-4) and d[1].item() > 16.0


def test_horizon_presets_span_an_episode():
    assert [horizon_for(500, k) for k in (1, 2, 3)] == [500, 23, 8]
    assert horizon_for(1000, 3) == 10 and horizon_for(125, 3) == 5


@pytest.mark.parametrize("name, horizons", [("ant", ((2, 27), (3, 9))), ("ant_reacher", ((2, 23), (3, 8)))])
def test_ant_configs_give_h_per_layers(conf_dir, name, horizons):
    for layers, H in horizons:  # four rooms: 700 actions (HAC's), the reacher 500
        with initialize_config_dir(conf_dir, version_base="1.3"):
            cfg = compose("train", overrides=[f"env={name}", f"layers={layers}"])
        assert cfg.agent.H == H and H**layers >= cfg.env.max_steps
    from hac.factory import make_env

    env = make_env(cfg, 1, 0)
    assert env.model.actuator_gear[:, 0].tolist() == [cfg.env.gear] * 8  # weaker than Gymnasium's 150
    assert env.model.opt.timestep == cfg.env.timestep and env.mujoco_steps * cfg.env.timestep == pytest.approx(0.3)


def test_test_pairs_draw_the_test_envs_pairs_apart_from_training(conf_dir):
    from hac.factory import make_env

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant", "env.pairs=uniform", "env.test_pairs=rooms"])
    train_env, test_env = make_env(cfg, 1, 0), make_env(cfg, 1, 0, test=True)
    assert (train_env.pairs, test_env.pairs) == ("uniform", "rooms")
    starts, goals = test_env.sample_pairs(200, torch.Generator().manual_seed(0))
    room = lambda xy: test_env.rooms[tuple(test_env.xy_to_cell(xy).floor().long().T)]  # noqa: E731
    assert bool((room(starts) != room(goals)).all())
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["env=ant"])  # null: the test env draws as env.pairs
    assert make_env(cfg, 1, 0, test=True).pairs == "rooms"


def _room_pairs_share(env, starts, goals) -> float:
    room = lambda xy: env.rooms[tuple(env.xy_to_cell(xy).floor().long().T)]  # noqa: E731
    return float((room(starts) != room(goals)).float().mean())


def test_a_pairs_switch_draws_uniform_pairs_then_room_pairs_from_its_env_step_on():
    """``switch_pairs_at``: a curriculum; the env counts its envs' steps and its resets (and
    ``sample_pairs``) draw ``switch_pairs_to`` pairs from that many on."""
    env = AntMazeEnv(num_envs=4, pairs="uniform", switch_pairs_at=8, switch_pairs_to="rooms", seed=0)
    draw = lambda: env.sample_pairs(1000, torch.Generator().manual_seed(1))  # noqa: E731
    td = env.reset()
    assert env.current_pairs == "uniform" and _room_pairs_share(env, *draw()) < 0.85  # uniform: many share a room
    td = env.step(td.set(keys.ACTION, torch.zeros(4, 8)))["next"]
    assert env.env_steps == 4 and env.current_pairs == "uniform"
    env.step(td.set(keys.ACTION, torch.zeros(4, 8)))
    assert env.env_steps == 8 and env.current_pairs == "rooms" and _room_pairs_share(env, *draw()) == 1.0
    for _ in range(5):  # the resets draw room pairs now: the ant starts in another room than its goal's
        out = env.reset()
        assert _room_pairs_share(env, out[keys.ACHIEVED_GOAL], out[keys.DESIRED_GOAL]) == 1.0
    never = AntMazeEnv(num_envs=1, pairs="uniform", seed=0)
    never.env_steps = 10**9
    assert never.current_pairs == "uniform"
    with pytest.raises(ValueError, match="switch_pairs_to='rooms' needs a maze with at least two rooms"):
        AntMazeEnv(maze=["111", "101", "111"], num_envs=1, pairs="uniform", switch_pairs_at=10)


def test_a_pairs_switch_counts_the_runs_env_steps_across_workers_and_resumes_and_never_reaches_the_test_env(
        conf_dir, monkeypatch):
    """Each collector worker counts only its own envs' steps, from zero at the (resumed) run's start:
    its switch comes at its share of the run's env steps still to go. The sync collector's env counts
    from the start step. The test env draws the pairs the switch leads to (or ``test_pairs``)."""
    from hac import collectors
    from hac.factory import make_agent, make_collector_factory, make_env, make_policy

    over = ["env=ant", "env.pairs=uniform", "env.switch_pairs_at=500000", "train.num_envs=4"]
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=[*over, "train.collector_workers=2"])
        sync_cfg = compose("train", overrides=[*over, "train.collector=sync"])
        tp_cfg = compose("train", overrides=[*over, "env.test_pairs=mixed"])
    env = make_env(cfg, 4, 0)
    test_env = make_env(cfg, 1, 0, test=True)
    assert (env.pairs, env.switch_pairs_at) == ("uniform", 500_000)
    assert (test_env.pairs, test_env.switch_pairs_at) == ("rooms", None)
    assert make_env(tp_cfg, 1, 0, test=True).pairs == "mixed"
    policy = make_policy(cfg, make_agent(cfg, env.spaces, 0), 0)
    seen = []
    monkeypatch.setattr(collectors, "async_collection", lambda spec, *a: seen.append(spec.env.settings["switch_pairs_at"]))
    make = make_collector_factory(cfg, env, policy, 2800)
    for start in (0, 100_001, 600_000):
        make(start)
    assert seen == [250_000, 200_000, 0]  # ceil((500k - start) / 2 workers), never below zero
    assert cfg.env.switch_pairs_at == 500_000  # the run's own spec is left as it was
    sync_env = make_env(sync_cfg, 4, 0)
    collection = make_collector_factory(sync_cfg, sync_env, make_policy(sync_cfg, make_agent(sync_cfg, sync_env.spaces, 0), 0),
                                        2800)(499_996)
    try:
        assert sync_env.env_steps == 499_996 and sync_env.current_pairs == "uniform"
        next(iter(collection.collector))  # 2800 frames: past the switch
        assert sync_env.env_steps > 500_000 and sync_env.current_pairs == "rooms"
    finally:
        collection.close()


def test_smoke_training_writes_and_resumes_a_checkpoint(conf_dir, tmp_path):
    tiny = ["env=ant", "layers=3", "debug=ci", "train.num_envs=4", "env.max_steps=50", "train.steps_per_batch=50",
            "train.total_steps=400", "train.learning_starts=100", "train.eval_every=400", "train.eval_episodes=2",
            "train.checkpoint_every=200", "agent.batch_size=32", "train.collector=async", "train.evaluator=async"]
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=[*tiny, "viz=rerun", "viz.per_cell=2"])
    assert cfg.train.collector == "async" and cfg.agent.H == 4  # 4 ** 3 >= 50
    first = train_from_config(cfg, tmp_path / "a")
    from rerun.chunk import RrdReader

    entities = {str(c.entity_path) for c in RrdReader(str(tmp_path / "a" / "recording.rrd")).stream()}
    assert {"/maze/walls", "/maze/geodesic", "/maze/qmap/layer_2", "/maze/goal", "/tests/0/path"} <= entities  # top-down
    assert {"/world/walls", "/tests/0/torso3d"} <= entities  # and the torso in 3D
    state = load_checkpoint(first.last_checkpoint)
    assert state["counters"]["env_steps"] == first.env_steps >= 400
    assert all(o["n_updates"] > 0 for o in state["optim"])
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=[*tiny, f"train.resume={first.last_checkpoint}", "train.total_steps=600"])
    res = train_from_config(cfg, tmp_path / "b")
    assert res.env_steps >= 600
    resumed = load_checkpoint(res.last_checkpoint)
    assert resumed["optim"][2]["n_updates"] > state["optim"][2]["n_updates"]


def test_subgoal_height_and_speed_bound_the_subgoal_box():
    env = AntMazeEnv(num_envs=1, subgoal_height=(0.3, 0.8), subgoal_speed=1.0, seed=0)
    assert env.spaces.subgoal.low[2:].tolist() == pytest.approx([0.3, -1.0, -1.0])
    assert env.spaces.subgoal.high[2:].tolist() == pytest.approx([0.8, 1.0, 1.0])
    assert env.spaces.subgoal_reach(8)[2:].tolist() == pytest.approx([0.5, 2.0, 2.0])  # the whole box
    with pytest.raises(ValueError, match="subgoal_height must be"):
        AntMazeEnv(num_envs=1, subgoal_height=(0.8, 0.3))
    with pytest.raises(ValueError, match="subgoal_speed must be > 0"):
        AntMazeEnv(num_envs=1, subgoal_speed=0.0)
