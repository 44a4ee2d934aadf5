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
