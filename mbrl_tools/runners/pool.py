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

Job = TypeVar("Job")



def _die_with_parent(parent: int) -> None:
    """End this worker when its parent dies: PR_SET_PDEATHSIG on Linux, and a watchdog thread."""
    import signal
    import sys
    import threading
    import time

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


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
    _die_with_parent(parent)
    os.environ["OMP_NUM_THREADS"] = str(threads)  # for libraries loaded after this point
    import torch

    torch.set_num_threads(threads)


def with_threads(job: Job, threads: int) -> Job:
    """`job` with its `threads` field set, when it has one (a dataclass such as EpisodeJob)."""
    has = dataclasses.is_dataclass(job) and any(f.name == "threads" for f in dataclasses.fields(job))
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
    # spawn: torch and MuJoCo's thread pools do not survive fork reliably.
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                               initargs=(threads, os.getpid()))
    try:
        # Workers start ignoring SIGINT (an ignored signal stays ignored across exec), so a
        # Ctrl-C while they import is the parent's alone: one message, no worker traceback.
        with _sigint_ignored():
            futures = {pool.submit(fn, with_threads(job, threads)): job for job in jobs}
        for future in as_completed(futures):
            yield futures[future], future.result()
    except BaseException:
        # A failure, Ctrl-C or a closed generator: stop the workers now, not after their jobs.
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
