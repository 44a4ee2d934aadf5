from pathlib import Path

from hydra import compose, initialize_config_dir
from mlflow.tracking import MlflowClient

from analysis.train_run import train_from_config

TINY = ["debug=ci", "layers=2", "train.total_steps=600", "train.num_envs=4", "train.learning_starts=200",
        "train.eval_every=300", "train.eval_episodes=4", "agent.batch_size=32", "logger=mlflow", "logger.backend=mlflow"]


def test_mlflow_run_has_params_metrics_and_checkpoints_and_resumes(conf_dir, tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg = compose("train", overrides=[*TINY, f"logger.tracking_uri={uri}"])
    res = train_from_config(cfg, tmp_path / "out")
    client = MlflowClient(uri)
    run = client.get_run(res.run_id)
    assert run.info.status == "FINISHED"
    assert client.get_experiment(run.info.experiment_id).name == "four_rooms"
    assert run.data.params["layers"] == "2" and run.data.params["agent.H"] == "5"
    for m in ("test/success", "layer0/critic_loss", "layer1/q_mean", "perf/env_steps_per_s", "perf/collect_wait_s", "perf/wall_time"):
        assert m in run.data.metrics, m
    assert len(client.get_metric_history(res.run_id, "test/success")) >= 2
    arts = {a.path for a in client.list_artifacts(res.run_id, "checkpoints")}
    assert {"checkpoints/last.pt", "checkpoints/best.pt"} <= arts
    assert "config.yaml" in {a.path for a in client.list_artifacts(res.run_id)}
    # train.resume=<run id> fetches the run's checkpoint and continues the same run
    with initialize_config_dir(conf_dir, version_base="1.3"):
        cfg2 = compose("train", overrides=[*TINY, f"logger.tracking_uri={uri}", f"train.resume={res.run_id}",
                                           "train.total_steps=900"])
    res2 = train_from_config(cfg2, tmp_path / "out2")
    assert res2.run_id == res.run_id and res2.env_steps > res.env_steps
    hist = client.get_metric_history(res.run_id, "test/success")
    assert max(m.step for m in hist) == res2.env_steps or max(m.step for m in hist) > res.env_steps


def test_with_no_uri_the_store_is_the_project_root_s_mlflow_db_wherever_the_run_starts(tmp_path, monkeypatch):
    """``logger.tracking_uri: null``: ``sqlite:///<project root>/mlflow.db``, an absolute path, so a run started
    from another folder (Hydra jobs, scripts in ``bench/``) logs to the same store the README's ``mlflow ui`` shows."""
    import analysis.tracking as tracking
    from analysis.tracking import MlflowTracker, default_tracking_uri

    root = Path(__file__).resolve().parents[1]
    assert default_tracking_uri() == f"sqlite:///{root / 'mlflow.db'}" and Path(default_tracking_uri()[10:]).is_absolute()
    monkeypatch.setattr(tracking, "PROJECT_ROOT", tmp_path / "project")  # (not the real store)
    (tmp_path / "project").mkdir()
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    tracker = MlflowTracker("four_rooms", params={"seed": 0})
    tracker.close()
    assert tracker.uri == f"sqlite:///{tmp_path / 'project' / 'mlflow.db'}"
    assert (tmp_path / "project" / "mlflow.db").is_file() and not list((tmp_path / "elsewhere").iterdir())
    client = MlflowClient(tracker.uri)
    runs = client.search_runs([client.get_experiment_by_name("four_rooms").experiment_id])
    assert [r.info.run_id for r in runs] == [tracker.run_id] and runs[0].info.status == "FINISHED"
