"""The Robotis OP3 (MuJoCo Menagerie `robotis_op3`) and its walking tasks.

Model: Menagerie's op3.xml (found by `op3_assets.find_op3_dir`) on a flat floor, physics
dt 0.002 s, control dt 0.03 s (15 substeps). Added to the model: an IMU at the `torso`
site (gyro, velocimeter) and five end-effector sites (hands at the forearm tips, foot
soles, head). Nothing else changes; nq 27, nv 26, nu 20.

Actions: 20 values in [-1, 1], in actuator order (`OP3_JOINTS`): servo targets as offsets
from the nominal pose in units of pi, ctrl = clip(WALK_POSE + pi * action, -pi, pi) (the
servos' ctrlrange). The zero action holds the nominal standing/walking pose.

Proprioception (64-D, all egocentric):
  joints_pos (20)           joint angles, actuator order
  joints_vel (20)           joint velocities
  sensors_velocimeter (3)   torso linear velocity in the torso frame
  sensors_gyro (3)          torso angular velocity in the torso frame
  end_effectors_pos (15)    l_hand, r_hand, l_foot, r_foot, head positions relative to
                            the torso, in the torso frame
  world_zaxis (3)           the world z axis in the torso frame

Fall rule (episode terminates, discount 0): torso height below 0.15 m (standing: 0.26 m)
or torso tilted by more than 60 degrees (torso z axis . world z < 0.5).

Walking (`op3-walk-forward|backward`): r = v . e_target + 0.1 * exp(-2 |q - q_walk|^2 / 20)
with v the velocimeter, e_target the egocentric unit direction (+-x of the world at the
start), q the joint angles and q_walk `WALK_POSE` (knees bent, arms down); the task
observation is e_target in the egocentric frame (3-D), as for the Ant.
"""

from __future__ import annotations

from typing import Any

import dm_env
import mujoco
import numpy as np

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.mujoco_fields import FieldsBatch, MujocoFields
from mbrl_tools.envs.op3.embodiment import (
    OP3_CONTROL_DT,
    OP3_PHYSICS_DT,
    OP3_PROPRIO_GROUPS,
    WALK_POSE,
    op3_embodiment,
)
from mbrl_tools.envs.physics_env import PhysicsEnv, make_physics
from mbrl_tools.core.spec import ObsGroup, TaskSpec

WALK_POSE_WEIGHT = 0.1


class _WalkHooks:
    """Episode logic of the OP3 walking tasks inside `PhysicsEnv`."""

    def __init__(self, task: "Op3WalkTask"):
        self.task = task
        self.body = task.body

    def initialize_episode(self, physics: Any, rng: np.random.RandomState) -> None:
        data, body = physics.data.ptr, self.body
        noise = self.task.config["joint_noise"]
        joints = WALK_POSE + rng.uniform(-noise, noise, size=WALK_POSE.shape)
        yaw = rng.uniform(-1.0, 1.0) * self.task.config["yaw_noise"]
        data.qpos[body.root_qpos + 3 : body.root_qpos + 7] = [
            np.cos(yaw / 2),
            0,
            0,
            np.sin(yaw / 2),
        ]
        data.qpos[body.joint_qpos] = joints
        data.ctrl[:] = joints
        body.place_on_floor(data)

    def before_step(self, physics: Any, action: np.ndarray) -> None:
        physics.data.ptr.ctrl[:] = self.body.action_to_ctrl(action)

    def observation(self, physics: Any) -> dict[str, np.ndarray]:
        fields = FieldsBatch.of_data(physics.data.ptr)
        return {
            k: v[0] for k, v in self.task.observe_fields(fields, self.task.direction[None]).items()
        }

    def reward(self, physics: Any) -> float:
        obs = self.observation(physics)
        return float(
            walk_reward(
                obs["sensors_velocimeter"][None],
                obs["target_direction"][None],
                obs["joints_pos"][None],
            )[0]
        )

    def terminated(self, physics: Any) -> bool:
        data = physics.data.ptr
        return bool(self.body.fallen(data.xpos[self.body.torso, 2], data.xmat[self.body.torso, 8]))

    def after_step(self, physics: Any, rng: np.random.RandomState) -> None:
        pass


def walk_reward(
    velocimeter: np.ndarray, target_direction: np.ndarray, joints: np.ndarray
) -> np.ndarray:
    """v . e_target plus the small pose regulariser toward WALK_POSE, batched [B]."""
    pose = np.exp(-2.0 * np.sum((joints - WALK_POSE) ** 2, axis=-1) / len(WALK_POSE))
    return np.add.reduce(velocimeter * target_direction, axis=-1) + WALK_POSE_WEIGHT * pose


def walk_reward_torch(velocimeter: Any, target_direction: Any, joints: Any) -> Any:
    """Torch twin of `walk_reward` (batched [B]), for learned-model planning.

    Held equal to the numpy original by tests/envs/test_reward_twins.py.
    """
    import torch

    pose = torch.as_tensor(np.asarray(WALK_POSE), dtype=torch.float32).to(joints.device)
    reg = torch.exp(-2.0 * (joints - pose).pow(2).sum(-1) / pose.numel())
    return (velocimeter * target_direction).sum(-1) + WALK_POSE_WEIGHT * reg


def observation_reward(spec: TaskSpec) -> Any:
    """The task reward of a step from its post-step observation groups (torch, batched [B])."""
    return lambda obs: walk_reward_torch(
        obs["sensors_velocimeter"], obs["target_direction"], obs["joints_pos"]
    )


class Op3WalkTask(Task):
    """`op3-walk-forward` / `op3-walk-backward` on an open floor."""

    def __init__(
        self,
        name: str,
        direction: float,
        episode_steps: int = 1000,
        joint_noise: float = 0.05,
        yaw_noise: float = 0.2,
        model_path: str | None = None,
    ):
        self.body = op3_embodiment(model_path)
        self.direction = np.array([float(direction), 0.0, 0.0])
        self.config = {
            "episode_steps": int(episode_steps),
            "joint_noise": float(joint_noise),
            "yaw_noise": float(yaw_noise),
            "direction": float(direction),
        }
        if model_path is not None:
            self.config["model_path"] = str(model_path)
        self.spec = TaskSpec(
            name=name,
            embodiment="op3",
            observation_groups=OP3_PROPRIO_GROUPS + (ObsGroup("target_direction", (3,), False),),
            action_shape=(20,),
            action_minimum=tuple([-1.0] * 20),
            action_maximum=tuple([1.0] * 20),
            control_dt=OP3_CONTROL_DT,
            physics_dt=OP3_PHYSICS_DT,
            episode_steps=int(episode_steps),
            task_state_size=3,
            physics_state_size=self.body.kin.layout.size,
            config=self.config,
        )

    @property
    def model(self) -> mujoco.MjModel:
        return self.body.model

    def make_env(self, seed: int) -> Environment:
        physics = make_physics(self.body.model)
        env = PhysicsEnv(
            physics, _WalkHooks(self), self.physics_steps_per_control, seed, _action_spec(self.spec)
        )
        return Environment(self, env)  # the hooks return the groups as the spec shapes them

    def current_task_state(self, env: Environment) -> np.ndarray:
        return self.direction.copy()

    @property
    def fields(self) -> MujocoFields:
        return self.body.fields

    def controls(self, actions: np.ndarray) -> np.ndarray:
        return self.body.action_to_ctrl(actions)

    def observe_fields(self, fields: FieldsBatch, task_states: np.ndarray) -> Observation:
        """The observation [B, ...] of MuJoCo fields (a live MjData too, as a batch of one)."""
        obs = self.body.proprio_fields(fields)
        obs["target_direction"] = geo.in_frame(
            fields.xmat[:, self.body.torso], np.atleast_2d(task_states)[:, :3]
        )
        return obs

    def observe(self, physics_states: np.ndarray, task_states: np.ndarray) -> Observation:
        return self.observe_fields(self.body.fields.compute(physics_states), task_states)

    def reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        obs = self.observe(physics_states, task_states)
        return walk_reward(obs["sensors_velocimeter"], obs["target_direction"], obs["joints_pos"])

    def terminated(self, physics_states: np.ndarray, task_states: np.ndarray) -> np.ndarray:
        fields = self.body.fields.compute(physics_states)
        torso = self.body.torso
        return self.body.fallen(fields.xpos[:, torso, 2], fields.xmat[:, torso, 8])


def _action_spec(spec: TaskSpec) -> dm_env.specs.BoundedArray:
    return dm_env.specs.BoundedArray(
        spec.action_shape, np.float64, spec.action_minimum, spec.action_maximum, name="action"
    )


def make_op3_walk_task(name: str, direction: float, **config: Any) -> Op3WalkTask:
    """Registry factory of the OP3 walking tasks."""
    return Op3WalkTask(name=name, direction=direction, **config)
