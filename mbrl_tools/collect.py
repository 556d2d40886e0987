"""`mbrl collect`: run a behaviour policy for N episodes in parallel and log them to HDF5."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Iterator

from mbrl_tools.artifacts import make_metadata
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogWriter
from mbrl_tools.errors import MbrlError
from mbrl_tools.policies.behaviour import validate_policy_spec
from mbrl_tools.rollout import EpisodeJob, cached_task, run_episode


def _init_worker(threads: int) -> None:
    """Share the machine's cores among workers: torch and MuJoCo threads per process.

    The environment variable alone is too late: a spawned worker first re-imports the
    parent's `__main__` (the `mbrl` script imports the CLI, hence torch), and OpenMP reads
    OMP_NUM_THREADS when torch loads, so every worker ran one spinning OpenMP thread per
    core (2 workers x 2 threads on 2 cores: 11x slower). Set torch's count directly.
    """
    os.environ["MBRL_WORKER_THREADS"] = str(threads)
    os.environ["OMP_NUM_THREADS"] = str(threads)  # for libraries loaded after this point
    import torch

    torch.set_num_threads(threads)


def map_episodes(jobs: list[EpisodeJob], workers: int) -> Iterator[tuple[EpisodeJob, Episode]]:
    """(job, episode) pairs in completion order; in-process for one worker."""
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield job, run_episode(job)
        return
    workers = min(workers, len(jobs))
    threads = max(1, (os.cpu_count() or 1) // workers)
    # spawn: torch and MuJoCo's thread pools do not survive fork reliably.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker,
                             initargs=(threads,)) as pool:
        futures = {pool.submit(run_episode, job): job for job in jobs}
        try:
            for future in as_completed(futures):
                yield futures[future], future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def collect(task_name: str, policy_spec: str, episodes: int, out: str | os.PathLike, *,
            seed: int = 0, workers: int = 1, resume: bool = False,
            task_config: dict[str, Any] | None = None,
            on_episode: Callable[[Episode], None] | None = None,
            parents: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Collect `episodes` episodes into `out`; returns what was done.

    With `resume`, episodes already in `out` are kept and only the missing indices run.
    """
    if episodes < 1:
        raise MbrlError(f"--episodes must be at least 1, got {episodes}")
    if workers < 1:
        raise MbrlError(f"--workers must be at least 1, got {workers}")
    task_config = dict(task_config or {})
    task = cached_task(task_name, task_config)
    validate_policy_spec(policy_spec, task)
    metadata = make_metadata(
        "log", task_name, task.spec.to_json(), seeds={"base_seed": seed, "derivation": "SeedSequence([seed, index])"},
        parents=parents, policy=policy_spec, episodes_requested=episodes)
    writer = LogWriter(out, metadata, resume=resume)
    if resume and writer.metadata.get("policy") != policy_spec:
        raise MbrlError(f"{out}: cannot resume, it was collected with policy "
                        f"{writer.metadata.get('policy')!r}, not {policy_spec!r}")
    if resume and writer.metadata.get("seeds", {}).get("base_seed") != seed:
        raise MbrlError(f"{out}: cannot resume, it was collected with --seed "
                        f"{writer.metadata.get('seeds', {}).get('base_seed')}, not {seed}")
    done = writer.completed_indices()
    jobs = [EpisodeJob(task_name, task_config, policy_spec, seed, i) for i in range(episodes) if i not in done]
    for _, episode in map_episodes(jobs, workers):
        writer.write(episode)
        if on_episode is not None:
            on_episode(episode)
    return {"path": str(out), "skipped": len(done & set(range(episodes))), "ran": len(jobs)}
