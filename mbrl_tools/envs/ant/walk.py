"""The 8-DoF Ant (dm_control.locomotion) and its walking tasks.

Proprioception is the paper's 37-D set: joints_pos (8), joints_vel (8),
sensors_velocimeter (3), sensors_gyro (3), end_effectors_pos (12), world_zaxis (3).
Velocimeter and gyro are in the torso frame, feet are egocentric. Sensors that the
paper does not observe (touch, rangefinders, accelerometer) are removed from the model,
so MuJoCo does not spend time computing them.

Walking: r = v · e_target in the agent frame, with v the torso velocimeter and e_target
the unit corridor direction (+x forward, -x backward); the task observation is e_target
in the egocentric frame. The Ant spawns in the middle of a long corridor so that it has
room in both directions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from mbrl_tools.core.gl import headless_gl_default

with headless_gl_default():  # dm_control picks its GL backend at its first import (core/gl.py)
    from dm_control import composer
    from dm_control.composer.observation import observable as observable_lib
    from dm_control.locomotion.arenas import corridors
    from dm_control.locomotion.walkers import ant as ant_walker

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.ant.embodiment import (
    ANT_CONTROL_DT,
    ANT_PHYSICS_DT,
    ANT_PROPRIO_GROUPS,
    AntBodyIndex,
    ant_proprioception,
    build_ant_walker,
)
from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.mujoco_fields import MujocoFields
from mbrl_tools.envs.physics_state import StateLayout
from mbrl_tools.core.spec import ObsGroup, TaskSpec

CORRIDOR_LENGTH = 400.0
CORRIDOR_WIDTH = 4.0


class _AntWalkComposerTask(composer.Task):
    def __init__(self, direction: np.ndarray, joint_noise: float, yaw_noise: float):
        self._arena = corridors.EmptyCorridor(
            corridor_width=CORRIDOR_WIDTH,
            corridor_length=CORRIDOR_LENGTH,
            visible_side_planes=False,
        )
        self._walker = build_ant_walker()
        self._walker.create_root_joints(self._arena.attach(self._walker))
        self._direction = np.asarray(direction, dtype=np.float64)
        self._joint_noise = joint_noise
        self._yaw_noise = yaw_noise
        self._target_obs = observable_lib.Generic(self._egocentric_target)
        self._target_obs.enabled = True
        self.set_timesteps(physics_timestep=ANT_PHYSICS_DT, control_timestep=ANT_CONTROL_DT)

    @property
    def root_entity(self):
        return self._arena

    @property
    def walker(self) -> ant_walker.Ant:
        return self._walker

    @property
    def task_observables(self):
        return {"target_direction": self._target_obs}

    def _egocentric_target(self, physics) -> np.ndarray:
        # R^T e in Python floats, as geometry.in_frame computes it for the batched functions
        xmat = physics.bind(self._walker.root_body).xmat.tolist()
        return np.array(geo.in_frame_one(xmat, *self._direction.tolist()))

    def initialize_episode_mjcf(self, random_state):
        self._arena.regenerate(random_state)  # lays out the corridor's floor and walls

    def initialize_episode(self, physics, random_state):
        self._walker.reinitialize_pose(physics, random_state)
        joints = physics.bind(self._walker.observable_joints)
        joints.qpos = random_state.uniform(
            -self._joint_noise, self._joint_noise, size=len(joints.qpos)
        )
        yaw = random_state.uniform(-self._yaw_noise, self._yaw_noise)
        self._walker.shift_pose(
            physics,
            position=(CORRIDOR_LENGTH / 2, 0.0, 0.0),
            quaternion=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)),
            rotate_velocity=True,
        )

    def before_step(self, physics, action, random_state):
        self._walker.apply_action(physics, action, random_state)

    def get_reward(self, physics) -> float:
        vx, vy, vz = physics.bind(self._walker.mjcf_model.sensor.velocimeter[0]).sensordata.tolist()
        tx, ty, tz = self._egocentric_target(physics).tolist()
        return vx * tx + vy * ty + vz * tz  # as geometry.dot3


def walk_reward_torch(velocimeter: Any, target_direction: Any) -> Any:
    """Torch twin of `AntWalkTask.reward` from observations: v . e_target, batched [B].

    Held equal to the numpy original by tests/envs/test_reward_twins.py.
    """
    return (velocimeter * target_direction).sum(-1)


def observation_reward(spec: TaskSpec) -> Any:
    """The task reward of a step from its post-step observation groups (torch, batched [B])."""
    return lambda obs: walk_reward_torch(obs["sensors_velocimeter"], obs["target_direction"])


class AntWalkTask(Task):
    """`ant-walk-forward` / `ant-walk-backward`."""

    def __init__(
        self,
        name: str,
        direction: float,
        episode_steps: int = 1000,
        joint_noise: float = 0.1,
        yaw_noise: float = 0.2,
    ):
        self.direction = np.array([direction, 0.0, 0.0])
        self._noise = (joint_noise, yaw_noise)
        # One compiled copy for the batched functions (no episode is run on it).
        self._reference = composer.Environment(
            _AntWalkComposerTask(self.direction, *self._noise),
            random_state=0,
            strip_singleton_obs_buffer_dim=True,
            recompile_mjcf_every_episode=False,
        )
        physics = self._reference.physics
        self._ids = AntBodyIndex(physics, self._reference.task.walker)
        self.fields = MujocoFields(
            physics.model.ptr, ("xmat", "sensordata"), sensors=self._ids.sensors
        )
        self.spec = TaskSpec(
            name=name,
            embodiment="ant",
            observation_groups=ANT_PROPRIO_GROUPS + (ObsGroup("target_direction", (3,), False),),
            action_shape=(8,),
            action_minimum=tuple([-1.0] * 8),
            action_maximum=tuple([1.0] * 8),
            control_dt=ANT_CONTROL_DT,
            physics_dt=ANT_PHYSICS_DT,
            episode_steps=int(episode_steps),
            task_state_size=3,
            physics_state_size=StateLayout.of(physics.model.ptr).size,
            config={
                "episode_steps": int(episode_steps),
                "joint_noise": joint_noise,
                "yaw_noise": yaw_noise,
                "direction": direction,
            },
        )

    @property
    def model(self):
        """The compiled MjModel that every environment of this task shares."""
        return self._reference.physics.model.ptr

    def make_env(self, seed: int) -> Environment:
        env = composer.Environment(
            _AntWalkComposerTask(self.direction, *self._noise),
            random_state=np.random.RandomState(seed),
            strip_singleton_obs_buffer_dim=True,
            recompile_mjcf_every_episode=False,
        )  # the corridor never changes
        key_map = {f"walker/{g.name}": g.name for g in ANT_PROPRIO_GROUPS}
        key_map["target_direction"] = "target_direction"
        return Environment(self, env, key_map)

    def current_task_state(self, env: Environment) -> np.ndarray:
        return self.direction.copy()

    def observe(self, physics_states: np.ndarray, task_states: np.ndarray) -> Observation:
        fields = self.fields.compute(physics_states)
        obs = ant_proprioception(self._ids, fields)
        # As `_egocentric_target` and `get_reward` compute them (same bits).
        obs["target_direction"] = geo.in_frame(
            fields.xmat[:, self._ids.torso], np.atleast_2d(task_states)[:, :3]
        )
        return obs

    def reward(
        self, physics_states: np.ndarray, task_states: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        obs = self.observe(physics_states, task_states)
        return geo.dot3(obs["sensors_velocimeter"], obs["target_direction"])
