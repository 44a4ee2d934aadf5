"""Fault trials: kill a training run (``kill -9`` or SIGTERM) at random moments after a checkpoint,
resume it, and count what was lost.

    python bench/faults.py --trials 20 --json bench/results/faults.json

Each trial starts ``train.py`` (a ``debug=ci`` point-maze run with the async evaluator, tracked in
a fresh MLflow store; from the second trial on it resumes ``last.pt``), waits for a checkpoint
written by this trial, sleeps a random 0-3 s and kills it. Per trial it records:

- checkpoint lag: env steps the store saw that ``last.pt`` does not hold (at most one
  checkpoint interval after ``kill -9``; 0 after SIGTERM, which writes ``last.pt`` at the stop);
- orphans: descendant processes of the trainer still alive 10 s after it died (should be 0);
- metric points lost: batches up to ``last.pt``'s env steps whose metrics are not in the store
  (should be 0: metrics are flushed at every checkpoint);
- SIGTERM: the exit status (143) and whether stderr was the one line that says how to resume.

At the end one more resume runs to completion; runs left RUNNING in the store must then be 0.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hac.lifeline import alive
from hac.lifeline import descendants as children

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--work-dir", default=None, help="where runs and the store go (default: a temporary folder)")
    args = ap.parse_args()
    if args.trials < 1:
        ap.error(f"--trials must be >= 1, got {args.trials}")
    from mlflow.tracking import MlflowClient

    from hac.checkpoint import load_checkpoint

    rng = random.Random(args.seed)
    work = Path(args.work_dir or tempfile.mkdtemp(prefix="hac_faults_"))
    uri = f"sqlite:///{work / 'mlflow.db'}"
    last = work / "run" / "checkpoints" / "last.pt"
    base = [sys.executable, "train.py", "debug=ci", "train.total_steps=100000000", "train.evaluator=async",
            "train.checkpoint_every=2000", "train.eval_every=2000", "logger=mlflow", "logger.backend=mlflow",
            f"logger.tracking_uri={uri}", f"hydra.run.dir={work / 'run'}"]
    client, rows = MlflowClient(uri), []
    for trial in range(args.trials):
        how = "SIGKILL" if trial % 2 == 0 else "SIGTERM"
        resume = [f"train.resume={last}"] if last.exists() else []
        before = last.stat().st_mtime_ns if last.exists() else None
        proc = subprocess.Popen([*base, *resume], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 300
        while not (last.exists() and last.stat().st_mtime_ns != before):  # a checkpoint of this trial
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"trial {trial}: the run ended or wrote no checkpoint: {proc.stderr.read()[-2000:]}")
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 3.0))
        kids = children(proc.pid)
        proc.send_signal(getattr(signal, how))
        _, err = proc.communicate(timeout=120)
        time.sleep(10.0)
        orphans = [k for k in kids if alive(k)]
        for k in orphans:
            os.kill(k, signal.SIGKILL)
        state = load_checkpoint(last)
        ckpt_steps = state["counters"]["env_steps"]
        hist = client.get_metric_history(state["run_id"], "perf/env_steps_per_s")
        logged = sorted({m.step for m in hist})
        batch = logged[0] if logged else 0  # the first batch's env steps: the batch size
        expected = set(range(batch, ckpt_steps + 1, batch)) if batch else set()
        lines = [ln for ln in err.strip().splitlines() if ln.strip() and not ln.startswith("note:")]
        rows.append({
            "trial": trial, "signal": how, "exit_code": proc.returncode, "env_steps_in_last_pt": ckpt_steps,
            "env_steps_in_store": logged[-1] if logged else 0,
            "checkpoint_lag_steps": max(0, (logged[-1] if logged else 0) - ckpt_steps),
            "orphans": len(orphans), "metric_points_lost": len(expected - set(logged)),
            "one_line": len(lines) == 1 and lines[0].startswith("stopped at") if how == "SIGTERM" else None,
        })
        r = rows[-1]
        print(f"trial {trial:2d} {how:7s} exit {r['exit_code']:4d}  last.pt {ckpt_steps:7d}  store {r['env_steps_in_store']:7d}"
              f"  lag {r['checkpoint_lag_steps']:5d}  orphans {r['orphans']}  lost {r['metric_points_lost']}"
              + (f"  one line {r['one_line']}" if how == "SIGTERM" else ""), flush=True)
    # one last resume to the end: it reopens the run and closes it
    steps = load_checkpoint(last)["counters"]["env_steps"]
    end = subprocess.run([*base[:3], f"train.total_steps={steps + 2000}", *base[4:], f"train.resume={last}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    exp = client.get_experiment_by_name("four_rooms")
    running = client.search_runs([exp.experiment_id], "attributes.status = 'RUNNING'")
    checkpoint_every = 2000
    summary = {
        "trials": len(rows), "sigkill": sum(r["signal"] == "SIGKILL" for r in rows),
        "sigterm": sum(r["signal"] == "SIGTERM" for r in rows),
        "max_checkpoint_lag_steps": max(r["checkpoint_lag_steps"] for r in rows), "checkpoint_every": checkpoint_every,
        "checkpoints_lost_max": max(-(-r["checkpoint_lag_steps"] // checkpoint_every) for r in rows),
        "orphans": sum(r["orphans"] for r in rows), "metric_points_lost": sum(r["metric_points_lost"] for r in rows),
        "sigterm_exit_143": all(r["exit_code"] == 143 for r in rows if r["signal"] == "SIGTERM"),
        "sigterm_one_line": all(r["one_line"] for r in rows if r["signal"] == "SIGTERM"),
        "final_resume_exit": end.returncode, "runs_left_running": len(running),
    }
    print(json.dumps(summary, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"summary": summary, "trials": rows, "work_dir": str(work)}, indent=1))


if __name__ == "__main__":
    main()
