"""`compare`: one sitting, its runs launched as `mbrl` child processes, `--jobs N` at once.

Under --out's lock the study is planned again (what is done is read there), compare.json
records the sitting before the first run starts and after the last ends, and each run's
output goes to OUT/logs/ROW-seedS.log. A child dies with the comparison (Linux's
parent-death signal) and gets OMP_NUM_THREADS=1 when several run at once; Ctrl-C sends the
running children SIGINT, so each keeps its last checkpoint. The first failing run stops
the launching of new ones; the table is then rebuilt from the finished runs and the
failure reported in one line.
"""

from __future__ import annotations

import datetime as _dt
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

from mbrl_tools.core.artifacts import recorded_command
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, atomic_write_text, dumps_json
from mbrl_tools.stages.transfer_compare.config import CompareConfig, validate
from mbrl_tools.stages.transfer_compare.manifest import MANIFEST, _check_out, _manifest, study
from mbrl_tools.stages.transfer_compare.plan import CompareResult, Job, _refuse_stale, plan
from mbrl_tools.stages.transfer_compare.reuse import check_reuse_from, copy_run
from mbrl_tools.stages.transfer_compare.rows import Row
from mbrl_tools.stages.transfer_compare.run_state import (
    _clear_leftovers,
    _start_over,
    finished,
    run_progress,
)
from mbrl_tools.stages.transfer_compare.table import _write_table, table_only_compare


def _die_with_parent() -> None:
    """In the child, before exec: Linux kills it when the comparison dies (kill -9 included)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child_env(jobs: int) -> dict[str, str]:
    env = dict(os.environ)
    if jobs > 1:
        env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _last_line(path: Path) -> str:
    try:
        lines = [line for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def cli_module() -> str:
    """The module that runs `mbrl` in a child process: the installed CLI package
    (`mbrl_tools_cli`, the repository's `cli/` folder under its installed name), else the
    checkout's `cli` (a source tree run from its root without an install)."""
    import importlib.util

    return "mbrl_tools_cli" if importlib.util.find_spec("mbrl_tools_cli") is not None else "cli"


def compare(
    config: CompareConfig,
    *,
    resume: bool = False,
    dry_run: bool = False,
    force: bool = False,
    table_only: bool = False,
    callback: Callable[[str, Job], None] | None = None,
    poll_seconds: float = 0.2,
) -> CompareResult:
    """Run (or print, with `dry_run`) this sitting of the comparison and rebuild its table;
    `table_only`: rebuild the table only. See the package docstring."""
    callback = callback or (lambda event, job: None)
    if table_only:
        if (
            dry_run
            or force
            or config.only_rows is not None
            or config.only_seeds is not None
            or config.reuse_from is not None
        ):
            raise MbrlError(
                "--table-only launches nothing: not with --dry-run, --force, --only-rows, "
                "--only-seeds or --reuse-from"
            )
        return table_only_compare(config, callback)
    config = study(config)
    rows = validate(config)
    check_reuse_from(config)
    jobs = plan(config, rows, force=force)
    if dry_run:
        return CompareResult(jobs)
    _refuse_stale(jobs, config.steps)
    # one comparison per --out; its runs lock their own directories
    with OutputLock(Path(config.out)):
        sittings = _check_out(config, resume)
        jobs = plan(config, rows, force=force)  # what is done is read under the lock
        _refuse_stale(jobs, config.steps)
        return _compare_locked(config, rows, jobs, sittings, callback, poll_seconds)


def _compare_locked(
    config: CompareConfig,
    rows: tuple[Row, ...],
    jobs: list[Job],
    sittings: list[dict[str, Any]],
    callback: Callable[[str, Job], None],
    poll_seconds: float,
) -> CompareResult:
    """compare's work under --out's lock (the jobs planned under it: what is done is read there)."""
    root = Path(config.out)
    (root / "logs").mkdir(parents=True, exist_ok=True)
    reused = [j for j in jobs if j.selected and j.state == "reuse"]
    pending = [j for j in jobs if j.selected and j.state not in ("done", "reuse")]
    sitting: dict[str, Any] = {
        "created": _now(),
        "command": recorded_command(),
        "launched": [j.name for j in pending],
        "reused": [],
        "finished": [],
        "failed": [],
        "ended": None,
    }
    other = Path(str(config.reuse_from))
    for job in reused:  # another comparison's finished scratch runs (--reuse-from)
        sitting["reused"].append(
            copy_run(job.reuse_from, job.out, other / "logs" / job.log.name, job.log)
        )
        job.state, job.reached = "done", run_progress(job.out)[0]
        callback("reused", job)
    # one that launched or copied nothing is not one
    sittings = sittings + ([sitting] if pending or reused else [])
    atomic_write_text(root / MANIFEST, dumps_json(_manifest(config, jobs, sittings)) + "\n")
    for job in jobs:
        if job.state == "done" and job not in reused:
            callback("skip", job)
        elif not job.selected:
            callback("later", job)
        elif job.not_reused:
            callback("not-reused", job)
    running: dict[int, tuple[Job, subprocess.Popen, Any]] = {}
    env = _child_env(config.jobs)
    failed: Job | None = None
    result = CompareResult(jobs)
    try:
        while pending or running:
            while pending and len(running) < config.jobs and failed is None:
                job = pending.pop(0)
                if job.state == "restart":
                    _start_over(job.out)
                elif job.state == "fresh":
                    _clear_leftovers(job.out)
                log = open(job.log, "a")
                log.write(f"$ {job.shell}\n")
                log.flush()
                proc = subprocess.Popen(
                    [sys.executable, "-m", cli_module(), *job.args],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    env=env,
                    preexec_fn=_die_with_parent,
                )
                running[proc.pid] = (job, proc, log)
                callback("start", job)
            if failed is not None:
                pending.clear()
            for pid, (job, proc, log) in list(running.items()):
                code = proc.poll()
                if code is None:
                    continue
                log.close()
                del running[pid]
                job.returncode = code
                job.reached = run_progress(job.out)[0] if (job.out / "run.json").is_file() else None
                if code == 0 and finished(job.out, config.steps):
                    job.state = "done"
                    sitting["finished"].append(job.name)
                    callback("done", job)
                else:
                    failed = failed or job
                    sitting["failed"].append(job.name)
                    callback("failed", job)
            if running:
                time.sleep(poll_seconds)
    except BaseException:
        for job, proc, log in running.values():  # Ctrl-C: the children keep their last checkpoint
            proc.send_signal(signal.SIGINT)
        for job, proc, log in running.values():
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            log.close()
        sitting["ended"] = "interrupted"
        raise
    finally:
        sitting["ended"] = sitting["ended"] or _now()
        atomic_write_text(root / MANIFEST, dumps_json(_manifest(config, jobs, sittings)) + "\n")
    source = {"run": config.source_run, "model": config.model, "proposal": config.proposal}
    if any(j.state == "done" for j in jobs):
        result.table = _write_table(config, rows, jobs, source)
    if failed is not None:
        made = "; the table has the finished runs" if result.table is not None else ""
        raise MbrlError(
            f"row {failed.row.name} seed {failed.seed} failed (exit {failed.returncode}): "
            f"{_last_line(failed.log)} (log: {failed.log}){made}; fix it and rerun with --resume"
        )
    return result
