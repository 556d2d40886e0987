"""Worker processes that never outlive their parent, from their first line of this package on.

A pool worker (`runners.pool`) is a spawned interpreter: before its initializer runs it
starts Python, re-imports the parent's `__main__` (for `mbrl`, the CLI) and unpickles its
job queue, a second or more on a loaded machine. A parent killed then (SIGKILL, or SIGTERM
while it was starting them) left its workers running for seconds, as their death signal
was set only in the initializer (issue 30, case 8). So the parent names itself in
`WORKER_PARENT_ENV` while it starts workers, and `bind_early()`, called when the package is
first imported (`mbrl_tools/__init__.py`), binds such a process to that parent at once:
PR_SET_PDEATHSIG(SIGKILL) on Linux, then the check that the parent is still the one that
started it (it may have died before the death signal was set), and a watchdog thread for
other systems. The variable is removed at once, so the worker's own children do not bind
to its parent.
"""

from __future__ import annotations

import os

WORKER_PARENT_ENV = "MBRL_WORKER_PARENT"
_bound: list[int] = []


def die_with_parent(parent: int) -> None:
    """End this process when `parent` (its parent's pid) dies: at once if it is already gone,
    by SIGKILL from the kernel on Linux, and by a watchdog thread (1 s polls) elsewhere."""
    import signal
    import sys
    import threading
    import time

    if parent in _bound:
        return
    _bound.append(parent)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # died before the death signal was set: nothing would send it
        os._exit(1)

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def bind_early() -> None:
    """In a worker being started by a pool (WORKER_PARENT_ENV set): die with that parent."""
    value = os.environ.pop(WORKER_PARENT_ENV, None)
    if value and value.isdigit():
        die_with_parent(int(value))
