"""Experiment tracking in MLflow, buffered so logging never slows training.

With no URI the store is ``sqlite:///<project root>/mlflow.db`` (absolute, works with no server;
``mlflow ui --backend-store-uri sqlite:///mlflow.db`` from the project root shows it).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from contextlib import contextmanager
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
    def restore_metric(self, key: str, points: list[tuple[int, float]]) -> int: return 0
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

        self.uri = tracking_uri or default_tracking_uri()
        self.client = open_store(self.uri)
        owner = process_tags()
        if resume_run_id is not None and not self._has_run(resume_run_id):
            warnings.warn(f"the run to resume, {resume_run_id}, is not in the MLflow store {self.uri} (the checkpoint was "
                          "logged to another store, or the run was deleted): the resumed training is logged as a new run, "
                          "its test-success curve so far restored from the checkpoint", stacklevel=2)
            resume_run_id = None
        if resume_run_id is not None:
            self.run_id = resume_run_id
            self.client.update_run(resume_run_id, status="RUNNING")
            for k, v in owner.items():
                self.client.set_tag(resume_run_id, k, v)
            exp_id = self.client.get_run(resume_run_id).info.experiment_id
        else:
            exp = self.client.get_experiment_by_name(experiment)
            exp_id = exp.experiment_id if exp is not None else self.client.create_experiment(experiment)
            tags = {**{k: str(v)[:5000] for k, v in (tags or {}).items()}, **owner}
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
        self.closed_dead = close_dead_runs(self.client, exp_id, keep=self.run_id)

    def _has_run(self, run_id: str) -> bool:
        from mlflow.exceptions import MlflowException

        try:
            run = self.client.get_run(run_id)
        except MlflowException as e:
            if e.error_code == "RESOURCE_DOES_NOT_EXIST":
                return False
            raise
        return run.info.lifecycle_stage != "deleted"  # (a deleted run still answers get_run)

    def restore_metric(self, key: str, points: list[tuple[int, float]]) -> int:
        """Log the ``(step, value)`` points of ``key`` that the store lacks (a resumed run's history
        from its checkpoint, when the process that logged them died first); returns how many."""
        have = {m.step for m in self.client.get_metric_history(self.run_id, key)}
        now = int(time.time() * 1000)
        missing = [self._metric_cls(key, float(v), now, int(step)) for step, v in points if int(step) not in have]
        self._log_batch(missing)
        return len(missing)

    def log_metrics(self, metrics: Mapping[str, float], step: int) -> None:
        now = int(time.time() * 1000)
        self._pending += [self._metric_cls(k, float(v), now, int(step)) for k, v in metrics.items()]
        if len(self._pending) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        self._log_batch(self._pending)
        self._pending = []

    def _log_batch(self, metrics: list) -> None:
        for i in range(0, len(metrics), 1000):  # MLflow takes at most 1000 metrics a call
            self.client.log_batch(self.run_id, metrics=metrics[i : i + 1000])

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self.client.log_artifact(self.run_id, str(path), artifact_path)

    def download_artifact(self, artifact_path: str, dst: str | Path) -> Path:
        return Path(self.client.download_artifacts(self.run_id, artifact_path, str(dst)))

    def close(self, status: str = "FINISHED") -> None:
        self.flush()
        self.client.set_terminated(self.run_id, status=status)


PID_TAG, HOST_TAG, START_TAG = "hac.pid", "hac.host", "hac.pid_start"


def _process_start(pid: int) -> str:
    """When process ``pid`` started (clock ticks since boot, from /proc), or "" where unknown: a pid
    reused by a later process has another start time."""
    from hac.lifeline import proc_stat

    fields = proc_stat(pid)
    return fields[19] if fields is not None and len(fields) > 19 else ""


def process_tags() -> dict[str, str]:
    """Tags naming the process that owns a run (to tell later whether it is still alive)."""
    import os
    import socket

    return {PID_TAG: str(os.getpid()), HOST_TAG: socket.gethostname(), START_TAG: _process_start(os.getpid())}


def owner_alive(tags: Mapping[str, str]) -> bool | None:
    """Whether the process that owns a run (by its tags) still runs; None: not known here (another
    host, or a run logged without the tags)."""
    import os
    import socket

    if tags.get(HOST_TAG) != socket.gethostname() or not tags.get(PID_TAG, "").isdigit():
        return None
    pid = int(tags[PID_TAG])
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    start = tags.get(START_TAG, "")
    return not start or _process_start(pid) in ("", start)


def close_dead_runs(client, experiment_id: str, keep: str | None = None) -> list[str]:
    """Mark KILLED the RUNNING runs of an experiment whose process died without closing them (a
    ``kill -9``, an out-of-memory kill), on this host; returns their ids."""
    closed = []
    for run in client.search_runs([experiment_id], "attributes.status = 'RUNNING'", max_results=1000):
        if run.info.run_id == keep or owner_alive(run.data.tags) is not False:
            continue
        client.set_tag(run.info.run_id, "hac.ended", f"its process (pid {run.data.tags[PID_TAG]}) died without closing it")
        client.set_terminated(run.info.run_id, status="KILLED")
        closed.append(run.info.run_id)
    return closed


def open_store(uri: str):
    """An ``MlflowClient`` on ``uri`` with its store ready. A SQLite store is opened under a file lock:
    the client creates or migrates the schema when it opens the store, and two runs starting at once
    on a new ``mlflow.db`` otherwise race in that migration. A file that is not an MLflow database
    gets a clear error."""
    import logging
    from contextlib import nullcontext

    from mlflow.tracking import MlflowClient

    from hac.errors import ConfigError

    logging.getLogger("mlflow.store.db.utils").setLevel(logging.WARNING)  # its schema set-up chatter
    path = Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None
    try:
        with _file_lock(path.with_name(path.name + ".lock")) if path is not None else nullcontext():
            client = MlflowClient(uri)
            client.search_experiments(max_results=1)
    except Exception as e:  # noqa: BLE001 - sqlalchemy / alembic / mlflow raise many kinds
        where = path if path is not None else uri
        first = (str(e).splitlines() or [""])[0][:200]
        raise ConfigError(f"the MLflow store {where} cannot be opened ({type(e).__name__}: {first}): move the file "
                          "away, or give another logger.tracking_uri=..., or logger=none") from None
    return client


@contextmanager
def _file_lock(path: Path):
    """An exclusive lock on ``path`` (created), held for the block; a no-op where ``fcntl`` is missing."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def download_run_checkpoint(run_id: str, dst: str | Path, tracking_uri: str | None = None,
                            name: str = "checkpoints/last.pt", option: str = "train.resume") -> Path:
    """Fetch a run's checkpoint artifact (for ``train.resume=<run id>``, ``checkpoint=<run id>``)."""

    from hac.errors import ConfigError

    client = open_store(tracking_uri or default_tracking_uri())
    try:
        client.get_run(run_id)
    except Exception:  # noqa: BLE001 - mlflow raises its own exception types
        raise ConfigError(f"{option}={run_id!r} is neither a checkpoint file nor a run in {client.tracking_uri}: "
                          "give a path to a .pt file or the id of a training run") from None
    return Path(client.download_artifacts(run_id, name, str(dst)))


def resolve_checkpoint(ref: str, dst_dir: str | Path, tracking_uri: str | None = None, option: str = "train.resume",
                       names: tuple[str, ...] = ("checkpoints/last.pt",)) -> Path:
    """A checkpoint given as a file path or an MLflow run id (the first of ``names`` the run has,
    downloaded under ``dst_dir``). ``option`` names the setting in error messages."""
    if Path(ref).is_file():
        return Path(ref)
    if any(sep in ref for sep in ("/", "\\")) or ref.endswith(".pt"):
        from hac.errors import MissingFileError

        raise MissingFileError(f"{option}={ref!r}: no such checkpoint file")
    import tempfile

    from hac.errors import ConfigError

    dst = tempfile.mkdtemp(dir=dst_dir)
    for name in names[:-1]:
        try:
            return download_run_checkpoint(ref, dst, tracking_uri, name=name, option=option)
        except ConfigError:  # not a run at all
            raise
        except Exception:  # noqa: BLE001 - the run lacks this artifact: try the next
            continue
    return download_run_checkpoint(ref, dst, tracking_uri, name=names[-1], option=option)
