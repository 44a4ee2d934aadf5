"""evaluate.py end to end: configs compose, reports and MLflow runs hold what the comparison needs."""

import json

import pytest
from hydra import compose, initialize_config_dir

from analysis.compare import load_reports, plot_success_by_distance, table
from analysis.evaluate_run import EvalConfigError, evaluate_from_config
from analysis.train_run import train_from_config
from hac.errors import ConfigError

SMALL = {"prm": ["planner.n_nodes=120", "planner.max_dist=4.0"], "rrt": ["budget.max_time=null", "budget.max_iterations=2000"],
         "vanilla": [], "rrt_connect": ["budget.max_time=null", "budget.max_iterations=2000"],
         "rrt_fine": ["budget.max_time=null", "budget.max_iterations=2000"]}


def _cfg(conf_dir, *overrides):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        return compose("evaluate", overrides=["logger=none", "episodes=3", "progress=false", *overrides])


@pytest.fixture(scope="module")
def oracle_reports(tmp_path_factory):
    from pathlib import Path

    conf_dir = str(Path(__file__).resolve().parents[1] / "conf")
    out = tmp_path_factory.mktemp("eval")
    reports = {}
    for name in ("vanilla", "rrt", "prm", "rrt_connect", "rrt_fine"):
        cfg = _cfg(conf_dir, "agent=oracle", f"planner={name}", *SMALL[name])
        reports[name] = evaluate_from_config(cfg, out / name)
    return out, reports


def test_every_planner_evaluates_the_same_pairs_with_the_oracle(oracle_reports):
    out, reports = oracle_reports
    starts = {name: r["episodes"]["start"] for name, r in reports.items()}
    assert starts["vanilla"] == starts["rrt"] == starts["prm"] == starts["rrt_connect"] == starts["rrt_fine"]
    for name, r in reports.items():
        s = r["summary"]
        assert s["success_rate"] == 1.0, name
        assert s["episodes"] == 3 and len(r["episodes"]["waypoints"]) == 3
        # planner=rrt's nodes are the top layer's hops (up to H^2 cells): a detour toward a random goal is a whole hop
        assert 0.8 < s["path_length_ratio_median"] < (3.0 if name == "rrt" else 2.0), name
        assert sum(b["episodes"] for b in s["success_by_distance"]) == 3
        saved = json.loads((out / name / "evaluation.json").read_text())
        assert saved["summary"]["success_rate"] == 1.0
    assert reports["vanilla"]["summary"]["q_evals_per_plan"] == 0
    assert reports["rrt"]["summary"]["q_evals_per_plan"] > 0


def test_the_roadmap_is_built_before_the_queries_outside_their_budget(conf_dir, tmp_path):
    """``prepare`` builds the PRM's roadmap outside any solve's budget and is reported as ``setup_time_s``: with
    a budget of 2 iterations (of 10 distance rows each) a roadmap built inside the solves would leave every
    plan FAILED; here every plan is made."""
    r = evaluate_from_config(_cfg(conf_dir, "agent=oracle", "planner=prm", "planner.n_nodes=120", "planner.sparsify=null",
                                  "planner.pairs_per_iteration=10", "budget.max_time=null", "budget.max_iterations=2"),
                             tmp_path / "prm")
    s = r["summary"]
    assert "failed" not in s["status"] and s["success_rate"] == 1.0 and s["setup_time_s"] > 0
    assert evaluate_from_config(_cfg(conf_dir, "agent=oracle", "planner=vanilla"), tmp_path / "v")["summary"]["setup_time_s"] == 0.0


def test_comparison_table_and_plot(oracle_reports, tmp_path):
    out, _ = oracle_reports
    reports = load_reports([out])
    md = table(reports)
    assert md.count("\n") == 2 + 5
    assert "| rrt | oracle | 3 | 1.00" in md
    png = plot_success_by_distance(reports, tmp_path / "s.png")
    assert png.stat().st_size > 1000


def test_mlflow_run_per_planner(conf_dir, tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'm.db'}"
    cfg = _cfg(conf_dir, "agent=oracle", "planner=vanilla", "logger=mlflow", f"logger.tracking_uri={uri}")
    evaluate_from_config(cfg, tmp_path / "run")
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("evaluate_four_rooms")
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.tags["planner"] == "vanilla" and run.data.tags["checkpoint"] == "oracle"
    assert run.data.metrics["success_rate"] == 1.0
    assert [a.path for a in client.list_artifacts(run.info.run_id)] == ["evaluation.json"]


def test_out_writes_the_report_there_and_label_names_the_run_the_report_and_the_table_row(conf_dir, tmp_path):
    """``out=<path>``: the JSON report goes there instead of ``<run dir>/evaluation.json``; ``label=<name>``: the name
    the report, the MLflow run and the comparison table show (else the planner config's label)."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'm.db'}"
    out = tmp_path / "reports" / "mine.json"
    cfg = _cfg(conf_dir, "agent=oracle", "planner=vanilla", f"out={out}", "label=mine", "logger=mlflow",
               f"logger.tracking_uri={uri}")
    report = evaluate_from_config(cfg, tmp_path / "run")
    assert out.is_file() and not (tmp_path / "run" / "evaluation.json").exists()
    assert json.loads(out.read_text())["label"] == report["label"] == "mine"
    client = MlflowClient(uri)
    (run,) = client.search_runs([client.get_experiment_by_name("evaluate_four_rooms").experiment_id])
    assert run.info.run_name == "mine"
    assert "| mine |" in table([report])
    plain = evaluate_from_config(_cfg(conf_dir, "agent=oracle", "planner=vanilla"), tmp_path / "plain")
    assert plain["label"] == "vanilla" and (tmp_path / "plain" / "evaluation.json").is_file()


def test_an_evaluation_with_an_iteration_budget_is_the_same_in_any_run_and_the_seed_changes_it(conf_dir, tmp_path):
    """``budget.max_time=null budget.max_iterations=N``: no wall clock decides anything, so the same config gives
    the same plans, walks and outcomes in any sitting (all but the times); another ``seed`` draws other trees."""
    keep = ("start", "goal", "success", "steps", "path_length", "plan_length", "q_evals", "status", "outcome", "replans",
            "walked", "waypoints")
    over = ["agent=oracle", "planner=rrt", "episodes=4", "budget.max_time=null", "budget.max_iterations=300"]
    a, b = (evaluate_from_config(_cfg(conf_dir, *over), tmp_path / name)["episodes"] for name in ("a", "b"))
    assert {k: a[k] for k in keep} == {k: b[k] for k in keep}
    c = evaluate_from_config(_cfg(conf_dir, *over, "seed=1"), tmp_path / "c")["episodes"]
    assert c["start"] == a["start"] and c["waypoints"] != a["waypoints"]


def test_trained_checkpoint_evaluates(conf_dir, tmp_path):
    with initialize_config_dir(conf_dir, version_base="1.3"):
        tcfg = compose("train", overrides=["debug=ci", "env=two_rooms", "layers=2", "train.save_buffers=true"])
    res = train_from_config(tcfg, tmp_path / "train")
    ckpt = str(res.last_checkpoint)
    for name in ("vanilla", "rrt", "prm"):
        cfg = _cfg(conf_dir, f"checkpoint={ckpt}", f"planner={name}", "pairs=uniform", "budget.max_time=0.2",
                   *(SMALL[name] if name == "prm" else []))
        r = evaluate_from_config(cfg, tmp_path / name)
        assert r["agent"] == ckpt and r["layers"] == 2 and r["env"] == "point_maze"
        ep, summ = r["episodes"], r["summary"]
        assert summ["episodes"] == len(ep["success"]) == cfg.episodes
        assert summ["success_rate"] == sum(ep["success"]) / len(ep["success"])
        assert sum(summ["outcomes"].values()) == cfg.episodes
        assert summ["outcomes"]["reached"] == sum(ep["success"])  # every success is a "reached" outcome


def test_bad_evaluation_configs_say_what_to_change(conf_dir, tmp_path):
    with pytest.raises(EvalConfigError, match="give checkpoint="):
        evaluate_from_config(_cfg(conf_dir), tmp_path)
    with pytest.raises(EvalConfigError, match="needs no checkpoint"):
        evaluate_from_config(_cfg(conf_dir, "agent=oracle", "checkpoint=x.pt"), tmp_path)
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        evaluate_from_config(_cfg(conf_dir, "checkpoint=missing/x.pt"), tmp_path)
    with pytest.raises(ConfigError, match="pairs="):
        evaluate_from_config(_cfg(conf_dir, "agent=oracle", "pairs=diagonal"), tmp_path)
    with pytest.raises(ConfigError, match="episodes must be"):
        evaluate_from_config(_cfg(conf_dir, "agent=oracle", "episodes=0"), tmp_path)


def test_checkpoint_by_mlflow_run_id_and_multirun_comparison_callback(conf_dir, tmp_path):
    from mlflow.tracking import MlflowClient
    from omegaconf import OmegaConf

    from analysis.compare import CompareCallback

    uri = f"sqlite:///{tmp_path / 'm.db'}"
    with initialize_config_dir(conf_dir, version_base="1.3"):
        tcfg = compose("train", overrides=["debug=ci", "env=two_rooms", "layers=2", "logger=mlflow", "logger.backend=mlflow",
                                           f"logger.tracking_uri={uri}"])
    run_id = train_from_config(tcfg, tmp_path / "train").run_id
    sweep = tmp_path / "sweep"
    for j, name in enumerate(("vanilla", "rrt")):
        cfg = _cfg(conf_dir, f"checkpoint={run_id}", f"planner={name}", "pairs=uniform", "budget.max_time=0.2",
                   "logger=mlflow", f"logger.tracking_uri={uri}")
        r = evaluate_from_config(cfg, sweep / f"{j}_{name}")
        assert r["agent"] == run_id
    cb_cfg = OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)}},
                               "logger": {"backend": "mlflow", "tracking_uri": uri, "experiment": None}})
    CompareCallback().on_multirun_end(cb_cfg)
    assert (sweep / "comparison.md").read_text().count("| vanilla |") == 1
    assert (sweep / "success_by_distance.png").exists()
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("evaluate_point_maze")
    runs = client.search_runs([exp.experiment_id])
    assert sorted(r.data.tags.get("planner", r.info.run_name) for r in runs) == ["comparison", "rrt", "vanilla"]
    comp = next(r for r in runs if r.info.run_name == "comparison")
    assert sorted(a.path for a in client.list_artifacts(comp.info.run_id)) == ["comparison.md", "success_by_distance.png"]


def test_the_execute_keys_reach_the_executor(conf_dir, tmp_path, monkeypatch):
    """Each ``execute.*`` value of the config is what the executor runs with (a key read wrong, or its
    ``.get`` default taken, would pass every executor test, which call ``execute`` directly), and
    ``execute.max_steps`` caps the episodes."""
    import analysis.evaluate_run as er

    seen = {}

    def recording(*args, **kwargs):
        seen.update(kwargs)
        return real(*args, **kwargs)

    real = er.execute
    monkeypatch.setattr(er, "execute", recording)
    r = evaluate_from_config(_cfg(conf_dir, "agent=oracle", "planner=vanilla", "episodes=2", "execute.max_steps=3",
                                  "execute.waypoint_steps=3", "execute.max_replans=1", "execute.stuck_window=4",
                                  "execute.stuck_radius=0.7", "execute.reset_on_waypoint=false", "execute.fallback=true",
                                  "execute.handbacks=2", "execute.replan=true"), tmp_path / "x")
    want = {"max_steps": 3, "waypoint_steps": 3, "max_replans": 1, "stuck_window": 4, "stuck_radius": 0.7,
            "reset_on_waypoint": False, "fallback": True, "handbacks": 2, "replan": True}
    assert {k: seen[k] for k in want} == want
    assert max(r["episodes"]["steps"]) <= 3 and r["summary"]["success_rate"] < 1.0
    seen.clear()
    d = evaluate_from_config(_cfg(conf_dir, "agent=oracle", "planner=vanilla", "episodes=2"), tmp_path / "d")
    assert max(d["episodes"]["steps"]) > 3 and d["summary"]["success_rate"] == 1.0  # the same pairs need more than 3
    assert seen["max_steps"] == 5 ** 3 and seen["reset_on_waypoint"] is True and seen["fallback"] is False  # the defaults
