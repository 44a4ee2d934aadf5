"""Q-maps and Rerun recordings, read back from the .rrd files."""

import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from rerun.chunk import RrdReader

from analysis.qmap_probe import QMapProbe, grid_points, rank_correlation
from analysis.rerun_viz import RerunRecorder
from analysis.train_run import train_from_config
from envs.point_maze import PointMazeEnv
from hac.oracle import OracleAgent
from planners.base import Budget, PlanningContext
from planners.rrt import HACRRT
from tests.helpers import make_agent

ENV = PointMazeEnv(num_envs=1, seed=0)


def _chunks(path):
    out = {}
    for c in RrdReader(str(path)).stream():
        out.setdefault(str(c.entity_path), []).append(c.to_record_batch())
    return out


def _depth_image(batch, row=-1) -> np.ndarray:
    fmt = batch.column("DepthImage:format").to_pylist()[row][0]
    buf = bytes(batch.column("DepthImage:buffer").to_pylist()[row][0])
    return np.frombuffer(buf, dtype=np.float32).reshape(fmt["height"], fmt["width"])


def test_rank_correlation():
    x = torch.tensor([1.0, 2.0, 3.0, 4.0, float("nan")])
    assert abs(rank_correlation(x, x * 10 + 1) - 1.0) < 1e-9
    assert abs(rank_correlation(x, -x) + 1.0) < 1e-9
    assert abs(rank_correlation(torch.tensor([1.0, 1.0, 2.0, 3.0]), torch.tensor([1.0, 2.0, 3.0, 4.0])) - 0.9487) < 1e-3


def test_qmap_is_the_critic_on_the_grid_and_is_in_the_recording(tmp_path):
    torch.manual_seed(0)
    agent = make_agent(3, 5)
    goal = torch.tensor([9.5, 9.5])
    probe = QMapProbe(ENV.walls, goal, ENV.geodesic, per_cell=2)
    q, corr = probe(agent)
    assert q.shape == (3, 22, 22) and len(corr) == 3
    pts, free, R, C = grid_points(ENV.walls, 2)
    with torch.no_grad():  # the same values, point by point
        for i in (0, 2):
            g = goal if i == 2 else agent.spaces.f_goal_to_subgoal(goal)
            for j in (0, 37, 300):
                s = pts[j : j + 1]
                ref = agent.Q(i, s, g[None], agent.pi(i, s, g[None]))
                r, c = divmod(j, C)
                if bool(free[r, c]):
                    assert torch.allclose(q[i, r, c], ref[0], atol=1e-5)
    assert bool(torch.isnan(q[:, ~free]).all())
    rec = RerunRecorder(tmp_path / "r.rrd", ENV.walls, 3, 5, per_cell=2, recording_id="run123")
    rec.log_geodesic(probe.geodesic)
    rec.log_qmaps(100, q, goal, corr)
    rec.log_qmaps(200, q - 1, goal, corr)
    rec.close()
    chunks = _chunks(tmp_path / "r.rrd")
    for path in ("/maze/walls", "/maze/geodesic", "/maze/goal", "/maze/qmap/layer_0", "/maze/qmap/layer_2",
                 "/metrics/qmap_rank_corr/layer_1"):
        assert path in chunks, sorted(chunks)
    img = _depth_image(chunks["/maze/qmap/layer_1"][-1])
    np.testing.assert_allclose(img, (q[1] - 1).numpy(), equal_nan=True)
    reader = RrdReader(str(tmp_path / "r.rrd"))
    assert reader.recordings()[0].recording_id == "run123"
    assert len(reader.blueprints()) == 1
    out = subprocess.run(["rerun", "rrd", "verify", str(tmp_path / "r.rrd")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_oracle_qmap_matches_the_geodesic_distance():
    agent = OracleAgent(ENV, 3, 5, buffer_states=0)
    _, corr = QMapProbe(ENV.walls, torch.tensor([10.5, 10.5]), ENV.geodesic, per_cell=2)(agent)
    assert corr[1] > 0.98  # layer 1 spans the maze without saturating (layer 2 is flat: 0 everywhere)


@pytest.mark.parametrize("goal", [[1.5, 9.5], None])  # (the default: [10.5, 10.5])
def test_python_m_analysis_qmap_writes_the_maps_the_recording_and_its_goal(goal, tmp_path):
    """``python -m analysis.qmap agent=oracle [goal=...]``'s recipe: qmaps.png, recording.rrd with every layer's
    map and the geodesic one, the goal asked for (or the default one), a rank correlation per layer."""
    from analysis.qmap import qmap_from_config
    from analysis.qmap_probe import default_qmap_goal

    over = ["agent=oracle", "agent.buffer_states=0", "per_cell=2"] + ([f"goal=[{goal[0]},{goal[1]}]"] if goal else [])
    with initialize_config_dir(str(Path(__file__).resolve().parents[1] / "conf"), version_base="1.3"):
        cfg = compose("qmap", overrides=over)
    r = qmap_from_config(cfg, tmp_path)
    assert (tmp_path / "qmaps.png").stat().st_size > 0 and Path(r["rrd"]) == tmp_path / "recording.rrd"
    assert r["goal"] == (goal or default_qmap_goal(ENV).tolist())
    assert len(r["rank_corr"]) == 3 and r["rank_corr"][1] > 0.9
    chunks = _chunks(tmp_path / "recording.rrd")
    assert {"/maze/qmap/layer_0", "/maze/qmap/layer_1", "/maze/qmap/layer_2", "/maze/geodesic"} <= set(chunks)


def test_tree_in_the_recording_is_the_planners_tree(tmp_path):
    agent = OracleAgent(ENV, 3, 5, buffer_states=0)
    rrt = HACRRT(goal_bias=0.3).setup(PlanningContext(agent))
    s, g = torch.tensor([1.5, 1.5]), torch.tensor([9.5, 9.5])
    plan = rrt.solve(s, g, budget=Budget(max_time=None, max_iterations=400), rng=torch.Generator().manual_seed(0))
    data = rrt.planner_data()
    rec = RerunRecorder(tmp_path / "t.rrd", ENV.walls, 3, 5, per_cell=4)
    rec.log_plan(0, s, g, data, plan.waypoints, tree=True)
    rec.log_path(0, torch.stack([s, g]), True)
    rec.close()
    chunks = _chunks(tmp_path / "t.rrd")
    strips = [st for b in chunks["/episodes/0/tree/edges"] for st in b.column("LineStrips2D:strips").to_pylist()]
    assert len(strips) == len(data.edges)  # one new edge per plan_step, none logged twice
    logged = {tuple(np.round(np.array(st[0]).ravel(), 3)) for st in strips}
    xy = rec.xy(data.nodes).astype(np.float64)
    expected = {tuple(np.round(xy[[a, b]].ravel(), 3)) for a, b in data.edges.tolist()}
    assert logged == expected
    for path in ("/episodes/0/plan", "/episodes/0/path", "/episodes/0/start", "/episodes/0/goal", "/episodes/0/tree/nodes"):
        assert path in chunks
    if data.rejected is not None and len(data.rejected):
        assert "/episodes/0/rejected" in chunks


def test_training_with_viz_rerun_streams_qmaps_and_logs_artifacts(conf_dir, tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'm.db'}"
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "viz=rerun", "logger=mlflow", "logger.backend=mlflow", f"logger.tracking_uri={uri}"])
    res = train_from_config(cfg, tmp_path / "run")
    rrd = tmp_path / "run" / "recording.rrd"
    assert rrd.exists() and (tmp_path / "run" / "qmaps.png").exists()
    reader = RrdReader(str(rrd))
    assert reader.recordings()[0].recording_id == res.run_id
    chunks = _chunks(rrd)
    n_evals = len(res.curve)
    rows = sum(b.num_rows for b in chunks["/maze/qmap/layer_0"])
    assert rows == n_evals  # one map per test run
    assert "/metrics/test/success" in chunks
    # the first test episodes' paths at every test run, starting at their test start
    assert sum(b.num_rows for b in chunks["/tests/0/path"]) == n_evals and "/tests/2/path" in chunks
    starts, _ = ENV.sample_pairs(cfg.train.eval_episodes, torch.Generator().manual_seed(cfg.train.eval_seed))
    strip = chunks["/tests/1/path"][-1].column("LineStrips2D:strips").to_pylist()[-1][0]
    assert np.allclose(strip[0], (starts[1].flip(0) * cfg.viz.per_cell).numpy(), atol=1e-4)
    client = MlflowClient(uri)
    names = {a.path for a in client.list_artifacts(res.run_id)}
    assert {"recording.rrd", "qmaps.png"} <= names
    assert len(client.get_metric_history(res.run_id, "qmap/rank_corr_layer_1")) == n_evals


def test_viz_every_maps_the_q_functions_at_every_nth_test_run(conf_dir, tmp_path):
    """``viz.every=2``: the Q-maps at the 1st, 3rd, ... test run; the test success at every one."""
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "viz=rerun", "viz.every=2", "viz.test_episodes=0"])
    res = train_from_config(cfg, tmp_path / "run")
    chunks = _chunks(tmp_path / "run" / "recording.rrd")
    n_evals = len(res.curve)
    assert n_evals >= 3
    assert sum(b.num_rows for b in chunks["/maze/qmap/layer_0"]) == (n_evals + 1) // 2
    assert sum(b.num_rows for b in chunks["/metrics/test/success"]) == n_evals


def test_viz_none_writes_no_recording(conf_dir, tmp_path):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "train.total_steps=1000"])
    train_from_config(cfg, tmp_path / "run")
    assert not (Path(tmp_path) / "run" / "recording.rrd").exists()


def test_viz_episodes_caps_how_many_evaluation_episodes_are_recorded(conf_dir, tmp_path):
    """``viz.episodes=1``: of 2 evaluated episodes only the first one's tree, plan and path are in the recording."""
    from analysis.evaluate_run import evaluate_from_config

    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("evaluate", overrides=["agent=oracle", "planner=rrt", "episodes=2", "viz=rerun", "viz.episodes=1",
                                             "progress=false", "budget.max_time=null", "budget.max_iterations=500", "logger=none"])
    report = evaluate_from_config(cfg, tmp_path / "ev")
    assert len(report["episodes"]["start"]) == 2
    chunks = _chunks(tmp_path / "ev" / "recording.rrd")
    assert {"/episodes/0/tree/edges", "/episodes/0/plan", "/episodes/0/path"} <= set(chunks)
    assert not any(str(c).startswith("/episodes/1/") for c in chunks)


def test_evaluation_with_viz_rerun_records_every_episode(conf_dir, tmp_path):
    from mlflow.tracking import MlflowClient

    from analysis.evaluate_run import evaluate_from_config

    uri = f"sqlite:///{tmp_path / 'm.db'}"
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("evaluate", overrides=["agent=oracle", "planner=rrt", "episodes=2", "viz=rerun", "progress=false",
                                             "budget.max_time=null", "budget.max_iterations=500", "logger=mlflow",
                                             f"logger.tracking_uri={uri}"])
    evaluate_from_config(cfg, tmp_path / "ev")
    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("evaluate_four_rooms").experiment_id])
    assert {a.path for a in client.list_artifacts(run.info.run_id)} == {"evaluation.json", "recording.rrd", "plan_episode0.png"}
    rrd = tmp_path / "ev" / "recording.rrd"
    assert RrdReader(str(rrd)).recordings()[0].recording_id == run.info.run_id
    chunks = _chunks(rrd)
    for e in (0, 1):
        for part in ("tree/edges", "plan", "path"):
            assert f"/episodes/{e}/{part}" in chunks
    assert "/maze/qmap/layer_2" in chunks
    # the Q-maps are static, so they show beside the trees on the plan_step timeline
    assert all(c.is_static for c in RrdReader(str(rrd)).stream() if str(c.entity_path).startswith("/maze/qmap"))


def test_the_default_qmap_goal_is_the_free_cell_farthest_from_the_first():
    """``viz.goal: null`` / ``qmap goal: null``: the centre of the free cell farthest (geodesic) from the first free
    cell: on FourRooms, in another room than the first cell's."""
    from analysis.qmap_probe import default_qmap_goal
    from envs.grid_maze import free_cells

    goal = default_qmap_goal(ENV)
    centres = ENV.from_cells(free_cells(ENV.walls.cpu()).float() + 0.5)
    d = ENV.geodesic(centres[:1].expand_as(centres), centres)
    assert bool((centres == goal).all(-1).any())  # a free cell's centre
    assert float(ENV.geodesic(centres[:1], goal[None])) == float(d[torch.isfinite(d)].max())
    rooms = ENV.room_of(torch.stack([centres[0], goal]))
    assert rooms[0] != rooms[1] and float(d.max()) > 10
