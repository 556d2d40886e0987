"""`point-mass-reach`: a 2-D point mass pushed to a fixed goal, a task with a known optimum.

Model (a small MJCF of our own): a 1 kg sphere on two slide joints (x, y) with viscous
damping `DAMPING`, no contacts, no joint limits and no gravity along its joints, driven by
two motors (gear 1, ctrl in [-1, 1]): actions are forces in newtons. Physics dt 0.01 s,
control dt 0.05 s (5 substeps), `EPISODE_STEPS` (50) control steps per episode. Every
episode starts at rest at the origin; the goal is fixed at `GOAL` (on the x axis).

Proprioception (all of the observation; the task has no task groups): `position` (2, the
slide joints' qpos = the mass's x, y) and `velocity` (2, their qvel).

Reward of a step: r = 1 - |p_{t+1} - goal| / |goal| (1 at the goal, 0 where it starts,
negative further away), a function of the post-step observation, so planners over a
learned model score particles with the task reward itself (`reach_reward_torch`).

The known optimum. The dynamics are linear and time-invariant (constant mass matrix,
linear damping, no constraints), so x_t = (B u)_t with B the response of x at control
step t to a unit force held over step s < t, measured from MuJoCo itself. Moving off the
x axis only adds distance, so an optimal plan keeps y = 0 and the episode's best return
is T - min_u sum_t |(B u)_t - g| / g over |u_s| <= 1: a linear program (accelerate,
brake, settle at the goal). `known_optimum` solves it by a log-barrier method and
returns the best open-loop return (achievable: replaying its controls in the
environment gives that return) together with the dual's upper bound on every policy's
return (the gap is below 1e-6; tests hold both).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import dm_env
import mujoco
import numpy as np

from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.physics_env import PhysicsEnv, make_physics
from mbrl_tools.envs.physics_state import StateLayout

PHYSICS_DT = 0.01
CONTROL_DT = 0.05
EPISODE_STEPS = 50
GOAL = (0.5, 0.0)
DAMPING = 0.5
MASS = 1.0
PROPRIO_GROUPS = (ObsGroup("position", (2,), True), ObsGroup("velocity", (2,), True))

_MJCF = f"""
<mujoco model="point-mass-reach">
  <option timestep="{PHYSICS_DT}" gravity="0 0 0"/>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.85 0.85 0.85 1" contype="0" conaffinity="0"/>
    <site name="goal" type="sphere" pos="{GOAL[0]} {GOAL[1]} 0.05" size="0.04" rgba="0.1 0.8 0.2 0.5"/>
    <body name="torso" pos="0 0 0.05">
      <joint name="x" type="slide" axis="1 0 0" damping="{DAMPING}"/>
      <joint name="y" type="slide" axis="0 1 0" damping="{DAMPING}"/>
      <geom name="mass" type="sphere" size="0.05" mass="{MASS}" rgba="0.9 0.4 0.1 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" joint="x" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
    <motor name="fy" joint="y" gear="1" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


@functools.lru_cache(maxsize=1)
def point_mass_model() -> mujoco.MjModel:
    """The compiled model (shared, read-only)."""
    return mujoco.MjModel.from_xml_string(_MJCF)


def reach_reward(position: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """1 - |p - goal| / |goal| for positions [B, 2] (batched [B])."""
    goal = np.asarray(goal, dtype=np.float64)
    return 1.0 - np.linalg.norm(np.atleast_2d(position) - goal, axis=-1) / np.linalg.norm(goal)


def reach_reward_torch(position: Any, goal: Any) -> Any:
    """Torch twin of `reach_reward` (batched [B]), for learned-model planning.

    Held equal to the numpy original by tests/envs/test_reward_twins.py.
    """
    import torch

    goal_t = torch.as_tensor(np.asarray(goal, dtype=np.float64)).to(position.device, position.dtype)
    return 1.0 - torch.linalg.vector_norm(position - goal_t, dim=-1) / torch.linalg.vector_norm(
        goal_t
    )


def observation_reward(spec: TaskSpec) -> Any:
    """The task reward of a step from its post-step observation groups (torch, batched [B])."""
    goal = tuple(spec.config["goal"])
    return lambda obs: reach_reward_torch(obs["position"], goal)


class _ReachHooks:
    """Episode logic inside `PhysicsEnv`: start at rest at the origin, motors = actions."""

    def __init__(self, task: "PointMassReachTask"):
        self.task = task

    def initialize_episode(self, physics: Any, rng: np.random.RandomState) -> None:
        data = physics.data.ptr
        data.qpos[:] = 0.0
        data.qvel[:] = 0.0
        data.ctrl[:] = 0.0

    def before_step(self, physics: Any, action: np.ndarray) -> None:
        physics.data.ptr.ctrl[:] = np.clip(action, -1.0, 1.0)

    def observation(self, physics: Any) -> dict[str, np.ndarray]:
        data = physics.data.ptr
        return {"position": data.qpos[:2].copy(), "velocity": data.qvel[:2].copy()}

    def reward(self, physics: Any) -> float:
        return float(reach_reward(physics.data.ptr.qpos[:2][None], self.task.goal)[0])

    def terminated(self, physics: Any) -> bool:
        return False

    def after_step(self, physics: Any, rng: np.random.RandomState) -> None:
        pass


class PointMassReachTask(Task):
    """`point-mass-reach`: push a point mass from the origin to a fixed goal."""

    def __init__(self, name: str, episode_steps: int = EPISODE_STEPS):
        self._model = point_mass_model()
        self._layout = StateLayout.of(self._model)
        self.goal = np.asarray(GOAL, dtype=np.float64)
        self.spec = TaskSpec(
            name=name,
            embodiment="point-mass",
            observation_groups=PROPRIO_GROUPS,
            action_shape=(2,),
            action_minimum=(-1.0, -1.0),
            action_maximum=(1.0, 1.0),
            control_dt=CONTROL_DT,
            physics_dt=PHYSICS_DT,
            episode_steps=int(episode_steps),
            task_state_size=0,
            physics_state_size=self._layout.size,
            config={"episode_steps": int(episode_steps), "goal": list(GOAL)},
        )

    @property
    def model(self) -> mujoco.MjModel:
        return self._model

    def make_env(self, seed: int) -> Environment:
        spec = dm_env.specs.BoundedArray((2,), np.float64, -1.0, 1.0, "action")
        env = PhysicsEnv(
            make_physics(self._model), _ReachHooks(self), self.physics_steps_per_control, seed, spec
        )
        return Environment(self, env, {g.name: g.name for g in self.spec.observation_groups})

    def observe(self, physics_states: np.ndarray, task_states: np.ndarray) -> Observation:
        states = np.atleast_2d(physics_states)
        return {
            "position": self._layout.get(states, "qpos")[:, :2].copy(),
            "velocity": self._layout.get(states, "qvel")[:, :2].copy(),
        }

    def reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        return reach_reward(
            self._layout.get(np.atleast_2d(physics_states), "qpos")[:, :2], self.goal
        )


# -- the known optimum -------------------------------------------------------------------


@dataclass(frozen=True)
class KnownOptimum:
    """The best return of an episode (open loop = closed loop here: the start is fixed)."""

    best_return: float  # achieved by `controls` (x forces; y stays 0)
    upper_bound: float  # the dual bound: no policy's return exceeds it
    controls: np.ndarray  # [T] x forces of the optimal plan

    @property
    def gap(self) -> float:
        return self.upper_bound - self.best_return


def response_matrix(task: PointMassReachTask) -> np.ndarray:
    """B [T, T]: x after control step t (row) per unit x force held over step s (column).

    Measured by stepping MuJoCo from rest with a unit force over the first step only; the
    dynamics are linear and time-invariant, so B is Toeplitz (column s = that response
    delayed by s) and B u is exact up to rounding (tests replay a plan to check it).
    """
    steps = task.spec.episode_steps
    model = task.model
    data = mujoco.MjData(model)
    nsub = task.physics_steps_per_control
    column = np.zeros(steps)
    for t in range(steps):
        data.ctrl[:] = (1.0, 0.0) if t == 0 else (0.0, 0.0)
        mujoco.mj_step(model, data, nsub)
        column[t] = data.qpos[0]
    b = np.zeros((steps, steps))
    for s in range(steps):
        b[s:, s] = column[: steps - s]
    return b


def _barrier_lp(
    c: np.ndarray, a: np.ndarray, b: np.ndarray, x: np.ndarray, tol: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """min c.x s.t. a x <= b from a strictly feasible x: the log-barrier method (Boyd and
    Vandenberghe, section 11.3). Returns x and the multipliers y >= 0 (a dual-feasible
    point up to the centring error, with c.x - dual value = len(b) / t at the end)."""
    t, m = 1.0, len(b)
    while True:
        for _ in range(100):  # Newton on t c.x - sum log(b - a x)
            slack = b - a @ x
            grad = t * c + a.T @ (1.0 / slack)
            hess = (a.T * (1.0 / slack**2)) @ a
            step = -np.linalg.solve(hess, grad)
            decrement = float(-grad @ step)
            if decrement / 2 < 1e-12:
                break
            size = 1.0
            while np.any(b - a @ (x + size * step) <= 0):
                size *= 0.5
            value = lambda z: t * (c @ z) - np.log(b - a @ z).sum()  # noqa: E731
            while value(x + size * step) > value(x) - 0.25 * size * decrement:
                size *= 0.5
            x = x + size * step
        if m / t < tol:
            return x, 1.0 / (t * (b - a @ x))
        t *= 20.0


@functools.lru_cache(maxsize=8)
def _optimum(steps: int) -> KnownOptimum:
    task = PointMassReachTask("point-mass-reach", episode_steps=steps)
    resp = response_matrix(task)
    goal = float(np.linalg.norm(task.goal))
    target = np.full(steps, float(task.goal[0]))
    # variables (u, s): min sum s  s.t.  +-(B u - target) <= s,  -1 <= u <= 1
    eye, zero = np.eye(steps), np.zeros((steps, steps))
    a = np.block([[resp, -eye], [-resp, -eye], [eye, zero], [-eye, zero]])
    b = np.concatenate([target, -target, np.ones(steps), np.ones(steps)])
    c = np.concatenate([np.zeros(steps), np.ones(steps)])
    start = np.concatenate([np.zeros(steps), target + 1.0])
    z, y = _barrier_lp(c, a, b, start)
    u = np.clip(z[:steps], -1.0, 1.0)
    cost = float(np.abs(resp @ u - target).sum())
    # the dual: for every |lam| <= 1, -lam.target - |B^T lam|_1 <= sum_t |(B u)_t - target| for
    # every feasible u (weak duality), so it bounds every policy's return from above
    lam = np.clip(y[:steps] - y[steps : 2 * steps], -1.0, 1.0)
    bound = float(-lam @ target - np.abs(resp.T @ lam).sum())
    return KnownOptimum(
        best_return=steps - cost / goal, upper_bound=steps - bound / goal, controls=u
    )


def known_optimum(episode_steps: int = EPISODE_STEPS) -> KnownOptimum:
    """The optimal return of `point-mass-reach` with `episode_steps` steps (see the module docstring)."""
    return _optimum(int(episode_steps))
