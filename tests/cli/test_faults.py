"""Issue 30's fault cases that the first round left open: a full disk is one line and leaves
nothing that blocks a rerun (cases 5, 6, 14), workers that are still starting die with their
parent (case 8). A full disk is injected (OSError(ENOSPC) from the low-level writes) except in
one end-to-end run under a real file-size limit (RLIMIT_FSIZE: EFBIG), which needs no root.

The two tests that run `mbrl` as real processes (the file-size limit, the kill -9 while
workers start) are marked `faults`: out of the default run (about 10 s of CPU each, and
minutes of wall time on loaded cores), run by `.ci/run` as its own step (`pytest -m faults`)."""

from __future__ import annotations

import errno
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import mbrl_tools.data.journal as journal
from mbrl_tools.core.artifacts import load_checkpoint, save_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.writes import (
    DiskFullError,
    atomic_write_text,
    disk_full_line,
    disk_full_reason,
)
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogFile, LogWriter

MBRL = Path(sys.executable).with_name("mbrl")
FULL = "no space left on device writing "


def _spec():
    from mbrl_tools.envs.registry import make_task

    return make_task("point-mass-reach").spec


SPEC = _spec()
META = {"task": "point-mass-reach", "task_config": {}, "task_spec": SPEC.to_json()}


def _episode(index: int, length: int = 20) -> Episode:
    """An episode of the point-mass spec, values from a seeded generator."""
    rng = np.random.default_rng(index)
    obs = {
        g.name: rng.normal(size=(length + 1, *g.shape)).astype(np.float32)
        for g in SPEC.observation_groups
    }
    return Episode(
        index=index,
        seed=index,
        observations=obs,
        actions=rng.normal(size=(length, SPEC.action_size)).astype(np.float32),
        rewards=np.ones(length, np.float32),
        discounts=np.ones(length, np.float32),
        log_probs=np.zeros(length, np.float32),
        physics_states=rng.normal(size=(length + 1, SPEC.physics_state_size)),
        task_states=np.zeros((length + 1, SPEC.task_state_size)),
        info={},
    )


def _no_space_after(monkeypatch, calls: int) -> None:
    """Make the journaled file's data writes fail with ENOSPC after `calls` of them."""
    real, count = os.pwrite, [0]

    def pwrite(fd, data, offset):
        count[0] += 1
        if count[0] > calls:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data, offset)

    monkeypatch.setattr(journal, "_pwrite", pwrite)


def test_disk_full_is_recognised_by_errno_by_text_and_through_causes():
    assert disk_full_reason(OSError(errno.ENOSPC, "x")) == "no space left on device"
    assert "quota" in disk_full_reason(OSError(errno.EDQUOT, "x"))
    assert "file size limit" in disk_full_reason(OSError(errno.EFBIG, "x"))
    assert disk_full_reason(
        RuntimeError("Can't decrement id ref count (file write failed: errno = 28, ...)")
    )
    try:  # torch's own writer: "[enforce fail at inline_container.cc]" with the OSError only as its context
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError:
            raise RuntimeError(
                "[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598"
            )
    except RuntimeError as exc:
        assert disk_full_reason(exc) == "no space left on device"
    assert (
        disk_full_reason(OSError(errno.EACCES, "x")) is None
        and disk_full_reason(ValueError("x")) is None
    )
    assert disk_full_line(OSError(errno.ENOSPC, "No space", "/x/f.png")) == FULL + "/x/f.png"
    assert str(DiskFullError("/x/m.pt")) == FULL + "/x/m.pt"


@pytest.mark.parametrize("cut_after", range(0, 40, 3))
def test_an_append_cut_anywhere_leaves_the_log_bit_for_bit_as_before(
    tmp_path, monkeypatch, cut_after
):
    """Case 6: a disk filling during an append left a log no command could open."""
    path = tmp_path / "log.h5"
    writer = LogWriter(path, META)
    for i in range(2):
        writer.write(_episode(i))
    before = path.read_bytes()
    _no_space_after(monkeypatch, cut_after)
    try:
        writer.write(_episode(2, length=400))
    except DiskFullError as exc:
        assert (
            str(exc)
            == f"{FULL}{path}; 2 finished episodes kept: free space and rerun with --resume"
        )
        assert path.read_bytes() == before and not journal.journal_path(path).exists()
    else:  # the append needed fewer writes than `cut_after`: whole
        assert len(LogFile(path)) == 3
    monkeypatch.undo()
    writer.write(_episode(3))
    assert {e.index for e in LogFile(path).episodes()} >= {0, 1, 3}


def test_a_log_cut_by_a_kill_reads_as_before_and_resume_repairs_it(tmp_path, monkeypatch):
    """A writer killed mid-append (no chance to undo): readers see the log as it was, a rerun
    without --resume says the last write was cut, --resume puts it back bit for bit."""
    import mbrl_tools.data.logs as logs

    path = tmp_path / "log.h5"
    writer = LogWriter(path, META)
    for i in range(3):
        writer.write(_episode(i))
    before = path.read_bytes()
    _no_space_after(monkeypatch, 6)
    monkeypatch.setattr(
        logs, "undo", lambda p: False
    )  # as if killed: the journal stays, the file is cut
    with pytest.raises(DiskFullError):
        writer.write(_episode(3, length=400))
    monkeypatch.undo()
    assert journal.journal_path(path).exists() and path.read_bytes() != before
    assert [e.index for e in LogFile(path).episodes()] == [
        0,
        1,
        2,
    ]  # through the journal, nothing written
    with pytest.raises(MbrlError, match="its last write was cut; --resume repairs it"):
        LogWriter(path, META)
    LogWriter(path, META, resume=True)
    assert path.read_bytes() == before and not journal.journal_path(path).exists()


def test_a_log_cut_before_its_first_episode_leaves_nothing(tmp_path, monkeypatch):
    """Case 5: a 6 KB stub that a rerun refused and no command could read."""
    path = tmp_path / "log.h5"
    _no_space_after(monkeypatch, 2)
    with pytest.raises(
        DiskFullError, match="0 finished episodes kept: free space and rerun the same command"
    ):
        LogWriter(path, META).write(_episode(0))
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    LogWriter(path, META).write(_episode(0))  # the rerun is not refused
    assert len(LogFile(path)) == 1


def test_a_checkpoint_or_json_cut_by_a_full_disk_keeps_the_old_one(tmp_path, monkeypatch):
    """Case 14: train-model said `unexpected RuntimeError: [enforce fail at inline_container.cc:672]`."""
    import mbrl_tools.core.artifacts as artifacts

    path = tmp_path / "m.pt"
    save_checkpoint(path, {"kind": "x"}, {"w": 1})
    atomic_write_text(tmp_path / "run.json", "{}")

    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(artifacts._Writes, "write", full)
    with pytest.raises(DiskFullError) as info:
        save_checkpoint(path, {"kind": "x"}, {"w": 2})
    assert str(info.value) == FULL + str(path)
    assert load_checkpoint(path)["state"] == {"w": 1}
    monkeypatch.setattr(Path, "write_text", lambda self, text: full(None, text))
    with pytest.raises(DiskFullError, match=FULL + ".*run.json"):
        atomic_write_text(tmp_path / "run.json", '{"new": 1}')
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt", "run.json"]  # no temporaries left


@pytest.fixture(scope="module")
def point_log(tmp_path_factory):
    from mbrl_tools.stages.collect import collect

    path = tmp_path_factory.mktemp("logs") / "point.h5"
    collect("point-mass-reach", "gaussian:1.0", 3, path, seed=0, task_config={"episode_steps": 10})
    return path


@pytest.mark.parametrize("command", ["train-model", "train-proposal"])
def test_training_onto_a_full_disk_is_one_line(tmp_path, mbrl, monkeypatch, point_log, command):
    import mbrl_tools.core.artifacts as artifacts

    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(artifacts._Writes, "write", full)
    out = tmp_path / "m.pt"
    code, _, err = mbrl(
        command,
        "--task",
        "point-mass-reach",
        "--data",
        point_log,
        "--out",
        out,
        "--steps",
        "2",
        "--eval-every",
        "1",
        "--batch-size",
        "4",
        "--device",
        "cpu",
        "--hidden",
        "8",
    )
    assert (code, err) == (2, f"error: {FULL}{out}\n")
    assert list(tmp_path.iterdir()) == []


def test_an_unwrapped_write_is_still_one_line(mbrl, monkeypatch, point_log, tmp_path):
    """The CLI's last line of defence: a full disk that no stage wrapped (here `mbrl data info
    --json` made to fail in its print) is said as one, not as `unexpected OSError`."""
    import cli.data

    def full(data):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "stdout"))

    monkeypatch.setattr(cli.data, "print_json", full)
    code, _, err = mbrl("data", "info", point_log, "--json")
    assert (code, err) == (2, f"error: {FULL}{tmp_path / 'stdout'}\n")


def _limit_file_size(limit: int):
    def limit_it() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return limit_it


@pytest.mark.faults
def test_collect_under_a_real_file_size_limit_is_one_line_and_resumes(tmp_path):
    """End to end with no injection: `ulimit -f` makes the kernel refuse the write (EFBIG; the
    CLI ignores SIGXFSZ, which would otherwise kill it with a core dump)."""
    out = tmp_path / "log.h5"
    args = [
        str(MBRL),
        "collect",
        "--task",
        "point-mass-reach",
        "--episodes",
        "5",
        "--out",
        str(out),
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    limited = subprocess.run(
        args,
        capture_output=True,
        text=True,
        env=env,
        preexec_fn=_limit_file_size(30_000),
        timeout=300,
    )
    assert limited.returncode == 2, limited.stderr
    line = limited.stderr.strip().splitlines()[-1]
    assert line.startswith(
        f"error: no space left on device (file size limit exceeded) writing {out}; "
    ), line
    assert "Traceback" not in limited.stderr and "finished episode" in line
    kept = len(LogFile(out))
    assert 1 <= kept < 5 and sorted(p.name for p in tmp_path.iterdir()) == [
        "log.h5"
    ]  # no temporaries
    resumed = subprocess.run(
        args + ["--resume"], capture_output=True, text=True, env=env, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr
    assert len(LogFile(out)) == 5


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        try:
            if (
                d.name.isdigit()
                and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid
            ):
                kids.append(int(d.name))
        except (OSError, IndexError, ValueError):
            pass
    return kids


def _cmdline(pid: int) -> bytes:
    """A process's command line; empty once it has exited (a child may end between listing and reading)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _alive(pid: int) -> bool:
    try:
        return "Z" not in (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1][:3])
    except OSError:
        return False


@pytest.mark.faults
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_workers_still_starting_die_with_a_killed_parent_and_leave_no_stub(tmp_path, mbrl):
    """Case 8: kill -9 to `collect --workers 2` while its workers import: they were orphaned for
    seconds and a 0-episode stub refused the rerun."""
    out = tmp_path / "log.h5"
    parent = subprocess.Popen(
        [
            str(MBRL),
            "collect",
            "--task",
            "point-mass-reach",
            "--episodes",
            "4",
            "--workers",
            "2",
            "--out",
            str(out),
        ],
        stderr=subprocess.DEVNULL,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
    )
    deadline, workers = time.monotonic() + 120, []
    while time.monotonic() < deadline and parent.poll() is None and not workers:
        workers = [k for k in _children(parent.pid) if b"multiprocessing.spawn" in _cmdline(k)]
        time.sleep(0.005)
    assert workers, "the workers never started"
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = (
        time.monotonic() + 20
    )  # their start-up to this package's first import, on a loaded machine
    while time.monotonic() < deadline and any(map(_alive, workers)):
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)], "workers outlived their killed parent"
    assert not out.exists() or len(LogFile(out)) > 0  # no 0-episode stub
    code, _, err = mbrl(
        "collect",
        "--task",
        "point-mass-reach",
        "--episodes",
        "4",
        "--out",
        out,
        *(["--resume"] if out.exists() else []),
    )
    assert code == 0, err
