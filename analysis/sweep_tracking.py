"""MLflow for Hydra multiruns: one parent run per sweep, one child run per job.

``SweepCallback`` (a Hydra callback, set in ``conf/train.yaml`` and ``conf/evaluate.yaml``) opens
the parent run when a multirun starts and passes its id to the jobs through the environment
(``HAC_RRT_PARENT_RUN``): each job's run becomes its child, named after the job's overrides,
with the swept values as ``sweep.<key>`` params and tags. The jobs are separate processes
(joblib, SLURM, Ray): they share nothing but the MLflow store. At the end the parent run gets the
sweep summary (``analysis.sweep``) and is closed, FAILED if any job failed.
"""

from __future__ import annotations

import os
import sys
import traceback
from pathlib import Path

from hydra.experimental.callback import Callback

from analysis.sweep import PARENT_FILE

PARENT_ENV = "HAC_RRT_PARENT_RUN"
PARENT_EXPERIMENT_ENV = "HAC_RRT_PARENT_EXPERIMENT"


def job_sweep_info() -> dict | None:
    """In a multirun job: ``{"parent_run_id", "name", "swept": {key: value}}``; else None."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        hc = HydraConfig.get()
    except Exception:  # noqa: BLE001 - not under Hydra (tests, scripts)
        return None
    if hc.mode != RunMode.MULTIRUN:
        return None
    swept = {}
    for o in hc.overrides.task:
        key, _, value = o.partition("=")
        swept[key.lstrip("+~")] = value
    return {"parent_run_id": os.environ.get(PARENT_ENV), "name": hc.job.override_dirname or f"job{hc.job.num}",
            "swept": swept, "num": hc.job.num}


FAILED_FILE = "FAILED.txt"
FAILED_JOBS = 0  # failed jobs of the last multirun in this process (the entry points exit non-zero then)


def run_job(fn, cfg, out_dir, check=None):
    """Run one job: ``check(cfg)`` (quick, before the heavy imports), then ``fn(cfg, out_dir)``.

    Outside a multirun, a user error (``hac.errors.ConfigError``) prints its message alone and
    exits with status 2, and a stopped training (Ctrl-C, SIGTERM) prints what it saved and how to
    resume and exits 130 / 143. In a multirun a failure is recorded (the job's MLflow run FAILED,
    created if the job failed before it had one, and ``FAILED.txt`` in its folder) and the sweep
    goes on; the sweep then ends FAILED and the entry point exits 1.
    """
    from hac.errors import ConfigError

    def job():
        if check is not None:
            check(cfg)
        return fn(cfg, out_dir)

    info = job_sweep_info()
    if info is None:
        try:
            return job()
        except ConfigError as e:
            print(f"error: {e}", file=sys.stderr, flush=True)
            sys.exit(2)
        except KeyboardInterrupt as e:
            if getattr(e, "exit_code", None) is None:
                raise
            print(e, file=sys.stderr, flush=True)
            sys.exit(e.exit_code)
    try:
        return job()
    except Exception as e:  # noqa: BLE001 - one bad job must not stop the sweep
        msg = f"error: {e}" if isinstance(e, ConfigError) else traceback.format_exc()
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / FAILED_FILE).write_text(msg)
        _failed_run(cfg, info, msg)
        print(f"job {info['name']} failed; the sweep goes on:\n{msg}", flush=True)
        return None


def _failed_run(cfg, info: dict, msg: str) -> None:
    """Make sure the sweep's parent has a FAILED child run for this job (a job that failed before
    its tracker started, e.g. on a bad config value, has none yet)."""
    if cfg.logger.get("backend") != "mlflow" or not info["parent_run_id"]:
        return
    from analysis.tracking import MlflowTracker, default_tracking_uri, open_store

    client = open_store(cfg.logger.get("tracking_uri") or default_tracking_uri())
    parent = client.get_run(info["parent_run_id"])
    mine = client.search_runs([parent.info.experiment_id],
                              f"tags.mlflow.parentRunId = '{info['parent_run_id']}' and attributes.run_name = '{info['name']}'")
    if any(r.info.status == "FAILED" for r in mine):
        return
    kw = tracker_kwargs(os.environ.get(PARENT_EXPERIMENT_ENV, "sweep"), None, {}, {"error": msg[-4000:]})
    MlflowTracker(tracking_uri=cfg.logger.get("tracking_uri"), **kw).close("FAILED")


class SweepCallback(Callback):
    """Parent MLflow run for a multirun (see the module docstring)."""

    def __init__(self, summarize: bool = True):
        self.summarize = summarize
        self.client, self.parent = None, None

    def on_multirun_start(self, config, **kwargs) -> None:
        if config.logger.backend != "mlflow":
            return
        from analysis.tracking import MlflowTracker

        experiment = config.logger.get("experiment") or _experiment_name(config)
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        params = {"sweep_dir": str(sweep_dir.resolve()), "overrides": " ".join(config.hydra.overrides.task)}
        tracker = MlflowTracker(experiment, params=params, tracking_uri=config.logger.get("tracking_uri"),
                                run_name=f"sweep {sweep_dir.name}", tags={"kind": "sweep"})
        self.parent = tracker
        os.environ[PARENT_ENV] = tracker.run_id
        os.environ[PARENT_EXPERIMENT_ENV] = experiment
        (sweep_dir / PARENT_FILE).write_text(tracker.run_id)

    def on_multirun_end(self, config, **kwargs) -> None:
        global FAILED_JOBS
        FAILED_JOBS = len(list(Path(config.hydra.sweep.dir).glob(f"*/{FAILED_FILE}")))
        if FAILED_JOBS:
            print(f"{FAILED_JOBS} job(s) failed: see FAILED.txt in their folders", file=sys.stderr, flush=True)
        if self.parent is None:
            return
        status = "FINISHED"
        try:
            if self.summarize:
                from analysis.sweep import summarize_sweep

                summary = summarize_sweep(self.parent.run_id, Path(config.hydra.sweep.dir), self.parent.uri, parent=self.parent)
                print(summary["table"])
                if summary["failed"]:
                    status = "FAILED"
        except BaseException:
            status = "FAILED"
            raise
        finally:
            if FAILED_JOBS:
                status = "FAILED"
            os.environ.pop(PARENT_ENV, None)
            os.environ.pop(PARENT_EXPERIMENT_ENV, None)
            self.parent.close(status)


def _experiment_name(config) -> str:
    """``evaluate_<env>`` for evaluations (the checkpoint's env when it is a file), else the env's name."""
    if "planner" not in config:
        return config.env.name
    return f"evaluate_{_checkpoint_env(config.get('checkpoint')) or config.env.name}"


def _checkpoint_env(checkpoint) -> str | None:
    """The env a checkpoint file was trained on (memory-mapped: its replay buffers are not read); None
    for a run id or an unreadable file (the jobs then say what is wrong)."""
    if checkpoint is None or not Path(str(checkpoint)).is_file():
        return None
    try:
        import torch

        return torch.load(str(checkpoint), map_location="cpu", weights_only=False, mmap=True)["config"]["env"]["name"]
    except Exception:  # noqa: BLE001 - not a checkpoint: the jobs report it
        return None


def tracker_kwargs(experiment: str, run_name: str | None, params: dict, tags: dict) -> dict:
    """``MlflowTracker`` arguments for this process: inside a tracked multirun, a child of the
    sweep's parent run (in its experiment, named after the job's overrides, swept values as
    ``sweep.<key>`` params and tags)."""
    info = job_sweep_info()
    kw = {"experiment": experiment, "run_name": run_name, "params": params, "tags": dict(tags)}
    if info is None or not info["parent_run_id"]:
        return kw
    swept = {f"sweep.{k}": v for k, v in info["swept"].items()}
    kw.update(experiment=os.environ.get(PARENT_EXPERIMENT_ENV, experiment), run_name=info["name"],
              params={**params, "sweep": info["swept"]}, tags={**kw["tags"], **swept}, parent_run_id=info["parent_run_id"])
    return kw
