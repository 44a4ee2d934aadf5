"""Hydra multiruns tracked in MLflow: parent and child runs, failed jobs, the sweep table and figure."""

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.utils import get_class
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]


def _multirun(script, args, tmp_path, name, rc=0, launcher=("hydra.launcher.n_jobs=2",)):
    uri = f"sqlite:///{tmp_path / (name + '.db')}"
    sweep_dir = tmp_path / name
    cmd = [sys.executable, script, "-m", *args, *launcher, f"logger.tracking_uri={uri}", f"hydra.sweep.dir={sweep_dir}"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == rc, out.stdout[-3000:] + out.stderr[-3000:]  # 1: a job failed
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    parent_id = (sweep_dir / "mlflow_parent_run.txt").read_text().strip()
    parent = client.get_run(parent_id)
    children = client.search_runs([parent.info.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{parent_id}'")
    return client, parent, children, sweep_dir, out.stdout


@pytest.fixture(scope="module")
def eval_sweep(tmp_path_factory):
    # 3 x 2 = 6 jobs, 2 at a time; interp_dist=-1 is a bad value, so 2 of the jobs fail
    args = ["agent=oracle", "planner=rrt", "planner.thresholds=3.0,4.5", "planner.interp_dist=0.5,1.0,-1.0", "episodes=2",
            "budget.max_time=null", "budget.max_iterations=300", "progress=false"]
    return _multirun("evaluate.py", args, tmp_path_factory.mktemp("sweep"), "eval", rc=1)


def test_multirun_makes_a_parent_run_with_a_child_per_job(eval_sweep):
    client, parent, children, sweep_dir, _ = eval_sweep
    assert parent.data.tags["kind"] == "sweep"
    assert len(children) == 6
    ok = [c for c in children if c.info.status == "FINISHED"]
    assert len(ok) == 4
    for c in children:
        assert "planner.thresholds" in c.info.run_name and "planner.interp_dist" in c.info.run_name
        assert c.data.tags["sweep.planner.thresholds"] in ("3.0", "4.5")
        assert c.data.params["sweep.planner.interp_dist"] == c.data.tags["sweep.planner.interp_dist"]  # params too
    for c in ok:
        assert c.data.metrics["success_rate"] == 1.0
    md = (sweep_dir / "sweep_table.md").read_text()
    assert md.count("| FINISHED |") == 4 and md.count("| FAILED |") == 2
    assert (sweep_dir / "sweep_heatmap.png").stat().st_size > 1000
    names = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"sweep_table.md", "sweep_heatmap.png", "comparison.md", "success_by_distance.png"} <= names


def test_a_failing_job_is_marked_failed_and_the_others_complete(eval_sweep):
    client, parent, children, sweep_dir, stdout = eval_sweep
    failed = [c for c in children if c.info.status == "FAILED"]
    assert len(failed) == 2 and all(c.data.tags["sweep.planner.interp_dist"] == "-1.0" for c in failed)
    assert parent.info.status == "FAILED"  # the sweep as a whole says so
    assert len(list(sweep_dir.glob("*/FAILED.txt"))) == 2
    assert "interp_dist must be > 0" in next(sweep_dir.glob("*/FAILED.txt")).read_text()
    assert len(list(sweep_dir.glob("*/evaluation.json"))) == 4  # the others wrote their reports


def test_training_sweep_aggregates_learning_curves(tmp_path):
    args = ["debug=ci", "seed=0,1", "train.total_steps=2000", "logger=mlflow", "logger.backend=mlflow"]
    client, parent, children, sweep_dir, _ = _multirun("train.py", args, tmp_path, "train")
    assert len(children) == 2 and all(c.info.status == "FINISHED" for c in children)
    assert parent.info.status == "FINISHED"
    assert (sweep_dir / "sweep_curves.png").exists()
    assert "| 0 |" in (sweep_dir / "sweep_table.md").read_text()


def test_a_training_job_with_a_bad_value_gets_a_failed_run_and_the_sweep_exits_1(tmp_path):
    """layers=0 fails in the config check, before the job's tracker exists: a FAILED child run is made for it."""
    args = ["debug=ci", "layers=2,0", "train.total_steps=800", "logger=mlflow", "logger.backend=mlflow"]
    client, parent, children, sweep_dir, _ = _multirun("train.py", args, tmp_path, "train", rc=1)
    status = {c.data.tags["sweep.layers"]: c.info.status for c in children}
    assert status == {"2": "FINISHED", "0": "FAILED"}
    bad = next(c for c in children if c.data.tags["sweep.layers"] == "0")
    assert "layers must be an integer >= 1" in bad.data.tags["error"]
    assert parent.info.status == "FAILED"
    md = (sweep_dir / "sweep_table.md").read_text()
    assert md.count("| FAILED |") == 1 and md.count("| FINISHED |") == 1


LAUNCHERS = {  # hydra/launcher=... as a user runs it on one machine: the jobs really run
    "submitit_local": ("submitit", ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10"]),
    "ray": ("ray", ["hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
                    "+hydra.launcher.ray.init.include_dashboard=false"]),
}


@pytest.mark.parametrize("launcher", sorted(LAUNCHERS))
def test_a_training_sweep_runs_under_the_launcher_with_child_runs_in_mlflow(launcher, tmp_path):
    package, args = LAUNCHERS[launcher]
    pytest.importorskip(package, reason=f"hydra/launcher={launcher} needs {package} (pip install -e '.[cluster]')")
    train = ["debug=ci", "seed=0,1", "train.total_steps=1000", "logger=mlflow", "logger.backend=mlflow"]
    client, parent, children, sweep_dir, out = _multirun("train.py", train, tmp_path, launcher, launcher=args)
    assert sorted(c.data.tags["sweep.seed"] for c in children) == ["0", "1"]
    assert all(c.info.status == "FINISHED" for c in children) and parent.info.status == "FINISHED"
    for c in children:  # each job trained, tested and checkpointed in its own folder
        assert c.data.metrics["test/success"] >= 0
        assert (sweep_dir / c.data.tags["sweep.seed"] / "checkpoints" / "last.pt").exists()
    assert "| 0 |" in (sweep_dir / "sweep_table.md").read_text()


@pytest.mark.parametrize("config", ["train", "evaluate"])
@pytest.mark.parametrize("launcher", ["submitit_slurm", "submitit_local", "ray", "joblib"])
def test_launcher_configs_compose_and_build(config, launcher):
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config, overrides=[f"hydra/launcher={launcher}"], return_hydra_config=True)
    target = cfg.hydra.launcher._target_
    assert launcher.split("_")[0] in target.lower()
    params = {k: v for k, v in OmegaConf.to_container(cfg.hydra.launcher, resolve=False).items() if k != "_target_"}
    get_class(target)(**params)  # the launcher accepts its configuration (running it needs a cluster)


def test_experiment_recipes_compose():
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        c = compose("evaluate", overrides=["+experiment=eval_rrt_threshold_interp"], return_hydra_config=True)
        assert (c.planner.label, c.planner.node_layer, c.episodes) == ("rrt_fine", 1, 50)  # layer 1 interpolates
        assert c.hydra.sweeper.params["planner.thresholds"] == "2.0,3.0,4.0,4.5"
        c = compose("evaluate", overrides=["+experiment=eval_paper_comparison"], return_hydra_config=True)
        assert c.hydra.sweeper.params["planner"] == "vanilla,rrt,prm"
        c = compose("train", overrides=["+experiment=train_seeds_layers"], return_hydra_config=True)
        assert c.hydra.sweeper.params["layers"] == "2,3"


def _fake_sweep(tmp_path, axes: dict[str, list[str]]):
    """A parent run and one finished child per setting, tagged as a multirun tags them, with evaluation metrics."""
    import itertools

    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'sweep.db'}"
    client = MlflowClient(uri)
    exp = client.create_experiment("sweep")
    parent = client.create_run(exp, tags={"kind": "sweep"}).info.run_id
    for k, combo in enumerate(itertools.product(*axes.values())):
        tags = {"mlflow.parentRunId": parent, "sweep.episodes": "2", **{f"sweep.{a}": v for a, v in zip(axes, combo)}}
        run = client.create_run(exp, tags=tags, run_name=f"job{k}").info.run_id
        for m, v in (("success_rate", 0.5 + 0.1 * k), ("success_ci95_low", 0.1 * k), ("success_ci95_high", 0.9),
                     ("plan_time_median_s", 0.01), ("path_length_ratio_median", 1.25)):
            client.log_metric(run, m, v)
        client.set_terminated(run)
    return uri, parent


@pytest.mark.parametrize("axes, heatmap", [({"planner.thresholds": ["2.0", "3.0", "4.0"]}, False),
                                           ({"planner.thresholds": ["2.0", "3.0"], "planner.interp_dist": ["0.5", "1.0"]}, True)])
def test_the_sweep_table_holds_each_setting_s_figures_and_the_figure_fits_the_axes(axes, heatmap, tmp_path, monkeypatch):
    """``sweep_table.md``: a row per job with success, its interval, planning time and path ratio; the values every
    job shares in one line; a line plot over one swept axis, a heatmap over two. ``python -m analysis.sweep <dir>``
    writes them again."""
    import matplotlib.axes

    from analysis import sweep

    uri, parent = _fake_sweep(tmp_path, axes)
    shown = []
    imshow = matplotlib.axes.Axes.imshow
    monkeypatch.setattr(matplotlib.axes.Axes, "imshow", lambda self, *a, **kw: shown.append(1) or imshow(self, *a, **kw))
    s = sweep.summarize_sweep(parent, tmp_path / "out", uri)
    md = (tmp_path / "out" / "sweep_table.md").read_text()
    assert md.startswith("Same in every job: `episodes=2`")
    head = next(line for line in md.splitlines() if line.startswith("| planner."))
    for col in ("status", "success", "ci low", "ci high", "plan time median (s)", "path / geodesic"):
        assert f"| {col} |" in head
    rows = [line for line in md.splitlines() if "| FINISHED |" in line]
    assert len(rows) == s["jobs"] == math.prod(len(v) for v in axes.values())
    assert "| 0.5 | 0 | 0.9 | 0.01 |" in rows[0] and "| 1.25 |" in rows[0]
    assert bool(shown) == heatmap and s["figure"].name == "sweep_heatmap.png" and s["figure"].stat().st_size > 1000
    (tmp_path / "out" / "sweep_table.md").unlink()
    (tmp_path / "out" / sweep.PARENT_FILE).write_text(parent)
    monkeypatch.setattr(sys, "argv", ["sweep", str(tmp_path / "out"), "--tracking-uri", uri])
    sweep.main()
    assert (tmp_path / "out" / "sweep_table.md").read_text() == md


@pytest.mark.parametrize("recipe", sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml")))
def test_every_experiment_recipe_composes_and_each_swept_planner_composes_with_it(recipe):
    """Each ``conf/experiment`` recipe composes with the entry point its name says (``train_*`` / ``four_rooms_*``:
    train.py, ``eval_*``: evaluate.py), and every planner its sweep names composes on top of it."""
    config = "evaluate" if recipe.startswith("eval_") else "train"
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        c = compose(config, overrides=[f"+experiment={recipe}"], return_hydra_config=True)
        params = dict(c.hydra.sweeper.params or {})
        for name in str(params["planner"]).split(",") if "planner" in params else []:
            p = compose(config, overrides=[f"+experiment={recipe}", f"planner={name}"]).planner
            assert p.get("label", p.name) == name, (recipe, name)
    if recipe == "four_rooms_55":
        assert (c.env.resize_factor, c.agent.H, c.train.num_envs) == (5, 7, 8)
    if recipe == "eval_ant_comparison":
        assert params["planner"] == "vanilla,rrt_paper,rrt,rrt_top,prm,prm_top"
        assert (c.execute.replan, c.budget.max_time, c.episodes, c.pairs, c.pair_seed) == (True, 0.1, 100, "cross_room", 777)
