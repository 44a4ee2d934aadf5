"""A trainer killed hard or stopped: nothing it saved is lost, nothing it started outlives it.

Guarantees checked here (README, "Checkpoints and resume"): worker processes end with a trainer
killed by ``kill -9``; the MLflow store holds every metric up to the last checkpoint; the run a
dead trainer left RUNNING is marked KILLED by the next run, and a resume restores its test curve;
SIGTERM ends a run with one line saying how to resume, exit status 143.
"""

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from hac.checkpoint import load_checkpoint
from hac.lifeline import alive
from hac.lifeline import descendants as children

ROOT = Path(__file__).resolve().parents[1]


def _train(tmp_path, *args):
    cmd = [sys.executable, "train.py", "debug=ci", "train.total_steps=100000000", f"hydra.run.dir={tmp_path / 'run'}", *args]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, proc, timeout: float = 180) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"the run ended early: {proc.stderr.read()[-2000:]}"
        assert time.monotonic() < deadline, f"no {path.name} after {timeout} s"
        time.sleep(0.2)


@pytest.mark.skipif(not Path("/proc").exists(), reason="reads processes from /proc")
def test_kill_9_leaves_no_orphans_no_lost_metrics_and_the_next_run_closes_the_dead_one(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    proc = _train(tmp_path, "logger=mlflow", "logger.backend=mlflow", f"logger.tracking_uri={uri}", "train.evaluator=async",
                  "train.collector=async", "train.checkpoint_every=1000", "train.eval_every=1000")
    last = tmp_path / "run" / "checkpoints" / "last.pt"
    try:
        _wait_for(last, proc)
        time.sleep(1.0)
        kids = children(proc.pid)
        assert len(kids) >= 2, "the async evaluator and collector worker should be running"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 15
        while any(alive(k) for k in kids) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not [k for k in kids if alive(k)], "worker processes outlived their killed trainer"
    finally:
        if proc.poll() is None:
            proc.kill()
    state = load_checkpoint(last)
    client = MlflowClient(uri)
    run = client.get_run(state["run_id"])
    assert run.info.status == "RUNNING"  # nobody closed it
    steps = {m.step for m in client.get_metric_history(run.info.run_id, "perf/env_steps_per_s")}
    assert steps and max(steps) >= state["counters"]["env_steps"]  # flushed at the checkpoint, nothing before it lost

    from hydra import compose, initialize_config_dir

    from analysis.train_run import train_from_config

    # the resume: the dead run is reopened, its curve in the store completed from the checkpoint; as if
    # the points had been lost (a store restored from an older copy), drop them from the store first
    with sqlite3.connect(tmp_path / "mlflow.db") as db:
        for table in ("metrics", "latest_metrics"):
            db.execute(f"DELETE FROM {table} WHERE key = 'test/success' AND run_uuid = ?", (run.info.run_id,))
    assert not client.get_metric_history(run.info.run_id, "test/success")
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["debug=ci", "logger=mlflow", "logger.backend=mlflow", f"logger.tracking_uri={uri}",
                                          f"train.resume={last}", f"train.total_steps={state['counters']['env_steps'] + 500}"])
    res = train_from_config(cfg, tmp_path / "resumed")
    assert res.run_id == run.info.run_id and client.get_run(run.info.run_id).info.status == "FINISHED"
    logged = {m.step for m in client.get_metric_history(run.info.run_id, "test/success")}
    assert {p[0] for p in state["curve"]} <= logged


def test_the_next_run_marks_a_run_left_running_by_a_dead_process_killed(tmp_path):
    from analysis.tracking import PID_TAG, START_TAG, MlflowTracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer runs
    ghost = MlflowTracker("exp", {}, tracking_uri=uri, tags={})
    ghost.client.set_tag(ghost.run_id, PID_TAG, str(dead.pid))
    ghost.client.set_tag(ghost.run_id, START_TAG, "1")
    nxt = MlflowTracker("exp", {}, tracking_uri=uri)  # the next run to start (this process: alive)
    assert nxt.closed_dead == [ghost.run_id]
    alive_run = MlflowTracker("exp", {}, tracking_uri=uri)
    assert alive_run.closed_dead == []  # nxt's process is alive: its run is left alone
    client = MlflowClient(uri)
    assert client.get_run(ghost.run_id).info.status == "KILLED"
    assert "died" in client.get_run(ghost.run_id).data.tags["hac.ended"]
    assert client.get_run(nxt.run_id).info.status == "RUNNING"
    for t in (alive_run, nxt):
        t.close()


def test_a_run_of_another_host_is_left_running_and_a_reused_pid_does_not_keep_a_dead_run_open(tmp_path):
    """Only this host's processes can be checked (``hac.host``): another host's RUNNING run is left alone
    though its pid runs nothing here. A pid now held by another process (its start time differs,
    ``hac.pid_start``) does not keep a dead run open."""
    import os

    from analysis.tracking import HOST_TAG, PID_TAG, START_TAG, MlflowTracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    other_host = MlflowTracker("exp", {}, tracking_uri=uri, tags={})
    other_host.client.set_tag(other_host.run_id, PID_TAG, str(dead.pid))
    other_host.client.set_tag(other_host.run_id, HOST_TAG, "another-machine")
    reused = MlflowTracker("exp", {}, tracking_uri=uri, tags={})
    reused.client.set_tag(reused.run_id, PID_TAG, str(os.getpid()))  # a live pid, but not the process that owned it
    reused.client.set_tag(reused.run_id, START_TAG, "1")
    nxt = MlflowTracker("exp", {}, tracking_uri=uri)
    assert nxt.closed_dead == [reused.run_id]
    client = MlflowClient(uri)
    assert client.get_run(other_host.run_id).info.status == "RUNNING"
    assert client.get_run(reused.run_id).info.status == "KILLED"
    for t in (nxt, other_host):
        t.close()


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_sigterm_ends_with_one_line_and_exit_code_143(tmp_path, signum, code):
    """SIGTERM (a scheduler, ``kill``) and SIGINT (Ctrl-C) alike: one line, ``last.pt`` written and the
    tracked run closed KILLED (not left RUNNING, not FINISHED)."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    proc = _train(tmp_path, "train.checkpoint_every=100000000", "logger=mlflow", "logger.backend=mlflow", f"logger.tracking_uri={uri}")
    ckpt = tmp_path / "run" / "checkpoints"
    try:
        _wait_for(ckpt / "best.pt", proc)  # the first test run: training is under way
        time.sleep(1.0)
        assert not (ckpt / "last.pt").exists()  # no periodic checkpoint in this run
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=180)  # a hang guard: 60 s was once too short with an ant training on both cores
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert "Traceback" not in err and len(lines) == 1, err[-2000:]
    state = load_checkpoint(ckpt / "last.pt")
    steps = state["counters"]["env_steps"]
    assert lines[0].startswith(f"stopped at {steps} env steps; last.pt written")
    assert f"resume with train.resume={ckpt / 'last.pt'}" in lines[0]
    assert MlflowClient(uri).get_run(state["run_id"]).info.status == "KILLED"


def test_two_runs_creating_a_new_store_at_once_both_start(tmp_path):
    code = ("import sys; from analysis.tracking import MlflowTracker; "
            "t = MlflowTracker('exp', {'a': 1}, tracking_uri=sys.argv[1]); t.close(); print('ok')")
    uri = f"sqlite:///{tmp_path / 'new.db'}"
    procs = [subprocess.Popen([sys.executable, "-c", code, uri], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(3)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-1500:] for o in outs]
    assert len(MlflowClient(uri).search_runs([MlflowClient(uri).get_experiment_by_name("exp").experiment_id])) == 3


def test_a_resume_logs_the_checkpointed_curve_points_the_store_lacks(tmp_path):
    from analysis.tracking import MlflowTracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    t = MlflowTracker("exp", {}, tracking_uri=uri)
    t.log_metrics({"test/success": 0.1}, 0)
    t.flush()  # 1000 and 2000 were logged but lost with the process that had them buffered
    resumed = MlflowTracker("exp", {}, tracking_uri=uri, resume_run_id=t.run_id)
    assert resumed.restore_metric("test/success", [(0, 0.1), (1000, 0.4), (2000, 0.6)]) == 2
    hist = MlflowClient(uri).get_metric_history(t.run_id, "test/success")
    assert sorted((m.step, round(m.value, 3)) for m in hist) == [(0, 0.1), (1000, 0.4), (2000, 0.6)]
    assert resumed.restore_metric("test/success", [(0, 0.1), (1000, 0.4)]) == 0  # nothing twice
    resumed.close()


def test_a_resume_whose_run_is_not_in_the_store_starts_a_new_run_with_the_checkpointed_curve(tmp_path):
    """A checkpoint's MLflow run that this store lacks (the checkpoint was logged to another store's
    ``mlflow.db``): resuming warns and logs to a new run, which gets the curve points from the checkpoint,
    instead of failing with MLflow's "Run ... not found"."""
    from analysis.tracking import MlflowTracker

    elsewhere = MlflowTracker("exp", {}, tracking_uri=f"sqlite:///{tmp_path / 'other.db'}")
    elsewhere.close()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.warns(UserWarning, match="not in the MLflow store"):
        resumed = MlflowTracker("exp", {"a": 1}, tracking_uri=uri, resume_run_id=elsewhere.run_id, run_name="r")
    assert resumed.run_id != elsewhere.run_id
    assert resumed.restore_metric("test/success", [(0, 0.1), (1000, 0.4)]) == 2
    resumed.close()
    run = MlflowClient(uri).get_run(resumed.run_id)
    assert run.info.status == "FINISHED" and run.info.run_name == "r" and run.data.params["a"] == "1"
    hist = MlflowClient(uri).get_metric_history(resumed.run_id, "test/success")
    assert sorted((m.step, round(m.value, 3)) for m in hist) == [(0, 0.1), (1000, 0.4)]


def test_a_resume_whose_run_was_deleted_starts_a_new_run(tmp_path):
    """A deleted run still answers MLflow's ``get_run``: resuming into it would log to a run nobody sees."""
    from analysis.tracking import MlflowTracker

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    old = MlflowTracker("exp", {}, tracking_uri=uri)
    old.close()
    MlflowClient(uri).delete_run(old.run_id)
    with pytest.warns(UserWarning, match="not in the MLflow store"):
        resumed = MlflowTracker("exp", {}, tracking_uri=uri, resume_run_id=old.run_id)
    assert resumed.run_id != old.run_id and MlflowClient(uri).get_run(resumed.run_id).info.lifecycle_stage == "active"
    resumed.close()
