"""DeepMind Control Suite walker and humanoid tasks, with batched observations/rewards.

Observation groups are the Suite's own (all proprioceptive). The batched reward
reproduces each task's `get_reward` from states (and, for the humanoid's small-control
term, the action) using dm_control's own `rewards.tolerance`, which is vectorised.

`observation_reward` is what a learned model scores a step with, from the predicted
observations alone (torch): the task reward where the observations determine it
(walker-stand), else a stand-in. The walker's move term reads the root's x velocity
(`velocity[1]`), where the task reads the centre of mass's; the humanoid's leaves out the
small-control factor (in [0.8, 1]; it needs the action).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from mbrl_tools.core.gl import headless_gl_default

with headless_gl_default():  # dm_control picks its GL backend at its first import (core/gl.py)
    from dm_control import suite
    from dm_control.utils import rewards as dm_rewards

from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.kinematics import BatchedKinematics
from mbrl_tools.core.spec import ObsGroup, TaskSpec

# Targets of the Suite's tasks (dm_control/suite/{walker,humanoid}.py).
_MOVE_SPEED = {
    ("walker", "stand"): 0.0,
    ("walker", "walk"): 1.0,
    ("walker", "run"): 8.0,
    ("humanoid", "stand"): 0.0,
    ("humanoid", "walk"): 1.0,
    ("humanoid", "run"): 10.0,
}
_STAND_HEIGHT = {"walker": 1.2, "humanoid": 1.4}


class SuiteTask(Task):
    """`walker-{stand,walk,run}` and `humanoid-{stand,walk,run}`."""

    def __init__(self, name: str, domain: str, task: str, episode_steps: int = 1000):
        if (domain, task) not in _MOVE_SPEED:
            raise ValueError(f"unsupported Control Suite task {domain}-{task}")
        self.domain, self.task_name = domain, task
        self._move_speed = _MOVE_SPEED[(domain, task)]
        reference = self._load(seed=0)
        physics = reference.physics
        self._model = physics.model.ptr
        self._kin = BatchedKinematics(self._model)
        body = lambda n: int(physics.model.name2id(n, "body"))  # noqa: E731
        self._torso = body("torso")
        if domain == "humanoid":
            self._head = body("head")
            self._extremities = [
                body(n) for n in ("left_hand", "left_foot", "right_hand", "right_foot")
            ]
        obs = reference.reset().observation
        groups = tuple(ObsGroup(k, tuple(np.atleast_1d(v).shape), True) for k, v in obs.items())
        action = reference.action_spec()
        self.spec = TaskSpec(
            name=name,
            embodiment=domain,
            observation_groups=groups,
            action_shape=tuple(action.shape),
            action_minimum=tuple(map(float, action.minimum)),
            action_maximum=tuple(map(float, action.maximum)),
            control_dt=float(reference.control_timestep()),
            physics_dt=float(self._model.opt.timestep),
            episode_steps=int(episode_steps),
            task_state_size=0,
            physics_state_size=self._kin.layout.size,
            config={"episode_steps": int(episode_steps)},
        )

    def _load(self, seed: int):
        return suite.load(
            self.domain, self.task_name, task_kwargs={"random": seed, "time_limit": float("inf")}
        )

    @property
    def model(self):
        return self._model

    def make_env(self, seed: int) -> Environment:
        return Environment(
            self, self._load(seed), {g.name: g.name for g in self.spec.observation_groups}
        )

    def observe(self, physics_states: np.ndarray, task_states: np.ndarray) -> Observation:
        states = np.atleast_2d(physics_states)
        kin = self._kin.compute(states, velocities=self.domain == "humanoid")
        qpos = self._kin.layout.get(states, "qpos")
        qvel = self._kin.layout.get(states, "qvel")
        torso = self._torso
        if self.domain == "walker":
            return {
                "orientations": kin.xmat[:, 1:][..., [0, 0], [0, 2]].reshape(len(states), -1),
                "height": kin.xpos[:, torso, 2:3],
                "velocity": qvel.copy(),
            }
        torso_mat = kin.xmat[:, torso]
        rel = kin.xpos[:, self._extremities] - kin.xpos[:, torso, None]
        return {
            "joint_angles": qpos[:, 7:].copy(),
            "head_height": kin.xpos[:, self._head, 2:3],
            "extremities": np.einsum("bfj,bji->bfi", rel, torso_mat).reshape(len(states), -1),
            "torso_vertical": torso_mat[:, 2, :],
            "com_velocity": self._kin.subtree_linvel(kin, torso),
            "velocity": qvel.copy(),
        }

    def reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        states = np.atleast_2d(physics_states)
        kin = self._kin.compute(states)
        upright_zz = kin.xmat[:, self._torso, 2, 2]
        com_vel = self._kin.subtree_linvel(kin, self._torso)
        speed = self._move_speed
        tol = dm_rewards.tolerance
        if self.domain == "walker":
            standing = tol(
                kin.xpos[:, self._torso, 2],
                bounds=(_STAND_HEIGHT["walker"], float("inf")),
                margin=_STAND_HEIGHT["walker"] / 2,
            )
            stand_reward = (3 * standing + (1 + upright_zz) / 2) / 4
            if speed == 0:
                return stand_reward
            move = tol(
                com_vel[:, 0],
                bounds=(speed, float("inf")),
                margin=speed / 2,
                value_at_margin=0.5,
                sigmoid="linear",
            )
            return stand_reward * (5 * move + 1) / 6
        standing = tol(
            kin.xpos[:, self._head, 2],
            bounds=(_STAND_HEIGHT["humanoid"], float("inf")),
            margin=_STAND_HEIGHT["humanoid"] / 4,
        )
        upright = tol(
            upright_zz, bounds=(0.9, float("inf")), sigmoid="linear", margin=1.9, value_at_margin=0
        )
        small_control = tol(
            np.atleast_2d(actions), margin=1, value_at_margin=0, sigmoid="quadratic"
        ).mean(-1)
        small_control = (4 + small_control) / 5
        if speed == 0:
            dont_move = tol(com_vel[:, :2], margin=2).mean(-1)
            return small_control * standing * upright * dont_move
        move = tol(
            np.linalg.norm(com_vel[:, :2], axis=-1),
            bounds=(speed, float("inf")),
            margin=speed,
            value_at_margin=0,
            sigmoid="linear",
        )
        return small_control * standing * upright * (5 * move + 1) / 6


def tolerance_torch(
    x: Any,
    lower: float,
    upper: float,
    margin: float,
    sigmoid: str = "gaussian",
    value_at_margin: float = 0.1,
) -> Any:
    """Torch twin of dm_control's `rewards.tolerance` for its gaussian and linear sigmoids."""
    import torch

    in_bounds = (x >= lower) & (x <= upper)
    if margin == 0:
        return in_bounds.to(x.dtype)
    d = torch.where(x < lower, lower - x, x - upper) / margin
    if sigmoid == "gaussian":
        scale = float(np.sqrt(-2.0 * np.log(value_at_margin)))
        value = torch.exp(-0.5 * (d * scale) ** 2)
    elif sigmoid == "linear":
        scaled = d * (1.0 - value_at_margin)
        value = torch.where(scaled.abs() < 1, 1.0 - scaled, torch.zeros_like(scaled))
    else:
        raise ValueError(
            f"tolerance_torch: sigmoid {sigmoid!r} is not one the Suite's tasks use here"
        )
    return torch.where(in_bounds, torch.ones_like(value), value)


def observation_reward(spec: TaskSpec) -> Callable[[dict[str, Any]], Any]:
    """A step's reward from its post-step observation groups (torch, batched [B]); see the
    module docstring for where it is the task's own and where a stand-in."""
    domain, task = spec.embodiment, spec.name.split("-", 1)[1]
    speed = _MOVE_SPEED[(domain, task)]
    inf = float("inf")
    if domain == "walker":
        height = _STAND_HEIGHT["walker"]

        def walker(obs: dict[str, Any]) -> Any:
            standing = tolerance_torch(obs["height"][..., 0], height, inf, height / 2)
            upright_zz = obs["orientations"][..., 0]  # the torso's xx = zz: it turns about y only
            stand = (3 * standing + (1 + upright_zz) / 2) / 4
            if speed == 0:
                return stand
            move = tolerance_torch(obs["velocity"][..., 1], speed, inf, speed / 2, "linear", 0.5)
            return stand * (5 * move + 1) / 6

        return walker
    height = _STAND_HEIGHT["humanoid"]

    def humanoid(obs: dict[str, Any]) -> Any:
        import torch

        standing = tolerance_torch(obs["head_height"][..., 0], height, inf, height / 4)
        upright = tolerance_torch(obs["torso_vertical"][..., 2], 0.9, inf, 1.9, "linear", 0.0)
        com = obs["com_velocity"][..., :2]
        if speed == 0:
            return standing * upright * tolerance_torch(com, 0.0, 0.0, 2.0).mean(-1)
        move = tolerance_torch(
            torch.linalg.vector_norm(com, dim=-1), speed, inf, speed, "linear", 0.0
        )
        return standing * upright * (5 * move + 1) / 6

    return humanoid
