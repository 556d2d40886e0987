"""One runner interface, two backends: the local process pool and Ray.

`Backend(workers, ray, actor_cpus)` says where a stage's parallel work runs; stages call

    backend.map(fn, jobs)                  (job, fn(job)) in completion order: the episodes
                                           of collect and plan-eval
    with backend.actors(actor, n, on_fault) as group:
                                           the agent's n actors (finetune, transfer):
                                           group.submit / receive / close (runners/actors.py)

With `ray=None` this is the local pool (`pool.map_jobs` over `workers` processes,
`actors.ProcessActors`); with a Ray address (`ray_backend.check_address`) it is Ray
(`ray_backend.map_tasks`, `ray_backend.RayActors`), `workers` then capping the tasks in
flight at once (None: no cap, the cluster's CPUs decide) and `actor_cpus` (default 1)
the CPUs each task or actor reserves. Episode i is a function of (seed, i) on either
backend, so a log's arrays do not depend on which ran it.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterator, TypeVar

from mbrl_tools.core.errors import MbrlError

Job = TypeVar("Job")


@dataclass(frozen=True)
class Backend:
    workers: int | None = (
        None  # pool: worker processes (None: 1); Ray: tasks in flight (None: no cap)
    )
    ray: str | None = (
        None  # None: the local pool; else a Ray address (local, auto, HOST:PORT, ray://...)
    )
    actor_cpus: float | None = (
        None  # Ray: CPUs per task / actor (None: 1); the pool shares the cores
    )

    def __post_init__(self) -> None:
        if self.workers is not None and (
            isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1
        ):
            raise MbrlError(f"--workers must be at least 1, got {self.workers!r}")
        if self.ray is not None:
            from mbrl_tools.runners.ray_backend import check_address

            object.__setattr__(self, "ray", check_address(self.ray))
        if self.actor_cpus is not None:
            if self.ray is None:
                raise MbrlError(
                    "--actor-cpus needs --ray (local worker processes share the machine's cores)"
                )
            if not (
                isinstance(self.actor_cpus, (int, float))
                and math.isfinite(self.actor_cpus)
                and self.actor_cpus > 0
            ):
                raise MbrlError(f"--actor-cpus must be a positive number, got {self.actor_cpus!r}")

    @property
    def cpus(self) -> float:
        return float(self.actor_cpus if self.actor_cpus is not None else 1.0)

    def describe(self) -> str:
        if self.ray is None:
            return f"local pool, {self.workers or 1} worker process(es)"
        return f"Ray ({self.ray}), {self.cpus:g} CPU(s) per task"

    def map(self, fn: Callable[[Job], Any], jobs: list[Job]) -> Iterator[tuple[Job, Any]]:
        """(job, fn(job)) pairs in completion order."""
        if self.ray is None:
            from mbrl_tools.runners.pool import map_jobs

            return map_jobs(fn, jobs, self.workers or 1)
        from mbrl_tools.runners.ray_backend import map_tasks

        return map_tasks(fn, jobs, self.ray, self.cpus, self.workers)

    @contextlib.contextmanager
    def actors(
        self, actor: Any, n: int, on_fault: Callable[[dict[str, Any]], None] | None = None
    ) -> Iterator[Any]:
        """n copies of the agent's `actor` running episodes (submit / receive); stopped after the block."""
        if self.ray is None:
            from mbrl_tools.runners.actors import ProcessActors

            group = ProcessActors(actor, n)
            try:
                yield group
            finally:
                group.close()
            return
        from mbrl_tools.runners.ray_backend import RayActors, ray_session

        with ray_session(self.ray, math.ceil(n * self.cpus)) as ray:
            group = RayActors(ray, actor, n, self.cpus, on_fault)
            try:
                yield group
            finally:
                group.close()
