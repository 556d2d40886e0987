"""Issue 30 cases 9 and 10, with real process groups: SIGTERM is handled like Ctrl-C (one
`error:` line, exit 143, workers stopped, the output resumable), and a second Ctrl-C (or
one to the whole process group) never prints a traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from mbrl_tools.data.logs import LogFile

# Signals timed against real worker processes: run serially in .ci/run's fault step, where no
# other test competes for the two cores (in the parallel default run they failed now and then
# with a command that stalled or was slow to stop, and passed alone).
pytestmark = pytest.mark.faults

# tests/stages/test_finetune.py's tiny walker run
TINY = [
    "--task",
    "walker-walk",
    "--variant",
    "mpo",
    "--episode-steps",
    "50",
    "--critic-hidden",
    "32,32",
    "--policy-hidden",
    "32,32",
    "--batch-size",
    "16",
    "--sequence-length",
    "5",
    "--min-replay",
    "100",
    "--eval-every",
    "100",
    "--eval-episodes",
    "2",
    "--metrics-every",
    "5",
    "--seed",
    "3",
    "--precision",
    "fp32",
]  # pinned: a stopped run resumes bit for bit
COLLECT = [
    "collect",
    "--task",
    "ant-walk-forward",
    "--policy",
    "uniform",
    "--episodes",
    "60",
    "--episode-steps",
    "200",
    "--workers",
    "2",
]


def _start(tmp_path, *args):
    return subprocess.Popen(
        [sys.executable, "-m", "cli", *map(str, args)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
        cwd=tmp_path,
        preexec_fn=_default_signals,
    )


def _default_signals() -> None:
    """The child starts with default Ctrl-C/SIGTERM dispositions, as from a terminal: an earlier
    test in the same worker process may have left them ignored, and an ignored disposition is
    inherited through exec (the CLI then leaves it alone, as it must for `nohup` and `&`)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _wait_for(ready, proc, seconds=120.0):
    """Until `ready()` (the workers are past their imports and have finished episodes)."""
    from mbrl_tools.core.errors import MbrlError

    deadline = time.time() + seconds
    while time.time() < deadline and proc.poll() is None:
        try:
            if ready():
                return
        except (MbrlError, OSError):  # not written yet
            pass
        time.sleep(0.1)
    raise AssertionError(
        f"the command ended or stalled before it could be signalled: {proc.poll()}"
    )


def _episodes(out, n):
    return lambda: out.exists() and len(LogFile(out)) >= n


def _finish(proc):
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, err


def _alive_in_group(pgid, within: float = 5.0):
    """The group's live processes once they had `within` seconds to go: a child the kernel or
    the parent has just signalled (or multiprocessing's resource tracker, which leaves when
    the parent's pipe closes) can show as running for a moment after the parent's exit."""
    deadline = time.monotonic() + within
    while True:
        out = subprocess.run(
            ["ps", "-o", "pid=,stat=", "-g", str(pgid)], capture_output=True, text=True
        ).stdout
        alive = [
            line
            for line in out.splitlines()
            if line.split() and not line.split()[1].startswith("Z")
        ]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


def _one_error_line(err, line):
    assert "Traceback" not in err and "Exception ignored" not in err and "leaked" not in err, err
    errors = [x for x in err.splitlines() if x.startswith("error:")]
    assert errors == [line], err


def test_sigterm_stops_collect_like_ctrl_c_and_the_log_resumes(tmp_path):
    out = tmp_path / "log.h5"
    proc = _start(tmp_path, *COLLECT, "--out", out)
    _wait_for(_episodes(out, 2), proc)
    os.kill(proc.pid, signal.SIGTERM)
    code, err = _finish(proc)
    assert code == 143, err
    _one_error_line(err, "error: terminated (SIGTERM)")
    assert _alive_in_group(proc.pid) == []  # the workers went with it
    indices = sorted(e.index for e in LogFile(out).episodes())
    assert 2 <= len(indices) < 60
    wanted = indices[-1] + 1  # (episodes finish out of order: some below the last may be missing)
    resumed = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli",
            *COLLECT[:6],
            str(wanted),
            "--episode-steps",
            "200",
            "--out",
            str(out),
            "--resume",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"this run: {wanted - len(indices)} episodes" in resumed.stdout, resumed.stdout
    assert sorted(e.index for e in LogFile(out).episodes()) == list(range(wanted))


@pytest.mark.parametrize("to_group, gaps", [(True, (0.05,)), (False, (0.05,)), (True, (0.01, 0.2))])
def test_a_second_ctrl_c_never_prints_a_traceback(tmp_path, to_group, gaps):
    out = tmp_path / "log.h5"
    proc = _start(tmp_path, *COLLECT, "--out", out)
    _wait_for(_episodes(out, 2), proc)
    for gap in (*gaps, 0.0):
        (os.killpg if to_group else os.kill)(proc.pid, signal.SIGINT)
        time.sleep(gap)
    code, err = _finish(proc)
    assert code == 130, err
    _one_error_line(err, "error: interrupted")
    assert len(LogFile(out)) < 60


def test_sigterm_stops_finetune_with_actors_and_it_resumes(tmp_path):
    run = tmp_path / "run"
    proc = _start(tmp_path, "finetune", *TINY, "--steps", "100000", "--actors", "2", "--out", run)
    metrics = run / "metrics.jsonl"
    _wait_for(lambda: metrics.read_text().count('"actor"') >= 2, proc)  # the actors run episodes
    os.killpg(proc.pid, signal.SIGTERM)  # the whole group, as a job scheduler does
    code, err = _finish(proc)
    assert code == 143, err
    _one_error_line(err, "error: terminated (SIGTERM)")
    assert _alive_in_group(proc.pid) == []
    resumed = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli",
            "finetune",
            *TINY,
            "--steps",
            "100",
            "--out",
            str(run),
            "--resume",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
    )
    assert resumed.returncode == 0, resumed.stderr


def test_a_sigterm_while_the_interpreter_exits_after_a_command_prints_nothing(tmp_path):
    """A SIGTERM that lands in the exit callbacks of a command that used workers: it printed a
    KeyboardInterrupt traceback (`Exception ignored in sys.unraisablehook`) and cut
    multiprocessing's finalisers short."""
    script = tmp_path / "exit_term.py"
    script.write_text(
        "import atexit, signal\n"
        "import cli.main as m\n"
        "from mbrl_tools.runners.pool import map_jobs\n"
        "def command(argv=None, *, keep_handlers=False):\n"
        "    m._stop_on_signals()  # as main() leaves them for the console script\n"
        "    list(map_jobs(abs, [-1, -2, -3], 2))\n"
        "    return 0\n"
        "if __name__ == '__main__':\n"
        "    m.main = command\n"
        "    atexit.register(lambda: signal.raise_signal(signal.SIGTERM))  # the first exit callback to run\n"
        "    m.console_main()\n"
    )
    done = subprocess.run(
        [sys.executable, str(script)],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
    )
    assert (done.returncode, done.stderr) == (0, "")
