"""The catalogue of bad inputs: each one ends with a single line that says what to change, exit
status 2 and no traceback, as ``train.py`` / ``evaluate.py`` run it (``analysis.sweep_tracking.run_job``
with the entry point's quick check first)."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from analysis.sweep_tracking import run_job
from hac.config import validate, validate_evaluation

ROOT = Path(__file__).resolve().parents[1]
NO_CUDA = not torch.cuda.is_available()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Files a user might give by mistake, and a real checkpoint of a 2-layer point-maze run."""
    from analysis.train_run import train_from_config

    d = tmp_path_factory.mktemp("bad")
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "layers=2", "train.total_steps=300", "train.num_envs=2",
                                          "train.learning_starts=100", "train.eval_episodes=2"])
    ckpt = train_from_config(cfg, d / "run").last_checkpoint
    (d / "notes.pt").write_text("my notes, not a checkpoint\n")
    data = ckpt.read_bytes()
    (d / "cut.pt").write_bytes(data[: len(data) // 2])
    (d / "junk.db").write_text("this is not a database\n" * 50)
    torch.save({"weights": torch.zeros(3)}, d / "foreign.pt")
    return {"ckpt": str(ckpt), "text": str(d / "notes.pt"), "cut": str(d / "cut.pt"), "junk_db": str(d / "junk.db"),
            "foreign": str(d / "foreign.pt"), "dir": d}


TRAIN = [  # overrides, what the message must say
    (["layers=0"], "layers must be an integer >= 1, got 0"),
    (["layers=abc"], "layers must be an integer >= 1, got 'abc'"),
    (["seed=x"], "seed must be an integer"),
    (["device=tpu"], "device must be cpu or cuda"),
    pytest.param(["device=cuda"], "CUDA is not available here: use device=cpu",
                 marks=pytest.mark.skipif(not NO_CUDA, reason="CUDA is available")),
    (["num_threads=0"], "num_threads must be >= 1"),
    (["env.name=nope"], "unknown env.name 'nope'"),
    (["env.map=[111,101,111]"], "quote every row"),
    (["env.map=['010','111','000']"], "free space is not connected"),
    (["env.map=['00','000']"], "all rows must be equally long"),
    (["env.map=['0x0']"], "use '0' or '.' (free), '1' or '#' (wall)"),
    (["env.goal_threshold=0"], "env.goal_threshold must be > 0"),
    (["+env.wall_height=3"], "env.wall_height is not a setting of PointMazeEnv: drop it"),
    (["env=ant", "layers=2", "env.subgoal_height=[0.8,0.3]"], "subgoal_height must be"),
    (["env.resize_factor=0"], "env.resize_factor must be an integer >= 1"),
    (["agent.H=0"], "agent.H must be an integer >= 1"),
    (["train.lr_decay=[1000,500,0.1]"], "train.lr_decay must be null or [start, end, factor] with 0 <= start < end"),
    (["train.lr_decay=0.1"], "train.lr_decay must be null or [start, end, factor]"),
    (["agent=oracle"], "agent=oracle is not trained: it is for evaluate.py"),
    (["agent.algo=sacc"], "agent.algo must be one of"),
    (["agent.critic=quantile"], "agent.critic must be one of"),
    (["agent.critic_loss=huber"], "agent.critic_loss must be one of"),
    (["agent.critic=distributional", "agent.actor_objective=q", "agent.critic_loss=bce"],
     "agent.critic_loss applies to the sigmoid critic"),
    (["agent.critic=distributional"], "set agent.actor_objective=q"),
    (["agent.update_dtype=float16"], "agent.update_dtype must be one of float32, bfloat16"),
    (["agent=sac", "agent.alpha_init=0"], "agent.alpha_init must be a number > 0"),
    (["agent=sac", "agent.alpha_init=null"], "agent.alpha_init must be a number > 0"),
    (["agent=sac", "agent.target_entropy=high"], "agent.target_entropy must be null"),
    (["agent.algo=sac"], "set agent.actor_objective=q"),
    (["agent=sac", "agent.target_tau=null"], "agent.algo=sac bootstraps from target critics"),
    (["agent.gamma=1.5"], "agent.gamma must be in (0, 1]"),
    (["agent.exploration.random_prob=2"], "is a probability: give a value in [0, 1]"),
    (["layers=3", "agent.exploration.random_prob=[0.1,0.2]"], "or a list of 3 such values (one per layer, layer 0 first)"),
    (["layers=2", "agent.exploration.noise=[0.1,-1]"], "agent.exploration.noise must be >= 0, or a list of 2"),
    (["agent.hindsight_goals.strategy=nope"], "agent.hindsight_goals.strategy must be one of"),
    (["train.total_steps=0"], "train.total_steps must be an integer >= 1"),
    (["train.collector=gpu"], "train.collector must be sync, async or ray"),
    (["train.evaluator=x"], "train.evaluator must be inline or async"),
    (["layers=3", "train.updates_per_batch=[1,2]"], "a list of 3 of them (one per layer)"),
    (["train.collector=sync", "train.collector_workers=2"], "needs train.collector=async"),
    (["train.collector=ray", "train.ray.cpus_per_worker=0"], "train.ray.cpus_per_worker must be a number > 0"),
    (["train.collector=ray", "train.ray.num_cpus=0"], "train.ray.num_cpus must be null"),
    (["train.collector=ray", "train.ray.address=''"], "train.ray.address must be null"),
    (["train.stop_success=1.5"], "train.stop_success must be null or in (0, 1]"),
    (["logger.backend=wandb"], "logger.backend must be mlflow or none"),
    (["train.resume=/no/such/last.pt"], "no such checkpoint file"),
    (["train.resume={text}"], "is not a readable checkpoint"),
    (["train.resume={cut}"], "it may be truncated"),
    (["train.resume={foreign}"], "not a checkpoint of this project"),
    (["layers=3", "train.resume={ckpt}"], "a checkpoint of another setup (layers=2 there, 3 here"),
    (["env=ant", "layers=2", "train.resume={ckpt}"], "env.name='four_rooms' there, 'ant' here"),
    (["layers=2", "agent.hidden=32", "train.resume={ckpt}"], "agent.hidden=64 there, 32 here"),
    (["layers=2", "agent.n_critics=1", "train.resume={ckpt}"], "agent.n_critics=2 there, 1 here"),
    (["layers=2", "agent.fourier_freqs=[1,2]", "train.resume={ckpt}"], "agent.fourier_freqs differs"),
    (["logger.backend=mlflow", "logger.tracking_uri=sqlite:///{junk_db}"], "cannot be opened"),
    (["logger.backend=mlflow", "logger.tracking_uri=sqlite:///{dir}/fresh.db", "train.resume=0123456789abcdef"],
     "is neither a checkpoint file nor a run"),
]

EVALUATE = [
    (["agent=oracle", "episodes=0"], "episodes must be an integer >= 1"),
    (["agent=oracle", "pairs=diagonal"], "pairs='diagonal' is unknown"),
    (["agent=oracle", "planner.name=astar"], "planner='astar' is unknown"),
    (["agent=oracle", "execute.max_steps=0"], "execute.max_steps must be null or an integer >= 1"),
    (["agent=oracle", "execute.stuck_radius=-1"], "execute.stuck_radius must be null or > 0"),
    (["agent=oracle", "execute.fallback=sometimes"], "execute.fallback must be true or false"),
    (["agent=oracle", "execute.handbacks=-1"], "execute.handbacks must be an integer >= 0"),
    (["agent=oracle", "execute.handbacks=2"], "set execute.fallback=true too"),
    (["agent=oracle", "planner=prm", "planner.ensemble_reduce=qfoo"], "planner.ensemble_reduce must be mean, min or q<level>"),
    (["agent=oracle", "budget.max_time=null", "budget.max_iterations=null"], "needs budget.max_time or budget.max_iterations"),
    (["agent=oracle", "layers=abc"], "layers must be an integer >= 1, got 'abc'"),
    pytest.param(["agent=oracle", "device=cuda"], "CUDA is not available here",
                 marks=pytest.mark.skipif(not NO_CUDA, reason="CUDA is available")),
    (["agent=oracle", "planner=rrt", "planner.interp_dist=-1"], "planner=rrt: interp_dist must be > 0"),
    (["agent=oracle", "planner=rrt", "planner.support_radius=0"], "planner=rrt: support_radius must be > 0"),
    (["agent=oracle", "planner=rrt", "planner.execute_layer=0"], "planner=rrt: execute_layer=0 would walk hops of node_layer=2"),
    (["agent=oracle", "planner=rrt", "planner.rewire=true"], "planner=rrt: rewire (RRT*) checks edges with layer 0"),
    (["agent=oracle", "planner=prm", "planner.n_nodes=1"], "planner=prm: n_nodes must be >= 2"),
    (["agent=oracle", "planner=prm", "planner.sparsify=9"], "planner=prm: sparsify must be null or in"),
    (["agent=oracle", "planner=prm", "planner.layer=lowest"], "planner=prm: prm layer must be a layer index or 'auto'"),
    (["agent=oracle", "planner=prm", "planner.connected=0"], "planner=prm: connected must be in (0, 1]"),
    (["agent=oracle", "planner=rrt", "execute.replan=maybe"], "execute.replan must be true or false"),
    (["agent=oracle", "env.map=['010','111','000']"], "free space is not connected"),
    (["agent=oracle", "env=ant"], "has no gait for env=ant"),
    (["agent=oracle", "checkpoint=x.pt"], "needs no checkpoint"),
    (["agent.kind=magic"], "agent.kind must be one of"),
    (["checkpoint=null"], "give checkpoint=<file or MLflow run id>"),
    (["checkpoint=missing/x.pt"], "no such checkpoint file"),
    (["checkpoint={text}", "logger=none"], "is not a readable checkpoint"),
    (["agent=oracle", "buckets=[10,5]"], "buckets must be >= 2 increasing distance edges"),
    (["checkpoint={ckpt}", "planner=prm", "logger=none"], "planner=prm: layer 0's replay buffer holds 0 transitions"),
    (["checkpoint={ckpt}", "planner=prm", "planner.layer=1", "logger=none"], "train first, with train.save_buffers=true"),
    (["checkpoint={ckpt}", "planner=rrt", "planner.ensemble_reduce=q0.9", "logger=none"],
     "planner=rrt: a quantile distance ('q0.9') needs a distributional critic"),
    (["checkpoint={ckpt}", "planner=rrt_l1", "logger=none"], "train.save_buffers=true"),
]


def _run(files, config, overrides, tmp_path, capsys):
    from analysis.evaluate_run import evaluate_from_config
    from analysis.train_run import train_from_config

    overrides = [o.format(**files) for o in overrides]
    base = ["debug=ci"] if config == "train" else ["logger=none", "progress=false", "episodes=2"]
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config, overrides=[*base, *overrides])
    fn, check = (train_from_config, validate) if config == "train" else (evaluate_from_config, validate_evaluation)
    with pytest.raises(SystemExit) as stop:
        run_job(fn, cfg, tmp_path / "out", check=check)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("note:")]
    return stop.value.code, lines, err


def _says_only(files, config, overrides, message, tmp_path, capsys) -> None:
    code, lines, err = _run(files, config, overrides, tmp_path, capsys)
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), err
    assert message in lines[0] and "Traceback" not in err


@pytest.mark.parametrize("overrides, message", TRAIN)
def test_training_input(files, overrides, message, tmp_path, capsys):
    _says_only(files, "train", overrides, message, tmp_path, capsys)


@pytest.mark.parametrize("overrides, message", EVALUATE)
def test_evaluation_input(files, overrides, message, tmp_path, capsys):
    _says_only(files, "evaluate", overrides, message, tmp_path, capsys)


def test_the_catalogue_is_long_enough():
    assert (len(TRAIN), len(EVALUATE)) == (56, 33)  # the README's count


@pytest.mark.parametrize("script, args, message", [
    ("train.py", ["layers=0"], "error: layers must be an integer >= 1, got 0"),
    ("evaluate.py", ["agent=oracle", "execute.max_steps=0"], "error: execute.max_steps must be null or an integer >= 1"),
])
def test_the_command_line_prints_the_message_alone(script, args, message, tmp_path):
    out = subprocess.run([sys.executable, script, *args, f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip() == message + out.stderr.strip()[len(message):] and "\n" not in out.stderr.strip()
    assert "Traceback" not in out.stderr + out.stdout


@pytest.mark.parametrize("script, args", [("train.py", ["layers=0"]), ("evaluate.py", ["agent=oracle", "episodes=0"])])
def test_a_bad_value_is_refused_before_the_heavy_imports(script, args, tmp_path):
    """The README's "before the heavy imports": the check runs before TorchRL, MLflow, MuJoCo or Rerun are imported."""
    heavy = ("torchrl", "mlflow", "mujoco", "rerun")
    code = (f"import atexit, runpy, sys; atexit.register(lambda: print('LOADED', [m for m in {heavy!r} if m in sys.modules]));"
            f" sys.argv = [{script!r}, *{args!r}, 'hydra.run.dir={tmp_path}']; runpy.run_path({script!r}, run_name='__main__')")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "LOADED []" in out.stdout, out.stdout


def test_a_disconnected_maze_is_refused_before_training(tmp_path):
    from hac.config import check_map
    from hac.errors import ConfigError

    with pytest.raises(ConfigError, match=r"cell \(row, col\) \(0, 2\) cannot be reached"):
        check_map(["010", "111", "000"])
    check_map(["000", "010", "000"])  # a ring is connected


def test_a_budget_that_is_not_whole_batches_says_it_is_rounded(tmp_path, capsys):
    from analysis.train_run import train_from_config

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "layers=2", "train.total_steps=310", "train.num_envs=2",
                                          "train.learning_starts=100", "train.eval_episodes=2"])
    res = train_from_config(cfg, tmp_path)  # batches of 2 envs x 25 steps (H ** layers = 5 ** 2)
    assert res.env_steps == 350
    err = capsys.readouterr().err
    assert "train.total_steps=310 is rounded up to 350 env steps" in err and "steps_per_batch" not in err


def test_batches_shorter_than_an_episode_say_they_cut_the_training_episodes(tmp_path, capsys):
    """The collector resets the envs every batch: ``train.steps_per_batch`` below the episode limit makes the
    training episodes that short, and the run says so."""
    from analysis.train_run import train_from_config

    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "layers=2", "train.total_steps=40", "train.num_envs=2",
                                          "train.steps_per_batch=10", "train.learning_starts=100", "train.eval_episodes=2"])
    train_from_config(cfg, tmp_path)
    assert "train.steps_per_batch=10 is below the episode limit (25 actions)" in capsys.readouterr().err


@pytest.mark.parametrize("make, message", [
    (lambda d: str(d / "missing"), "no such file or folder"),
    (lambda d: str(d), "no evaluation.json under"),
    (lambda d: (d / "evaluation.json").write_text("{not json") and str(d / "evaluation.json"), "JSONDecodeError"),
])
def test_compare_says_what_to_give(make, message, tmp_path, capsys, monkeypatch):
    from analysis import compare

    monkeypatch.setattr(sys, "argv", ["compare", make(tmp_path)])
    with pytest.raises(SystemExit) as stop:
        compare.main()
    err = capsys.readouterr().err
    assert stop.value.code == 2 and message in err and "Traceback" not in err
