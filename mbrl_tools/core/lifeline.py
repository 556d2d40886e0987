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

On Linux `spawn_context()` closes the window before that import too (CPython's own start-up,
1-2 s on a loaded machine): its processes are started with PR_SET_PDEATHSIG(SIGKILL) set
between fork and exec, which the kernel keeps across the exec, so a worker dies with its
parent from its first instruction. Their start is also shielded from SIGINT/SIGTERM: a
signal that comes while a process is being started is held until the process exists and
has its start data, then delivered (it used to land between the two, and the worker, handed
nothing, printed an `EOFError: Ran out of input` traceback).
"""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Iterator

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

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(
                1, signal.SIGKILL
            )  # PR_SET_PDEATHSIG = 1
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


# -- processes bound to their parent from before their first instruction (Linux) ------------


def _prctl() -> Any:
    """libc's prctl, or None where there is none (not Linux, no libc.so.6)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None


@contextlib.contextmanager
def signals_held(signums: tuple[int, ...] | None = None) -> Iterator[None]:
    """Hold SIGINT and SIGTERM (those with a handler or the default action; an ignored one
    stays ignored) while the block runs, then deliver each one that came, once: what a signal
    would have interrupted half-way (a process started but not yet handed its start data)
    finishes first. Only in the main thread, where Python runs its signal handlers."""
    import signal
    import threading

    if signums is None:
        signums = (signal.SIGINT, signal.SIGTERM)
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []

    def hold(signum: int, frame: Any) -> None:
        came.append(signum)

    previous: dict[int, Any] = {}
    for signum in signums:
        handler = signal.getsignal(signum)
        if (
            handler is signal.SIG_IGN or handler is None
        ):  # ignored, or set outside Python: left alone
            continue
        previous[signum] = signal.signal(signum, hold)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for signum in dict.fromkeys(came):
            signal.raise_signal(signum)  # its own handler runs now (KeyboardInterrupt for the CLI)


_CHILDREN_IGNORE: list[int] = []  # signals that the processes started now begin ignoring


@contextlib.contextmanager
def workers_ignore_sigint() -> Iterator[None]:
    """The processes started in the block begin with SIGINT ignored, and this process holds a
    SIGINT that comes meanwhile and delivers it after the block (`signals_held`).

    Workers ignore Ctrl-C from their first instruction (a Ctrl-C reaches the whole process
    group; the parent stops them and reports once, and a worker still importing would print a
    KeyboardInterrupt traceback), while a Ctrl-C pressed as they start still stops the command
    once they exist. On Linux the disposition is set in each child between fork and exec (an
    ignored signal stays ignored across exec, and CPython keeps it so). Elsewhere (the
    stdlib's spawn, no hook before the exec) this process ignores SIGINT during the block for
    its children to inherit, and a Ctrl-C in that window is lost."""
    import signal

    if _PRCTL is None:
        with _ignored(signal.SIGINT):
            yield
        return
    _CHILDREN_IGNORE.append(signal.SIGINT)
    try:
        with signals_held((signal.SIGINT,)):
            yield
    finally:
        _CHILDREN_IGNORE.remove(signal.SIGINT)


@contextlib.contextmanager
def _ignored(signum: int) -> Iterator[None]:
    """`signum` ignored by this process during the block (main thread only)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signum, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signum, previous)


def _start_child(executable: str, args: list[str], fds: list[int], parent: int, prctl: Any) -> Any:
    """Start `args` with `fds` open in it, its parent-death signal set before the exec, and the
    signals of `workers_ignore_sigint` ignored.

    The stdlib's spawn starts a worker with `_posixsubprocess.fork_exec` and no hook between
    fork and exec; subprocess's `preexec_fn` is that hook. The child exits at once if the
    parent died before the signal was set (nothing would send it then)."""
    import signal
    import subprocess

    ignore = tuple(dict.fromkeys(_CHILDREN_IGNORE))

    def bind() -> None:
        for signum in ignore:
            signal.signal(signum, signal.SIG_IGN)
        prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1; kept across execve (not set-uid)
        if os.getppid() != parent:
            os._exit(1)

    return subprocess.Popen(
        args,
        executable=executable,
        pass_fds=sorted(set(fds)),
        close_fds=True,
        restore_signals=False,
        preexec_fn=bind,
    )  # signals as the stdlib leaves them


_PRCTL = _prctl()

if _PRCTL is not None:  # Linux: the spawn start method's Popen, process and context, bound
    import io
    from multiprocessing import context as _context
    from multiprocessing import popen_spawn_posix as _popen_spawn_posix
    from multiprocessing import reduction as _reduction
    from multiprocessing import spawn as _spawn
    from multiprocessing import util as _util

    class BoundPopen(_popen_spawn_posix.Popen):
        """The stdlib's spawn Popen (its `_launch`, the same in Python 3.10-3.13, with the one
        call that starts the child changed to `_start_child`), reaped through subprocess."""

        def _launch(self, process_obj: Any) -> None:
            from multiprocessing import resource_tracker

            tracker_fd = resource_tracker.getfd()
            self._fds.append(tracker_fd)
            prep_data = _spawn.get_preparation_data(process_obj._name)
            fp = io.BytesIO()
            _context.set_spawning_popen(self)
            try:
                _reduction.dump(prep_data, fp)
                _reduction.dump(process_obj, fp)
            finally:
                _context.set_spawning_popen(None)
            parent_r = child_w = child_r = parent_w = None
            try:
                parent_r, child_w = os.pipe()
                child_r, parent_w = os.pipe()
                cmd = _spawn.get_command_line(tracker_fd=tracker_fd, pipe_handle=child_r)
                self._fds.extend([child_r, child_w])
                self._child = _start_child(
                    _spawn.get_executable(), cmd, self._fds, os.getpid(), _PRCTL
                )
                self.pid = self._child.pid
                self.sentinel = parent_r
                with open(parent_w, "wb", closefd=False) as f:
                    f.write(fp.getbuffer())
            finally:
                fds_to_close = [fd for fd in (parent_r, parent_w) if fd is not None]
                self.finalizer = _util.Finalize(self, _util.close_fds, fds_to_close)
                for fd in (child_r, child_w):
                    if fd is not None:
                        os.close(fd)

        def poll(self, flag: int = os.WNOHANG) -> int | None:
            # subprocess reaps the children it starts: multiprocessing's own waitpid would race it
            if self.returncode is None:
                code = self._child.poll() if flag == os.WNOHANG else self._child.wait()
                if code is not None:
                    self.returncode = code
            return self.returncode

    class BoundProcess(_context.SpawnProcess):
        """A spawn process started by `BoundPopen`, its start shielded by `signals_held`."""

        @staticmethod
        def _Popen(process_obj: Any) -> Any:
            return BoundPopen(process_obj)

        def start(self) -> None:
            with signals_held():
                super().start()

    class BoundContext(_context.SpawnContext):
        Process = BoundProcess

    _BOUND_CONTEXT: Any = BoundContext()
else:
    _BOUND_CONTEXT = None


def spawn_context() -> Any:
    """The multiprocessing "spawn" context for workers and actors: on Linux its processes die
    with the parent from their first instruction and start shielded from SIGINT/SIGTERM (see
    the module docstring); elsewhere the stdlib's spawn context."""
    import multiprocessing

    return _BOUND_CONTEXT if _BOUND_CONTEXT is not None else multiprocessing.get_context("spawn")
