"""A watchdog that ends a killed run's local Ray instance: workers never outlive their parent.

`ray.shutdown()` stops a local Ray instance when the run ends or is interrupted, and
Ray's own fate-sharing ends its GCS, raylet and workers when the driver is killed. Two of
the raylet's children (the dashboard and runtime-env agents) survived a `kill -9` of the
driver in Ray 2.60 (they were reparented to init and lived on). So a run that starts a
local instance also starts this process: it records the driver's descendants (pid and
start time) every half second and, once the driver is gone, SIGKILLs every recorded
process that is still the same process, then exits. The driver kills it after a clean
shutdown. It imports nothing but the standard library.

    python -m mbrl_tools.runners.reaper DRIVER_PID
"""

from __future__ import annotations

import os
import signal
import sys
import time

INTERVAL = 0.5


def _stat(pid: int) -> tuple[int, int] | None:
    """(parent pid, start time in clock ticks) of a live process, or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            text = f.read()
    except OSError:
        return None
    fields = text[text.rfind(")") + 2 :].split()  # after "pid (comm) "
    if fields[0] == "Z":
        return None
    return int(fields[1]), int(fields[19])


def descendants(root: int) -> dict[int, int]:
    """{pid: start time} of every live descendant of `root`."""
    children: dict[int, list[int]] = {}
    starts: dict[int, int] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            stat = _stat(int(name))
            if stat is not None:
                children.setdefault(stat[0], []).append(int(name))
                starts[int(name)] = stat[1]
    out, todo = {}, [root]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in out:
                out[child] = starts[child]
                todo.append(child)
    return out


def watch(parent: int, interval: float = INTERVAL) -> None:
    """Record `parent`'s descendants until it dies, then kill the ones still alive."""
    me = os.getpid()
    seen: dict[int, int] = {}
    while os.getppid() == parent:
        seen.update(descendants(parent))
        time.sleep(interval)
    for pid, start in seen.items():
        stat = _stat(pid)
        if pid != me and stat is not None and stat[1] == start:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's: it shuts Ray down itself
    watch(int(sys.argv[1]))


if __name__ == "__main__":
    main()
