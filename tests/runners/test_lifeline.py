"""Workers bound to their parent from their first instruction (core/lifeline.spawn_context).

Issue 30, case 8, the part the package-import binding left: a worker killed with its parent
only once CPython had started and imported this package (1-2 s on a loaded machine), and a
SIGTERM that landed between a worker's start and the hand-off of its start data left that
worker to print `EOFError: Ran out of input`.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import mbrl_tools.core.lifeline as lifeline
from mbrl_tools.runners.pool import map_jobs

linux_only = pytest.mark.skipif(
    lifeline._BOUND_CONTEXT is None or not sys.platform.startswith("linux"),
    reason="PR_SET_PDEATHSIG and /proc are Linux's",
)


def _workers(parent: int) -> list[int]:
    """The parent's spawned workers (their command line names multiprocessing's fork flag)."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            if (
                d.name.isdigit()
                and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == parent
                and b"--multiprocessing-fork" in (d / "cmdline").read_bytes()
            ):
                found.append(int(d.name))
        except (OSError, IndexError, ValueError):
            pass
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@linux_only
def test_workers_die_with_a_killed_parent_while_python_itself_starts(tmp_path):
    """The workers' start-up is held for 60 s in `sitecustomize` (before any of their own code,
    as a slow CPython start is): a kill -9 of the parent then ends them at once."""
    slow = tmp_path / "slow"
    slow.mkdir()
    (slow / "sitecustomize.py").write_text(
        textwrap.dedent("""\
        import sys, time
        if "--multiprocessing-fork" in sys.argv:
            time.sleep(60)
        """)
    )
    (tmp_path / "parent.py").write_text(
        textwrap.dedent("""\
        from mbrl_tools.runners.pool import map_jobs
        if __name__ == "__main__":
            list(map_jobs(abs, [-1, -2, -3], 2))
        """)
    )
    env = dict(
        os.environ,
        OMP_NUM_THREADS="1",
        PYTHONPATH=os.pathsep.join([str(slow), os.environ.get("PYTHONPATH", "")]),
    )
    parent = subprocess.Popen(
        [sys.executable, str(tmp_path / "parent.py")], env=env, stderr=subprocess.PIPE
    )
    try:
        deadline, workers = time.monotonic() + 120, []
        while time.monotonic() < deadline and parent.poll() is None and len(workers) < 2:
            workers = _workers(parent.pid)
            time.sleep(0.01)
        assert len(workers) == 2, "the workers never started"
        parent.kill()
        parent.wait()
        deadline = (
            time.monotonic() + 5
        )  # the kernel's SIGKILL: milliseconds; the sleep holds them 60 s
        while time.monotonic() < deadline and any(map(_alive, workers)):
            time.sleep(0.02)
        assert not [w for w in workers if _alive(w)], "workers outlived their killed parent"
    finally:
        for w in _workers(parent.pid) + [parent.pid]:
            if _alive(w):
                os.kill(w, signal.SIGKILL)
        parent.wait()


@linux_only
def test_a_sigterm_while_a_worker_starts_is_held_until_it_has_its_start_data(monkeypatch, capfd):
    """SIGTERM right after the first worker's process exists, before its start data is written:
    the handler runs once the start is complete, and the stopped worker says nothing."""
    started = []
    real = lifeline._start_child

    def start_then_signal(*args):
        child = real(*args)
        started.append(child)
        if len(started) == 1:
            signal.raise_signal(signal.SIGTERM)
        return child

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    monkeypatch.setattr(lifeline, "_start_child", start_then_signal)
    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        with pytest.raises(KeyboardInterrupt):
            list(map_jobs(abs, [-1, -2, -3], 2))
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert len(started) == 1  # stopped before the second worker was started
    started[0].wait(timeout=30)
    assert started[0].returncode in (
        -signal.SIGTERM,
        -signal.SIGKILL,
    )  # stopped by the pool, not by an EOFError
    err = capfd.readouterr().err
    assert "EOFError" not in err and "Traceback" not in err, err


def _ignores(pid: int, signum: int) -> bool:
    """Whether process `pid` ignores `signum` (/proc/PID/status, SigIgn: a hexadecimal mask)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    raise AssertionError(f"no SigIgn line for {pid}")


@linux_only
def test_a_ctrl_c_while_workers_start_stops_the_pool_once_they_exist(monkeypatch):
    """SIGINT right after the first worker's process exists: the pool still starts the second,
    then the held SIGINT raises KeyboardInterrupt in the parent; the workers ignore SIGINT
    from their exec on (so a Ctrl-C to the process group is the parent's alone)."""
    started = []
    real = lifeline._start_child

    def start_then_interrupt(*args):
        child = real(*args)
        started.append((child, _ignores(child.pid, signal.SIGINT)))
        if len(started) == 1:
            signal.raise_signal(signal.SIGINT)
        return child

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    monkeypatch.setattr(lifeline, "_start_child", start_then_interrupt)
    previous = signal.signal(signal.SIGINT, interrupt)
    try:
        with pytest.raises(KeyboardInterrupt):
            list(map_jobs(abs, [-1, -2, -3], 2))
        assert signal.getsignal(signal.SIGINT) is interrupt  # the parent's handler is back
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(started) == 2  # held until both workers were started
    assert [ignores for _, ignores in started] == [True, True]
    for child, _ in started:
        child.wait(timeout=30)  # stopped by the pool


def test_signals_held_delivers_each_held_signal_once_after_the_block():
    came = []
    previous = signal.signal(signal.SIGUSR1, lambda s, f: came.append(s))
    try:
        with lifeline.signals_held((signal.SIGUSR1,)):
            signal.raise_signal(signal.SIGUSR1)
            signal.raise_signal(signal.SIGUSR1)
            assert came == []
        assert came == [signal.SIGUSR1]
        with lifeline.signals_held((signal.SIGUSR1,)):
            pass
        assert came == [signal.SIGUSR1]
    finally:
        signal.signal(signal.SIGUSR1, previous)


@linux_only
def test_a_bound_process_is_reaped_with_its_exit_code():
    """(The pool's results through bound workers: tests/runners/test_backend.py, collect's tests.)"""
    context = lifeline.spawn_context()
    process = context.Process(target=os._exit, args=(7,))
    process.start()
    process.join(timeout=60)
    assert process.exitcode == 7
