"""Experiment tracking in MLflow, buffered so logging never slows training.

With no URI the store is ``sqlite:///<project root>/mlflow.db`` (absolute, works with no server;
``mlflow ui --backend-store-uri sqlite:///mlflow.db`` from the project root shows it).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def default_tracking_uri() -> str:
    return f"sqlite:///{PROJECT_ROOT / 'mlflow.db'}"


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> ``{"a.b.c": value}``."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


class NullTracker:
    """Tracks nothing (``logger=none``)."""

    run_id: str | None = None

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None: ...
    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None: ...
    def flush(self) -> None: ...
    def close(self, status: str = "FINISHED") -> None: ...


class MlflowTracker:
    """One MLflow run. ``resume_run_id`` continues an existing run (``train.resume``);
    ``parent_run_id`` nests it under a sweep's parent run."""

    def __init__(self, experiment: str, params: Mapping[str, Any], tracking_uri: str | None = None,
                 run_name: str | None = None, resume_run_id: str | None = None, flush_every: int = 200,
                 tags: Mapping[str, str] | None = None, parent_run_id: str | None = None):
        import mlflow
        from mlflow.tracking import MlflowClient

        self.uri = tracking_uri or default_tracking_uri()
        self.client = MlflowClient(self.uri)
        if resume_run_id is not None:
            self.run_id = resume_run_id
            self.client.update_run(resume_run_id, status="RUNNING")
        else:
            exp = self.client.get_experiment_by_name(experiment)
            exp_id = exp.experiment_id if exp is not None else self.client.create_experiment(experiment)
            tags = {k: str(v)[:5000] for k, v in (tags or {}).items()}
            if parent_run_id is not None:
                tags["mlflow.parentRunId"] = parent_run_id
            run = self.client.create_run(exp_id, run_name=run_name, tags=tags)
            self.run_id = run.info.run_id
            items = [mlflow.entities.Param(k, str(v)[:6000]) for k, v in flatten(params).items()]
            for i in range(0, len(items), 100):
                self.client.log_batch(self.run_id, params=items[i : i + 100])
        self._pending: list = []
        self._metric_cls = mlflow.entities.Metric
        self.flush_every = flush_every

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        now = int(time.time() * 1000)
        self._pending += [self._metric_cls(k, float(v), now, int(step)) for k, v in metrics.items()]
        if len(self._pending) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        for i in range(0, len(self._pending), 1000):
            self.client.log_batch(self.run_id, metrics=self._pending[i : i + 1000])
        self._pending = []

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self.client.log_artifact(self.run_id, str(path), artifact_path)

    def download_artifact(self, artifact_path: str, dst: str | Path) -> Path:
        return Path(self.client.download_artifacts(self.run_id, artifact_path, str(dst)))

    def close(self, status: str = "FINISHED") -> None:
        self.flush()
        self.client.set_terminated(self.run_id, status=status)


def download_run_checkpoint(run_id: str, dst: str | Path, tracking_uri: str | None = None,
                            name: str = "checkpoints/last.pt", option: str = "train.resume") -> Path:
    """Fetch a run's checkpoint artifact (for ``train.resume=<run id>``, ``checkpoint=<run id>``)."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri or default_tracking_uri())
    try:
        client.get_run(run_id)
    except Exception as e:  # noqa: BLE001 - mlflow raises its own exception types
        raise ValueError(f"{option}={run_id!r} is neither a checkpoint file nor a run in {client.tracking_uri}") from e
    return Path(client.download_artifacts(run_id, name, str(dst)))


def resolve_checkpoint(ref: str, dst_dir: str | Path, tracking_uri: str | None = None, option: str = "train.resume",
                       names: tuple[str, ...] = ("checkpoints/last.pt",)) -> Path:
    """A checkpoint given as a file path or an MLflow run id (the first of ``names`` the run has,
    downloaded under ``dst_dir``). ``option`` names the setting in error messages."""
    if Path(ref).is_file():
        return Path(ref)
    if any(sep in ref for sep in ("/", "\\")) or ref.endswith(".pt"):
        raise FileNotFoundError(f"{option}={ref!r}: no such checkpoint file")
    import tempfile

    dst = tempfile.mkdtemp(dir=dst_dir)
    for name in names[:-1]:
        try:
            return download_run_checkpoint(ref, dst, tracking_uri, name=name, option=option)
        except ValueError:  # not a run at all
            raise
        except Exception:  # noqa: BLE001 - the run lacks this artifact: try the next
            continue
    return download_run_checkpoint(ref, dst, tracking_uri, name=names[-1], option=option)
