"""Every task as a `gymnasium.Env`, registered as `mbrl/<task name>-v0`.

Needs the `gym` extra (`pip install 'mbrl-tools[gym]'`); gymnasium is imported here only,
so the rest of the toolkit works without it. Importing this module registers one id per
task of the registry (`mbrl/ant-walk-forward-v0`, `mbrl/op3-gttp-v0`, `mbrl/walker-walk-v0`,
...): gymnasium 1.x loads no plugins by entry point, and "import the package, then
`gymnasium.make`" is what its own third-party environments ask of users (as
`gymnasium.register_envs(module)` documents); `gymnasium.make("mbrl_tools.envs.gym_adapter:
mbrl/ant-walk-forward-v0")` imports it on the way. `gymnasium.make` passes keyword
arguments on as task options (`episode_steps=100`, `curriculum_offset=0`, ...) or
`flatten=True`.

What the adapter maps (the project's `Environment` underneath, stepped as every stage steps it):

* observation space: a `Dict` of one float64 `Box(-inf, inf)` per observation group, in the
  task spec's order (`flatten=True`: one `Box` of the groups concatenated in that order,
  `observation_slices` says where each lies); observations are fresh arrays every call.
* action space: a float32 `Box` with the spec's action bounds (gymnasium's convention for
  continuous control); actions are passed to the environment as float64, unclipped.
* `terminated`: the task ended the episode (dm_env discount 0, e.g. an OP3 fall);
  `truncated`: the episode reached its `episode_steps` (the task's own time limit, so
  no `TimeLimit` wrapper is added). The last step's `info` holds the task's episode
  statistics (`Environment.episode_info`, e.g. GTTP targets reached), other infos are empty.
* `reset(seed=s)` gives the project environment's `reset(seed=s)` episode, same bits;
  `reset()` without a seed continues the environment's random stream (the first one
  draws a seed from `np_random`).

No `render`: `mbrl video` renders episodes (its tracking camera and GL fallbacks live in
the stages layer).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mbrl_tools.core.errors import MbrlError

try:
    import gymnasium
    from gymnasium import spaces
except ImportError:
    raise MbrlError(
        "the gymnasium adapter needs gymnasium: pip install 'mbrl-tools[gym]'"
    ) from None

from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.dm_env_adapter import (
    check_action,
    check_seed,
    close_environment,
    copy_observation,
    resolve_task,
)
from mbrl_tools.envs.registry import task_names

ID_NAMESPACE = "mbrl"
ID_VERSION = 0
ENTRY_POINT = f"{__name__}:GymnasiumAdapter"


def gym_id(task_name: str) -> str:
    """The gymnasium id of a registry task: `mbrl/<task name>-v0`."""
    return f"{ID_NAMESPACE}/{task_name}-v{ID_VERSION}"


class GymnasiumAdapter(gymnasium.Env):
    """A task's `Environment` as a `gymnasium.Env` (module docstring)."""

    metadata = {"render_modes": []}

    def __init__(
        self, task: str | Task, flatten: bool = False, render_mode: str | None = None, **config: Any
    ):
        """`task`: a registry name (task options as keyword arguments, e.g. `episode_steps=100`)
        or a built `Task`; `flatten`: one Box observation instead of a Dict of groups."""
        if render_mode is not None:
            raise MbrlError(
                f"render_mode {render_mode!r}: the gymnasium adapter does not render "
                f"(use `mbrl video`)"
            )
        self.render_mode = None
        self.task = resolve_task(task, config)
        self.flatten = bool(flatten)
        self.environment: Environment = self.task.make_env(seed=0)
        spec = self.task.spec
        boxes = [
            (g.name, spaces.Box(-np.inf, np.inf, g.shape, np.float64))
            for g in spec.observation_groups
        ]
        self.observation_slices: dict[str, slice] = {}
        start = 0
        for g in spec.observation_groups:
            self.observation_slices[g.name] = slice(start, start + g.size)
            start += g.size
        if self.flatten:
            self.observation_space = spaces.Box(-np.inf, np.inf, (start,), np.float64)
        else:
            self.observation_space = spaces.Dict(boxes)  # a sequence keeps the spec's order
        self.action_space = spaces.Box(
            np.asarray(spec.action_minimum, dtype=np.float32).reshape(spec.action_shape),
            np.asarray(spec.action_maximum, dtype=np.float32).reshape(spec.action_shape),
            dtype=np.float32,
        )
        self._started = False  # a reset has seeded the environment
        self._running = False  # an episode is under way
        self._closed = False

    def _observation(self, observation: Observation) -> Observation | np.ndarray:
        groups = copy_observation(observation, self.task)
        if self.flatten:
            return np.concatenate(
                [groups[g.name].reshape(-1) for g in self.task.spec.observation_groups]
            )
        return groups

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Observation | np.ndarray, dict[str, Any]]:
        """Start an episode; `seed` determines it alone (module docstring). No options."""
        if options:
            raise MbrlError(
                f"reset options {sorted(options)}: the adapter takes none (task options go to "
                f"gymnasium.make)"
            )
        if seed is not None:
            seed = check_seed(seed)
        super().reset(seed=seed)
        if seed is None and not self._started:
            seed = int(self.np_random.integers(2**31))
        timestep = self.environment.reset(seed=seed)
        self._started = self._running = True
        return self._observation(timestep.observation), {}

    def step(
        self, action: Any
    ) -> tuple[Observation | np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._running:
            raise MbrlError("step() before reset() or after the episode ended: call reset() first")
        timestep = self.environment.step(check_action(action, self.task))
        terminated = bool(timestep.last() and timestep.discount == 0.0)
        truncated = bool(timestep.last() and not terminated)
        info: dict[str, Any] = {}
        if timestep.last():
            self._running = False
            info = dict(self.environment.episode_info())
        return (
            self._observation(timestep.observation),
            float(timestep.reward),
            terminated,
            truncated,
            info,
        )

    def close(self) -> None:
        """Free the simulator; closing again is a no-op (as gymnasium asks)."""
        if not self._closed:
            close_environment(self.environment)
            self._closed = True
        super().close()


def register_gymnasium_envs() -> list[str]:
    """Register `mbrl/<task>-v0` for every available task (again: a no-op); returns the ids."""
    ids = []
    for name in task_names():
        env_id = gym_id(name)
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs={"task": name})
        ids.append(env_id)
    return ids


register_gymnasium_envs()
