"""Checkpoints written atomically: a crash mid-write never leaves a half-written file, and a stop
(Ctrl-C, SIGTERM) that arrives mid-write takes effect once the file is complete."""

from __future__ import annotations

import os
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from hac.errors import ConfigError, MissingFileError

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def stops_deferred():
    """Hold SIGINT / SIGTERM that arrive inside the block and deliver them to their own handlers at
    its end (in the main thread; elsewhere, where Python cannot set handlers, nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in _STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if caught:
        handler = previous[caught[0]]
        if callable(handler):
            handler(caught[0], None)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(caught[0])


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write ``state`` to ``path`` via a temporary file in the same folder and an atomic rename; a
    stop that arrives during the write waits until ``path`` is complete."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with stops_deferred():
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(state, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return path


TRAINING_KEYS = ("agent", "config")  # what a training checkpoint (last.pt / best.pt) always holds


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu", required: tuple[str, ...] = ()) -> dict[str, Any]:
    """A checkpoint's state; a missing, truncated or foreign file (one without the ``required`` keys)
    gets an error naming it."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"no checkpoint at {path}: give a checkpoint file or an MLflow run id to train.resume")
    try:
        state = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 - pickle, zip and torch errors for a file that is no checkpoint
        first = (str(e).splitlines() or [""])[0][:160]
        raise ConfigError(f"{path} is not a readable checkpoint ({type(e).__name__}: {first}); it may be truncated "
                          "(a copy cut short) or another kind of file: give a .pt file this project wrote") from None
    if required and not (isinstance(state, dict) and set(required) <= set(state)):
        raise ConfigError(f"{path} is a torch file but not a checkpoint of this project (no {' and '.join(map(repr, required))}): "
                          "give a last.pt / best.pt that train.py wrote")
    return state


def rng_state(generators: dict[str, torch.Generator]) -> dict[str, torch.Tensor]:
    state = {name: g.get_state() for name, g in generators.items() if g is not None}
    state["torch"] = torch.get_rng_state()
    return state


def set_rng_state(generators: dict[str, torch.Generator], state: dict[str, torch.Tensor]) -> None:
    for name, g in generators.items():
        if g is not None and name in state:
            g.set_state(state[name])
    torch.set_rng_state(state["torch"])
