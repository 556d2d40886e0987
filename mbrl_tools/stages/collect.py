"""`mbrl collect`: run a behaviour policy for N episodes in parallel and log them to HDF5.

Episodes run on a `runners.backend.Backend`: local worker processes, or Ray tasks
(`ray=ADDRESS`); episode i's seed derives from (seed, i), so the file's arrays are the
same on either. Each episode is written as it finishes, so a killed run keeps its
finished episodes and `resume` runs only the missing ones; on Ray, a task whose worker or
node dies is re-run by Ray itself (only the unfinished episodes).
"""

from __future__ import annotations

import os
from typing import Any, Callable

from mbrl_tools.agents.policy_specs import policy_spec_help, validate_policy_spec
from mbrl_tools.core.artifacts import make_metadata
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, check_not_inputs, check_output_path, spec_parents
from mbrl_tools.core.validation import MAX_EPISODES
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogWriter
from mbrl_tools.runners.backend import Backend
from mbrl_tools.runners.episode import EpisodeJob, cached_task, run_episode


POLICY_HELP = (
    policy_spec_help()
)  # `mbrl collect --policy`: the grammar, its planners and keys from the registry


def collect(
    task_name: str,
    policy_spec: str,
    episodes: int,
    out: str | os.PathLike,
    *,
    seed: int = 0,
    workers: int | None = 1,
    resume: bool = False,
    task_config: dict[str, Any] | None = None,
    on_episode: Callable[[Episode], None] | None = None,
    parents: list[dict[str, Any]] | None = None,
    ray: str | None = None,
    actor_cpus: float | None = None,
) -> dict[str, Any]:
    """Collect `episodes` episodes into `out`; returns what was done.

    With `resume`, episodes already in `out` are kept and only the missing indices run.
    `workers`, `ray` and `actor_cpus` choose the backend (`runners.backend.Backend`).
    """
    if episodes < 1:
        raise MbrlError(f"--episodes must be at least 1, got {episodes}")
    if episodes > MAX_EPISODES:
        raise MbrlError(
            f"--episodes {episodes} is more than {MAX_EPISODES:,}, the most one log is collected in "
            "(its job list is held in memory); collect into several --out logs and give them all "
            "to train-model --data"
        )
    backend = Backend(workers, ray, actor_cpus)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise MbrlError(f"--seed must be a non-negative integer, got {seed!r}")
    check_output_path(out, resume=resume, hint="pass --resume to continue it")
    # the checkpoints a checkpoint:/planner:/run: spec reads are never the log written
    check_not_inputs({"--out": out}, {"--policy": [p["path"] for p in spec_parents(policy_spec)]})
    task_config = dict(task_config or {})
    task = cached_task(task_name, task_config)
    validate_policy_spec(policy_spec, task)
    if parents is None:  # lineage: the checkpoints a planner:/checkpoint:/run: spec names
        parents = spec_parents(policy_spec)
    metadata = make_metadata(
        "log",
        task_name,
        task.spec.to_json(),
        seeds={"base_seed": seed, "derivation": "SeedSequence([seed, index])"},
        parents=parents,
        policy=policy_spec,
        episodes_requested=episodes,
    )
    with OutputLock(out):
        return _collect_locked(
            task_name,
            task_config,
            policy_spec,
            episodes,
            out,
            metadata,
            seed,
            backend,
            resume,
            on_episode,
        )


def _collect_locked(
    task_name: str,
    task_config: dict[str, Any],
    policy_spec: str,
    episodes: int,
    out: str | os.PathLike,
    metadata: dict[str, Any],
    seed: int,
    backend: Backend,
    resume: bool,
    on_episode: Callable[[Episode], None] | None,
) -> dict[str, Any]:
    # The writer makes the file with its first complete episode, so a run stopped before one
    # (a signal, a kill -9, a full disk, a failed job) leaves no stub that a rerun would
    # refuse as "exists"; a cut append leaves the log as it was (data/journal.py).
    writer = LogWriter(out, metadata, resume=resume)
    return _run_jobs(
        writer,
        task_name,
        task_config,
        policy_spec,
        episodes,
        out,
        seed,
        backend,
        resume,
        on_episode,
    )


def _run_jobs(
    writer: LogWriter,
    task_name: str,
    task_config: dict[str, Any],
    policy_spec: str,
    episodes: int,
    out: str | os.PathLike,
    seed: int,
    backend: Backend,
    resume: bool,
    on_episode: Callable[[Episode], None] | None,
) -> dict[str, Any]:
    if resume and writer.metadata.get("policy") != policy_spec:
        raise MbrlError(
            f"{out}: cannot resume, it was collected with policy "
            f"{writer.metadata.get('policy')!r}, not {policy_spec!r}"
        )
    if resume and writer.metadata.get("seeds", {}).get("base_seed") != seed:
        raise MbrlError(
            f"{out}: cannot resume, it was collected with --seed "
            f"{writer.metadata.get('seeds', {}).get('base_seed')}, not {seed}"
        )
    done = writer.completed_indices()
    jobs = [
        EpisodeJob(task_name, task_config, policy_spec, seed, i)
        for i in range(episodes)
        if i not in done
    ]
    for _, episode in backend.map(run_episode, jobs):
        writer.write(episode)
        if on_episode is not None:
            on_episode(episode)
    return {"path": str(out), "skipped": len(done & set(range(episodes))), "ran": len(jobs)}
