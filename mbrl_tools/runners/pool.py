"""The local process pool: map a job function over worker processes, cores shared among them.

`map_jobs(fn, jobs, workers)` yields (job, result) in completion order; with one worker it
runs in-process. Each worker gets `threads` = cores // workers, set as OMP_NUM_THREADS in
the worker before anything imports torch, and passed to the jobs explicitly (their
`threads` field) for MuJoCo. `runners/ray_backend.map_tasks` is the same function on Ray;
`runners/backend.Backend` picks one.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
import dataclasses
from typing import Any, Callable, Iterator, TypeVar

from mbrl_tools.core.lifeline import (
    WORKER_PARENT_ENV,
    die_with_parent,
    spawn_context,
    workers_ignore_sigint,
)

_die_with_parent = die_with_parent  # the name runners/actors.py uses

Job = TypeVar("Job")


def _init_worker(threads: int, parent: int) -> None:
    """Share the machine's cores among workers: torch threads per process (MuJoCo's via the job).

    Ctrl-C goes to the parent alone (it shuts the pool down and reports once), and a worker
    never outlives its parent. The environment variable alone is too late for torch: a
    spawned worker first re-imports the parent's `__main__` (the `mbrl` script imports the
    CLI, hence torch), and OpenMP reads OMP_NUM_THREADS when torch loads, so every worker ran
    one spinning OpenMP thread per core (2 workers x 2 threads on 2 cores: 11x slower).
    Set torch's count directly.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)  # done already when the package was imported (core/lifeline.py)
    os.environ["OMP_NUM_THREADS"] = str(threads)  # for libraries loaded after this point
    import torch

    torch.set_num_threads(threads)


def with_threads(job: Job, threads: int) -> Job:
    """`job` with its `threads` field set, when it has one (a dataclass such as EpisodeJob)."""
    has = dataclasses.is_dataclass(job) and any(
        f.name == "threads" for f in dataclasses.fields(job)
    )
    return dataclasses.replace(job, threads=threads) if has else job  # type: ignore[type-var]


def map_jobs(fn: Callable[[Job], Any], jobs: list[Job], workers: int) -> Iterator[tuple[Job, Any]]:
    """(job, fn(job)) pairs in completion order; in-process for one worker.

    Jobs that have a `threads` field get the worker's share of the cores in it.
    """
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield job, fn(job)
        return
    workers = min(workers, len(jobs))
    threads = max(1, (os.cpu_count() or 1) // workers)
    # spawn: torch and MuJoCo's thread pools do not survive fork reliably; bound to this
    # process from the workers' first instruction on (core/lifeline.spawn_context).
    context = spawn_context()
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_init_worker,
        initargs=(threads, os.getpid()),
    )
    started = set(multiprocessing.active_children())
    try:
        # Workers start ignoring SIGINT, so a Ctrl-C while they import is the parent's alone (one
        # message, no worker traceback); the parent holds one that comes while they start, and
        # it stops the command once they exist (core/lifeline.workers_ignore_sigint).
        # They start naming their parent, so that they die with it from their first import
        # of this package on, long before the initializer runs (core/lifeline.py).
        with workers_ignore_sigint(), _worker_parent_named():
            futures = {pool.submit(fn, with_threads(job, threads)): job for job in jobs}
        for future in as_completed(futures):
            yield futures[future], future.result()
    except BaseException:
        # A failure, Ctrl-C or a closed generator: stop the workers now, not after their jobs,
        # also those a signal caught while they were being started (the pool did not list them yet).
        _stop(
            list(getattr(pool, "_processes", {}).values())
            + [p for p in multiprocessing.active_children() if p not in started]
        )
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


@contextlib.contextmanager
def _worker_parent_named() -> Iterator[None]:
    """WORKER_PARENT_ENV set to this process while the pool starts its workers (they inherit it)."""
    previous = os.environ.get(WORKER_PARENT_ENV)
    os.environ[WORKER_PARENT_ENV] = str(os.getpid())
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(WORKER_PARENT_ENV, None)
        else:
            os.environ[WORKER_PARENT_ENV] = previous


def _stop(processes: list[Any], grace_s: float = 1.0) -> None:
    """SIGTERM every process, then SIGKILL those still running after `grace_s`."""
    import time

    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    deadline = time.monotonic() + grace_s
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
