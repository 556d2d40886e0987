"""A minimal dm_env environment over a dm_control `Physics`, driven by task hooks.

The OP3 and GTTP tasks build their MuJoCo models themselves (MjSpec / compiled mjcf),
so instead of composer they run on this small loop: reset -> hooks.initialize_episode;
step -> hooks.before_step (set ctrl), `n_substeps` physics steps, hooks.reward (task
state of step t, post-step physics), hooks.terminated, hooks.after_step (task-state
update, e.g. a new target), then the observation of step t+1.

`GhostPhysics` adds a see-through, non-colliding copy of the robot at `ghost_qpos` to
every rendered image (added to the scene at render time with `mjv_addGeoms`), so the
target pose shows in videos without touching the dynamics or the state vector.
"""

from __future__ import annotations

from typing import Any, Protocol

import logging

import dm_env
import mujoco
import numpy as np
from mbrl_tools.core.gl import headless_gl_default

with headless_gl_default():  # dm_control picks its GL backend at its first import (core/gl.py)
    from dm_control import mujoco as dm_mujoco
    from dm_control.rl.control import PhysicsError

GHOST_RGBA = (0.2, 0.45, 1.0, 0.35)
_RK4 = int(mujoco.mjtIntegrator.mjINT_RK4)
_TimeStep, _MID, _LAST = (
    dm_env.TimeStep,
    dm_env.StepType.MID,
    dm_env.StepType.LAST,
)  # looked up once


class GhostPhysics(dm_mujoco.Physics):
    """dm_control Physics whose renders show the robot's target pose as a blue ghost."""

    ghost_qpos: np.ndarray | None = None

    def render(self, *args: Any, scene_callback: Any = None, **kwargs: Any) -> np.ndarray:
        def callback(physics: "GhostPhysics", scene: mujoco.MjvScene) -> None:
            if self.ghost_qpos is not None:
                self.add_ghost(scene)
            if scene_callback is not None:
                scene_callback(physics, scene)

        return super().render(*args, scene_callback=callback, **kwargs)

    def add_ghost(self, scene: mujoco.MjvScene) -> None:
        """Append the ghost's geoms (visual groups only) to `scene`."""
        model = self.model.ptr
        ghost = getattr(self, "_ghost_data", None)
        if ghost is None:
            ghost = self._ghost_data = mujoco.MjData(model)
        ghost.qpos[:] = self.ghost_qpos
        mujoco.mj_kinematics(model, ghost)
        option = mujoco.MjvOption()
        first = scene.ngeom
        mujoco.mjv_addGeoms(
            model, ghost, option, mujoco.MjvPerturb(), int(mujoco.mjtCatBit.mjCAT_DYNAMIC), scene
        )
        for i in range(first, scene.ngeom):
            scene.geoms[i].rgba[:] = GHOST_RGBA


def make_physics(model: mujoco.MjModel) -> GhostPhysics:
    """A fresh GhostPhysics (own MjData) over a shared compiled model."""
    return GhostPhysics.from_model(dm_mujoco.wrapper.MjModel(model))


class EpisodeHooks(Protocol):
    """What a task supplies to `PhysicsEnv` (all take the env's physics)."""

    def initialize_episode(self, physics: Any, rng: np.random.RandomState) -> None: ...
    def before_step(self, physics: Any, action: np.ndarray) -> None: ...
    def reward(self, physics: Any) -> float: ...
    def terminated(self, physics: Any) -> bool: ...
    def after_step(self, physics: Any, rng: np.random.RandomState) -> None: ...
    def observation(self, physics: Any) -> dict[str, np.ndarray]: ...


class PhysicsEnv(dm_env.Environment):
    """dm_env loop: one control step = `n_substeps` physics steps."""

    def __init__(
        self,
        physics: dm_mujoco.Physics,
        hooks: EpisodeHooks,
        n_substeps: int,
        seed: int,
        action_spec: dm_env.specs.BoundedArray,
    ):
        self.physics = physics
        self.hooks = hooks
        self._n_substeps = int(n_substeps)
        self.random_state = np.random.RandomState(seed)  # `Environment.reseed` seeds it
        self._action_spec = action_spec
        self._needs_reset = True
        self._take_handles()

    def _take_handles(self) -> None:
        """The step's MuJoCo handles, taken at construction and again at every reset: the
        physics keeps its MjData for life (reset_context resets it in place), but one that
        was reloaded (`physics.reload_from_*`) or had its integrator changed must not go on
        stepping the old MjData."""
        self._model, self._data = self.physics.model.ptr, self.physics.data.ptr
        self._warnings = self._data.warning.number  # a view: counts of each mjtWarning
        self._rk4 = self._model.opt.integrator == _RK4

    def reset(self) -> dm_env.TimeStep:
        self._take_handles()
        with self.physics.reset_context():
            self.hooks.initialize_episode(self.physics, self.random_state)
        self._needs_reset = False
        return dm_env.restart(self.hooks.observation(self.physics))

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        if self._needs_reset:
            return self.reset()
        hooks, physics = self.hooks, self.physics
        hooks.before_step(physics, np.asarray(action, dtype=np.float64))
        self._physics_step()
        reward = float(hooks.reward(physics))
        done = bool(hooks.terminated(physics))
        hooks.after_step(physics, self.random_state)
        obs = hooks.observation(physics)
        if done:
            self._needs_reset = True
            return _TimeStep(_LAST, reward, 0.0, obs)  # dm_env.termination
        return _TimeStep(_MID, reward, 1.0, obs)  # dm_env.transition

    def _physics_step(self) -> None:
        """`physics.step(n_substeps)`: dm_control's legacy step (derived quantities are
        post-step) and its invalid-state check, without the check's per-call numpy work."""
        model, data, warnings = self._model, self._data, self._warnings
        before = warnings.tobytes()
        if not self._rk4:
            mujoco.mj_step2(model, data)
            if self._n_substeps > 1:
                mujoco.mj_step(model, data, self._n_substeps - 1)
        else:
            mujoco.mj_step(model, data, self._n_substeps)
        mujoco.mj_step1(model, data)
        if warnings.tobytes() != before:  # as dm_control's check_invalid_state
            rose = warnings > np.frombuffer(before, dtype=warnings.dtype)
            message = "Physics state is invalid. Warning(s) raised: " + ", ".join(
                np.compress(rose, list(mujoco.mjtWarning.__members__))
            )
            if getattr(self.physics, "_warnings_cause_exception", True):
                raise PhysicsError(message)
            logging.warning(message)

    def action_spec(self) -> dm_env.specs.BoundedArray:
        return self._action_spec

    def observation_spec(self) -> dict[str, dm_env.specs.Array]:
        obs = self.hooks.observation(self.physics)
        return {k: dm_env.specs.Array(v.shape, np.float64, k) for k, v in obs.items()}
