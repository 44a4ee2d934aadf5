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
import traceback
from pathlib import Path

from hydra.experimental.callback import Callback

PARENT_ENV = "HAC_RRT_PARENT_RUN"
PARENT_EXPERIMENT_ENV = "HAC_RRT_PARENT_EXPERIMENT"
PARENT_FILE = "mlflow_parent_run.txt"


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


def run_job(fn, cfg, out_dir):
    """Run one job. In a multirun a failure is logged (the job's run is already marked FAILED by
    its tracker) and the sweep goes on; outside a multirun it raises as usual."""
    info = job_sweep_info()
    if info is None:
        return fn(cfg, out_dir)
    try:
        return fn(cfg, out_dir)
    except Exception:  # noqa: BLE001 - one bad job must not stop the sweep
        msg = traceback.format_exc()
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "FAILED.txt").write_text(msg)
        print(f"job {info['name']} failed; the sweep goes on:\n{msg}", flush=True)
        return None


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
                    print(f"{summary['failed']} job(s) failed: see their runs (status FAILED) and FAILED.txt in their folders")
        except BaseException:
            status = "FAILED"
            raise
        finally:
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
