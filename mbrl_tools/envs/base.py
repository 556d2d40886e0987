"""The Task interface: an environment factory plus batched observation/reward functions.

A `Task` builds `Environment`s (one per worker) and, separately, maps *batches* of full
physics states and task states to observations and rewards. The batched functions let
planners score hundreds of simulated particles at once; tests hold them equal to what
the environment itself returns.

Conventions, used everywhere (logs, models, planners):

* `observe(physics_states[t], task_states[t])` gives the observation at step t;
* `reward(physics_states[t+1], task_states[t], actions[t])` gives the reward of step t;
* `next_task_state(physics_states[t+1], task_states[t])` gives task_states[t+1] when the
  task state evolves deterministically (it does not sample new targets).
"""

from __future__ import annotations

import abc
from typing import Any

import dm_env
import mujoco
import numpy as np

from mbrl_tools.envs.mujoco_fields import MujocoFields
from mbrl_tools.envs.physics_state import get_state
from mbrl_tools.core.spec import TaskSpec

Observation = dict[str, np.ndarray]


class Environment:
    """A dm_env-style episode runner over one dm_control environment.

    Observations are dicts keyed by the task's observation-group names (float64). The
    episode is truncated after `spec.episode_steps` control steps (discount stays 1) or
    terminated by the task (discount 0).
    """

    def __init__(self, task: "Task", dm_environment: Any, key_map: dict[str, str] | None = None):
        """`key_map`: dm_control observation key -> group name; None where the wrapped
        environment already returns each group under its name as float64 of its shape
        (the `PhysicsEnv` tasks), which is then passed on as it is."""
        self.task = task
        self._env = dm_environment
        self._key_map = key_map
        self._shapes = {g.name: g.shape for g in task.spec.observation_groups}
        self._episode_steps = task.spec.episode_steps
        self._steps = 0

    @property
    def raw(self) -> Any:
        """The wrapped dm_env environment (composer, Control Suite or PhysicsEnv)."""
        return self._env

    @property
    def physics(self) -> Any:
        return self._env.physics

    @property
    def model(self) -> mujoco.MjModel:
        return self._env.physics.model.ptr

    @property
    def data(self) -> mujoco.MjData:
        return self._env.physics.data.ptr

    def _convert(self, timestep: dm_env.TimeStep) -> dm_env.TimeStep:
        if self._key_map is None:
            return timestep
        raw = {self._key_map[k]: v for k, v in timestep.observation.items() if k in self._key_map}
        obs = {
            name: np.asarray(raw[name], dtype=np.float64).reshape(shape)
            for name, shape in self._shapes.items()
        }
        return timestep._replace(observation=obs)

    def reset(self, seed: int | None = None) -> dm_env.TimeStep:
        """Start an episode; with `seed`, the episode is determined by it alone."""
        if seed is not None:
            self.reseed(seed)
        self._steps = 0
        return self._convert(self._env.reset())

    def reseed(self, seed: int) -> None:
        """Reseed the wrapped environment's random state (composer or Control Suite)."""
        random_state = getattr(self._env, "random_state", None)
        if random_state is None:
            random_state = getattr(getattr(self._env, "task", None), "random", None)
        if random_state is None:
            raise TypeError(f"cannot reseed {type(self._env).__name__}: no random state found")
        random_state.seed(seed)

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        timestep = self._env.step(np.asarray(action, dtype=np.float64))
        if self._key_map is not None:
            timestep = self._convert(timestep)
        self._steps += 1
        step_type, reward, discount, observation = timestep
        if self._steps < self._episode_steps and type(reward) is float and type(discount) is float:
            return timestep  # already as below (a PhysicsEnv's step): no second TimeStep
        if self._steps >= self._episode_steps:
            step_type = dm_env.StepType.LAST
        reward = 0.0 if reward is None else float(reward)
        discount = 1.0 if discount is None else float(discount)
        return dm_env.TimeStep(step_type, reward, discount, observation)

    def physics_state(self) -> np.ndarray:
        return get_state(self.model, self.data)

    def task_state(self) -> np.ndarray:
        return self.task.current_task_state(self)

    def episode_info(self) -> dict[str, Any]:
        """Task-specific episode statistics (e.g. targets reached), JSON-serialisable."""
        return self.task.episode_info(self)


class Task(abc.ABC):
    """A named task: its spec, an environment factory and batched functions.

    `fields`: where the batched functions get MuJoCo's derived fields of the states they
    are given (None: the task computes its kinematics itself, in numpy). A planner model
    computes the fields of the states it stepped there first, on its own threads; the
    functions then find them (`MujocoFields` remembers the last few batches).
    """

    spec: TaskSpec
    fields: MujocoFields | None = None

    @abc.abstractmethod
    def make_env(self, seed: int) -> Environment:
        """A fresh environment whose episodes are determined by `seed`."""

    @abc.abstractmethod
    def observe(self, physics_states: np.ndarray, task_states: np.ndarray) -> Observation:
        """Observation groups [B, *shape] for a batch of states [B, nstate], [B, ntask]."""

    @abc.abstractmethod
    def reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        """Task reward [B] of reaching `physics_states` (post-step) with `actions`."""

    def planner_reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        """The reward planners optimise; by default the task reward."""
        return self.reward(physics_states, task_states, actions)

    def controls(self, actions: np.ndarray) -> np.ndarray:
        """MuJoCo controls [..., nu] of actions [..., action_size]: what the environment's
        step writes into `ctrl` (batched); by default the actions themselves."""
        return actions

    def next_task_state(self, physics_states: np.ndarray, task_states: np.ndarray) -> np.ndarray:
        """Deterministic part of the task-state transition; by default constant."""
        return task_states

    def terminated(self, physics_states: np.ndarray, task_states: np.ndarray) -> np.ndarray:
        """Whether each post-step state ends the episode; by default never."""
        return np.zeros(np.atleast_2d(physics_states).shape[0], dtype=bool)

    @property
    def physics_steps_per_control(self) -> int:
        return int(round(self.spec.control_dt / self.spec.physics_dt))

    # Hooks of the environment wrapper.
    def current_task_state(self, env: Environment) -> np.ndarray:
        return np.zeros(self.spec.task_state_size)

    def episode_info(self, env: Environment) -> dict[str, Any]:
        return {}
