"""Running one episode: the unit of parallel work.

`run_episode(job)` is a plain function of (task, policy spec, seed) returning an
`Episode`; `runners.pool.map_jobs` maps it over worker processes, and the same function can run
unchanged on Ray actors. The seed of episode i is derived from (base seed, i), so a
run's contents do not depend on how many workers ran it or in which order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.recording import episode_seeds, record_episode
from mbrl_tools.envs.base import Environment, Task
from mbrl_tools.envs.registry import make_task
from mbrl_tools.agents.policy_specs import policy_from_spec


@dataclass(frozen=True)
class EpisodeJob:
    task_name: str
    task_config: dict[str, Any] = field(default_factory=dict)
    policy_spec: str = "gaussian:1.0"
    base_seed: int = 0
    index: int = 0
    threads: int = (
        0  # the worker's share of the cores (torch, MuJoCo); 0: as many as the process may use
    )

    def seeds(self) -> tuple[int, np.random.Generator]:
        """(environment seed, policy generator) of this episode."""
        return episode_seeds(self.base_seed, self.index)


_TASKS: dict[tuple, Task] = {}
_WORKERS: dict[tuple, tuple[Environment, Any]] = {}


def _config_key(task_name: str, task_config: dict[str, Any]) -> tuple:
    return (task_name, tuple(sorted((k, repr(v)) for k, v in task_config.items())))


def cached_task(task_name: str, task_config: dict[str, Any]) -> Task:
    """The task, built once per process (building compiles a MuJoCo model)."""
    key = _config_key(task_name, task_config)
    if key not in _TASKS:
        _TASKS[key] = make_task(task_name, **task_config)
    return _TASKS[key]


def _worker_objects(job: EpisodeJob) -> tuple[Task, Environment, Any]:
    """Task, environment and policy, built once per process and reused across episodes."""
    task = cached_task(job.task_name, job.task_config)
    key = _config_key(job.task_name, job.task_config) + (job.policy_spec, job.threads)
    if key not in _WORKERS:
        _WORKERS[key] = (
            task.make_env(seed=0),
            policy_from_spec(job.policy_spec, task, job.threads),
        )
    return (task, *_WORKERS[key])


def run_episode(job: EpisodeJob) -> Episode:
    """Run one full episode of `job` and return its record."""
    task, env, policy = _worker_objects(job)
    env_seed, rng = job.seeds()
    try:
        return record_episode(task, env, policy, env_seed, rng, job.index)
    except MbrlError:
        raise
    except Exception as exc:  # noqa: BLE001 - e.g. dm_control's PhysicsError on non-finite actions
        message = " ".join(str(exc).split())[:300]
        raise MbrlError(
            f"episode {job.index} of {job.policy_spec!r} failed: {type(exc).__name__}: {message}"
        ) from None
