"""Running one episode: the unit of parallel work.

`run_episode(job)` is a plain function of (task, policy spec, seed) returning an
`Episode`; a process pool maps it over workers here, and the same function can run
unchanged on Ray actors. The seed of episode i is derived from (base seed, i), so a
run's contents do not depend on how many workers ran it or in which order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mbrl_tools.data.episode import Episode
from mbrl_tools.envs.base import Environment, Task
from mbrl_tools.envs.registry import make_task
from mbrl_tools.policies.behaviour import make_policy


@dataclass(frozen=True)
class EpisodeJob:
    task_name: str
    task_config: dict[str, Any] = field(default_factory=dict)
    policy_spec: str = "gaussian:1.0"
    base_seed: int = 0
    index: int = 0

    def seeds(self) -> tuple[int, np.random.Generator]:
        """(environment seed, policy generator) of this episode."""
        return episode_seeds(self.base_seed, self.index)


def episode_seeds(base_seed: int, index: int) -> tuple[int, np.random.Generator]:
    """(environment seed, policy generator) of episode `index` of a run seeded `base_seed`."""
    env_seq, policy_seq = np.random.SeedSequence([base_seed, index]).spawn(2)
    return int(env_seq.generate_state(1)[0] & 0x7FFFFFFF), np.random.default_rng(policy_seq)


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
    key = _config_key(job.task_name, job.task_config) + (job.policy_spec,)
    if key not in _WORKERS:
        _WORKERS[key] = (task.make_env(seed=0), make_policy(job.policy_spec, task))
    return (task, *_WORKERS[key])


def run_episode(job: EpisodeJob) -> Episode:
    """Run one full episode of `job` and return its record."""
    task, env, policy = _worker_objects(job)
    env_seed, rng = job.seeds()
    return record_episode(task, env, policy, env_seed, rng, job.index)


def record_episode(task: Task, env: Environment, policy: Any, env_seed: int,
                   rng: np.random.Generator, index: int) -> Episode:
    """Run one episode of a behaviour policy (`reset(env)`, `act(env, obs, rng) -> (action,
    log_prob)`) from `env.reset(seed=env_seed)`, recording all the log schema holds."""
    timestep = env.reset(seed=env_seed)
    policy.reset(env)
    groups = [g.name for g in task.spec.observation_groups]
    observations = {g: [timestep.observation[g]] for g in groups}
    physics_states = [env.physics_state()]
    task_states = [env.task_state()]
    actions, rewards, discounts, log_probs = [], [], [], []
    while not timestep.last():
        action, log_prob = policy.act(env, timestep.observation, rng)
        timestep = env.step(action)
        actions.append(action)
        log_probs.append(log_prob)
        rewards.append(timestep.reward)
        discounts.append(timestep.discount)
        for g in groups:
            observations[g].append(timestep.observation[g])
        physics_states.append(env.physics_state())
        task_states.append(env.task_state())
    nu = task.spec.action_size
    return Episode(
        index=index,
        seed=env_seed,
        observations={g: np.asarray(v, dtype=np.float32) for g, v in observations.items()},
        actions=np.asarray(actions, dtype=np.float32).reshape(-1, nu),
        rewards=np.asarray(rewards, dtype=np.float32),
        discounts=np.asarray(discounts, dtype=np.float32),
        log_probs=np.asarray(log_probs, dtype=np.float32),
        physics_states=np.asarray(physics_states, dtype=np.float64),
        task_states=np.asarray(task_states, dtype=np.float64).reshape(len(task_states), -1),
        info={**env.episode_info(), **(policy.episode_stats() if hasattr(policy, "episode_stats") else {})},
    )
