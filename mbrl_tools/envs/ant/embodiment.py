"""The Ant's body: dm_control's 8-DoF Ant, its proprioception and its `Embodiment`.

Proprioception is the paper's 37-D set: joints_pos (8), joints_vel (8),
sensors_velocimeter (3), sensors_gyro (3), end_effectors_pos (12), world_zaxis (3).
Velocimeter and gyro are in the torso frame, feet are egocentric. Sensors that the
paper does not observe (touch, rangefinders, accelerometer) are removed from the model.
"""

from __future__ import annotations

import functools
from typing import Any

import mujoco
import numpy as np
from mbrl_tools.core.gl import headless_gl_default

with headless_gl_default():  # dm_control picks its GL backend at its first import (core/gl.py)
    from dm_control import mjcf
    from dm_control.locomotion.arenas import Floor
    from dm_control.locomotion.walkers import ant as ant_walker

from mbrl_tools.core.spec import ObsGroup
from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.base import Observation
from mbrl_tools.envs.embodiment import Embodiment
from mbrl_tools.envs.mujoco_fields import FieldsBatch

ANT_PHYSICS_DT = 0.005
ANT_CONTROL_DT = 0.02
ANT_PROPRIO_GROUPS = (
    ObsGroup("joints_pos", (8,), True),
    ObsGroup("joints_vel", (8,), True),
    ObsGroup("sensors_velocimeter", (3,), True),
    ObsGroup("sensors_gyro", (3,), True),
    ObsGroup("end_effectors_pos", (12,), True),
    ObsGroup("world_zaxis", (3,), True),
)


def build_ant_walker() -> ant_walker.Ant:
    """dm_control's Ant with only the paper's sensors left in the model."""
    walker = ant_walker.Ant()
    sensors = walker.mjcf_model.sensor
    for element in list(sensors.touch) + list(sensors.rangefinder) + list(sensors.accelerometer):
        element.remove()
    for group in ANT_PROPRIO_GROUPS:
        getattr(walker.observables, group.name).enabled = True
    return walker


class AntBodyIndex:
    """MuJoCo ids of the Ant's parts inside a compiled physics."""

    def __init__(self, physics: Any, walker: ant_walker.Ant):
        bind = physics.bind
        model = physics.model.ptr
        self.torso = int(bind(walker.root_body).element_id)
        self.feet = np.array(bind(list(walker.end_effectors)).element_id, dtype=int)
        self.site = int(bind(walker.mjcf_model.sensor.velocimeter[0].site).element_id)
        joints = list(walker.observable_joints)
        self.qpos = np.array(bind(joints).qposadr, dtype=int)
        self.dof = np.array(bind(joints).dofadr, dtype=int)
        self.bodies = np.array(bind(list(walker.bodies)).element_id, dtype=int)
        self.velocimeter = _sensor_columns(model, "walker/torso_vel")
        self.gyro = _sensor_columns(model, "walker/torso_gyro")
        # dm_control's end_effectors_pos observable reads framepos sensors where the model
        # has them (the walking tasks); the GTTP model has none and computes the same.
        ends = [
            _sensor_columns(model, f"walker/{foot.name}_end_effector")
            for foot in walker.end_effectors
        ]
        self.end_effector_sensors = np.concatenate(ends) if all(len(e) for e in ends) else None
        names = ["walker/torso_vel", "walker/torso_gyro"]
        if self.end_effector_sensors is not None:
            names += [f"walker/{foot.name}_end_effector" for foot in walker.end_effectors]
        self.sensors = [
            mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name) for name in names
        ]


def _sensor_columns(model: mujoco.MjModel, name: str) -> np.ndarray:
    """sensordata columns of a named sensor (empty if the model has no such sensor)."""
    sensor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)
    if sensor < 0:
        return np.zeros(0, dtype=int)
    return int(model.sensor_adr[sensor]) + np.arange(int(model.sensor_dim[sensor]))


def ant_proprioception(ids: AntBodyIndex, fields: FieldsBatch) -> Observation:
    """The 37-D proprioceptive groups of a batch (MuJoCo's fields), as the environment reads them."""
    torso, take = ids.torso, FieldsBatch.take
    if ids.end_effector_sensors is not None:
        ends = take(fields.sensordata, ids.end_effector_sensors)
    else:
        feet = take(fields.xpos, ids.feet) - fields.xpos[:, torso, None]
        ends = geo.in_frame(fields.xmat[:, torso], feet).reshape(-1, 12)
    return {
        "joints_pos": take(fields.qpos, ids.qpos),
        "joints_vel": take(fields.qvel, ids.dof),
        "sensors_velocimeter": take(fields.sensordata, ids.velocimeter),
        "sensors_gyro": take(fields.sensordata, ids.gyro),
        "end_effectors_pos": ends,
        "world_zaxis": fields.xmat[:, torso, 6:9].copy(),
    }


class AntEmbodiment(Embodiment):
    """dm_control's Ant on a flat floor, torque actions in [-1, 1]."""

    def __init__(self) -> None:
        arena = Floor(size=(100.0, 100.0))
        walker = build_ant_walker()
        sensors = walker.mjcf_model.sensor
        for element in list(sensors.framepos) + list(sensors.framequat):
            element.remove()  # ego body sensors the tasks do not read
        walker.create_root_joints(arena.attach(walker))
        arena.mjcf_model.option.timestep = ANT_PHYSICS_DT
        arena.regenerate(np.random.RandomState(0))
        physics = mjcf.Physics.from_mjcf_model(arena.mjcf_model)
        self.ids = AntBodyIndex(physics, walker)
        model = physics.model.ptr
        freejoint = [
            j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE
        ][0]
        root = int(model.jnt_bodyid[freejoint])
        torso = self.ids.torso
        super().__init__(
            name="ant",
            model=model,
            physics_dt=ANT_PHYSICS_DT,
            control_dt=ANT_CONTROL_DT,
            proprio_groups=ANT_PROPRIO_GROUPS,
            root_body=root,
            torso=torso,
            root_qpos=int(model.jnt_qposadr[freejoint]),
            joint_qpos=self.ids.qpos,
            joint_dof=self.ids.dof,
            bodies=np.array([b for b in self.ids.bodies if b != torso], dtype=int),
            end_effectors=np.zeros(0, dtype=int),  # the Ant's pose reward has no r_app
            action_min=-np.ones(model.nu),
            action_max=np.ones(model.nu),
            mass_multiplier=1.0,
        )
        ids = self.ids  # what `proprio_one` reads: the end effectors are sensors or the feet
        if ids.end_effector_sensors is not None:
            self.proprio_sensors = np.concatenate(
                [ids.velocimeter, ids.gyro, ids.end_effector_sensors]
            )
        else:
            self.proprio_sensors, self.proprio_points = (
                np.concatenate([ids.velocimeter, ids.gyro]),
                ("xpos", ids.feet),
            )

    def proprio_fields(self, fields: FieldsBatch) -> Observation:
        return ant_proprioception(self.ids, fields)

    def action_to_ctrl(self, action: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        if out is None:
            return np.minimum(np.maximum(action, -1.0), 1.0)  # np.clip, without its overhead
        np.maximum(action, -1.0, out=out)  # the same, in place (the env's ctrl: no temporary)
        return np.minimum(out, 1.0, out=out)

    def hold_ctrl(self, data: mujoco.MjData, joint_targets: np.ndarray) -> np.ndarray:
        """PD torques (the Ant's motors are torque actuators)."""
        err = joint_targets - data.qpos[self.joint_qpos]
        return np.clip(2.0 * err - 0.1 * data.qvel[self.joint_dof], -1.0, 1.0)


@functools.lru_cache(maxsize=None)
def ant_embodiment() -> AntEmbodiment:
    """The (cached, shared, read-only) Ant embodiment."""
    return AntEmbodiment()
