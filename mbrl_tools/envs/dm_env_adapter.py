"""Every task as a `dm_env.Environment`, with `observation_spec` / `action_spec`.

The project's `Environment` already speaks dm_env's `TimeStep`s but is not a
`dm_env.Environment`: it has no specs, and after a truncated episode it does not start the
next one on `step`. `DmEnvAdapter` adds both, so agents written against dm_env (Acme and
its kin) run on any task, and `dm_env.test_utils.EnvironmentTestMixin` checks it
(tests/envs/test_dm_env_adapter.py):

* `observation_spec()`: one float64 `specs.Array` per observation group, keyed by the
  group's name, in the task spec's order; observations are fresh float64 arrays.
* `action_spec()`: a float64 `specs.BoundedArray` with the spec's action bounds.
* the end of an episode is `StepType.LAST`: discount 0 where the task ended it (an OP3
  fall), 1 where the episode reached its `episode_steps` (a time limit, not a terminal
  state). The `step` after a LAST (or on a fresh environment) starts a new episode and
  returns its FIRST step, as dm_env's contract says.

Tasks are found by their registry names: `make_dm_env("ant-walk-forward", seed=0,
episode_steps=100)`. The first episode of an adapter seeded `s` is the project
environment's `reset(seed=s)` episode (same bits: same initial state, rewards and
observations for the same actions); later episodes continue the environment's random stream.
"""

from __future__ import annotations

from typing import Any

import dm_env
import numpy as np
from dm_env import specs

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.registry import make_task

_MAX_SEED = 2**32  # the environments' numpy RandomState takes seeds in [0, 2**32)


def resolve_task(task: str | Task, config: dict[str, Any]) -> Task:
    """`task` built from its registry name with `config`, or the given `Task` (then no config)."""
    if isinstance(task, Task):
        if config:
            raise MbrlError(
                f"task options {sorted(config)} given with a built task {task.spec.name!r}: "
                f"pass the task's name instead"
            )
        return task
    if not isinstance(task, str):
        raise MbrlError(f"task must be a task name or a Task, got {type(task).__name__}")
    return make_task(task, **config)


def check_seed(seed: Any) -> int:
    """`seed` as an int in [0, 2**32), or a one-line error."""
    if (
        isinstance(seed, bool)
        or not isinstance(seed, (int, np.integer))
        or not 0 <= int(seed) < _MAX_SEED
    ):
        raise MbrlError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    return int(seed)


def copy_observation(observation: Observation, task: Task) -> Observation:
    """Fresh float64 arrays of each group, in the spec's order (a caller may keep or modify them)."""
    return {
        g.name: np.array(observation[g.name], dtype=np.float64).reshape(g.shape)
        for g in task.spec.observation_groups
    }


def close_environment(environment: Environment) -> None:
    """Close the wrapped dm_control environment (call once: composer's `close` fails the second time)."""
    close = getattr(environment.raw, "close", None)
    if close is not None:
        close()


def check_action(action: Any, task: Task) -> np.ndarray:
    """`action` as float64 of the spec's action shape, or a one-line error naming the shape."""
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise MbrlError(
            f"action of task {task.spec.name} must be numbers of shape "
            f"{tuple(task.spec.action_shape)}, got {type(action).__name__}"
        ) from None
    if array.size != task.spec.action_size:
        raise MbrlError(
            f"action of task {task.spec.name} must have shape {tuple(task.spec.action_shape)}, "
            f"got {array.shape}"
        )
    return array.reshape(task.spec.action_shape)


class DmEnvAdapter(dm_env.Environment):
    """A task's `Environment` as a `dm_env.Environment` (module docstring)."""

    def __init__(self, task: str | Task, seed: int = 0, **config: Any):
        """`task`: a registry name (with task options as keyword arguments, e.g.
        `episode_steps=100`) or a built `Task`; `seed`: the first episode's seed."""
        self.task = resolve_task(task, config)
        self._seed: int | None = check_seed(seed)
        self.environment: Environment = self.task.make_env(seed=self._seed)
        spec = self.task.spec
        self._observation_spec = {
            g.name: specs.Array(g.shape, np.float64, name=g.name) for g in spec.observation_groups
        }
        self._action_spec = specs.BoundedArray(
            tuple(spec.action_shape),
            np.float64,
            np.asarray(spec.action_minimum, dtype=np.float64),
            np.asarray(spec.action_maximum, dtype=np.float64),
            name="action",
        )
        self._needs_reset = True
        self._closed = False

    def reset(self) -> dm_env.TimeStep:
        """Start an episode: the first one from the adapter's seed, later ones from the stream."""
        if self._seed is not None:
            timestep = self.environment.reset(seed=self._seed)
            self._seed = None
        else:
            timestep = self.environment.reset()
        self._needs_reset = False
        return dm_env.restart(copy_observation(timestep.observation, self.task))

    def step(self, action: Any) -> dm_env.TimeStep:
        """One control step; a new episode's FIRST step after a LAST (the action ignored)."""
        if self._needs_reset:
            return self.reset()
        timestep = self.environment.step(check_action(action, self.task))
        if timestep.last():
            self._needs_reset = True
        return dm_env.TimeStep(
            timestep.step_type,
            float(timestep.reward),
            float(timestep.discount),
            copy_observation(timestep.observation, self.task),
        )

    def observation_spec(self) -> dict[str, specs.Array]:
        return dict(self._observation_spec)

    def action_spec(self) -> specs.BoundedArray:
        return self._action_spec

    def close(self) -> None:
        """Free the simulator; closing again is a no-op."""
        if not self._closed:
            close_environment(self.environment)
            self._closed = True


def make_dm_env(name: str, seed: int = 0, **config: Any) -> DmEnvAdapter:
    """The dm_env environment of the task registered as `name` (task options as keyword arguments)."""
    return DmEnvAdapter(name, seed=seed, **config)
