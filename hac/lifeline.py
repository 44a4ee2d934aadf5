"""Worker processes that end with the process that started them.

A trainer killed hard (``kill -9``, the out-of-memory killer, a lost node) runs no cleanup, so its
workers must notice by themselves: ``exit_with_parent`` starts a thread in the worker that ends
the worker once its parent is gone (it is re-parented: its parent pid changes).
"""

from __future__ import annotations

import os
import threading
import time


def exit_with_parent(parent_pid: int, poll: float = 0.5) -> None:
    """End this process when ``parent_pid`` is no longer its parent (the parent died)."""
    if os.getppid() != parent_pid:  # the parent died before we got here
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(poll)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="hac-lifeline", daemon=True).start()


def proc_stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command name (state first, then the parent pid,
    ...; the start time is field 19), or None where there is no such process or no /proc."""
    from pathlib import Path

    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (from /proc; [] where there is none)."""
    from pathlib import Path

    parent_of = {}
    for d in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
        fields = proc_stat(int(d.name)) if d.name.isdigit() else None
        if fields is not None and fields[1].isdigit():
            parent_of[int(d.name)] = int(fields[1])
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent_of.items() if pp == p]
        out += kids
        todo += kids
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie has ended; from /proc)."""
    fields = proc_stat(pid)
    return fields is not None and fields[0] != "Z"
