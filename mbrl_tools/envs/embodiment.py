"""The embodiment interface of the GTTP tasks and the pose builder, plus the Ant's.

An `Embodiment` is a compiled robot-on-a-floor model with the indices the tasks need
(actuated joints, root free joint, bodies, end effectors), its proprioception computed
two independent ways (batched from state vectors via `BatchedKinematics`, and from a
live MuJoCo `data` via sensors and MuJoCo's own kinematics, as the environment does),
its action mapping, and its fall rule. The OP3's lives in `op3.py`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from dm_control import mjcf
from dm_control.locomotion.arenas import Floor

from mbrl_tools.envs.ant.walk import (ANT_CONTROL_DT, ANT_PHYSICS_DT, ANT_PROPRIO_GROUPS,
                                 AntBodyIndex, ant_proprioception, build_ant_walker)
from mbrl_tools.envs.kinematics import BatchedKinematics, KinematicsBatch
from mbrl_tools.core.spec import ObsGroup


@dataclass
class Embodiment:
    """A robot model and everything the tasks index into it with."""

    name: str
    model: mujoco.MjModel
    physics_dt: float
    control_dt: float
    proprio_groups: tuple[ObsGroup, ...]
    root_body: int  # body carrying the free joint
    torso: int  # the body whose frame is egocentric (the Ant's torso, the OP3's body_link)
    root_qpos: int  # qpos address of the free joint (pos 3 + quat 4)
    joint_qpos: np.ndarray  # qpos addresses of the actuated joints, actuator order
    joint_dof: np.ndarray  # dof addresses of the same joints
    bodies: np.ndarray  # the robot's bodies other than the root (pose terms)
    end_effectors: np.ndarray  # site ids of the appendages (OP3 r_app)
    action_min: np.ndarray
    action_max: np.ndarray
    mass_multiplier: float  # m_robot of appendix A.2

    def __post_init__(self) -> None:
        self.kin = BatchedKinematics(self.model)
        self.robot_bodies = self.kin.subtree_bodies(self.root_body)

    @property
    def num_joints(self) -> int:
        return len(self.joint_qpos)

    # Implemented by each embodiment.
    def proprio_batch(self, states: np.ndarray) -> tuple[dict[str, np.ndarray], KinematicsBatch]:
        raise NotImplementedError

    def proprio_data(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def hold_ctrl(self, data: mujoco.MjData, joint_targets: np.ndarray) -> np.ndarray:
        """Controls that hold the joints at `joint_targets` (pose builder)."""
        raise NotImplementedError

    def fallen(self, root_height: np.ndarray, root_zaxis_z: np.ndarray) -> np.ndarray:
        """Whether the robot has fallen; never, by default."""
        return np.zeros(np.shape(root_height), dtype=bool)

    # Shared helpers -----------------------------------------------------------------
    def com_batch(self, kin: KinematicsBatch) -> np.ndarray:
        mass = self.model.body_mass[self.robot_bodies]
        return np.einsum("b,nbk->nk", mass, kin.xipos[:, self.robot_bodies]) / mass.sum()

    def sites_batch(self, kin: KinematicsBatch, sites: np.ndarray) -> np.ndarray:
        """World positions [B, S, 3] of sites."""
        m = self.model
        body = m.site_bodyid[sites]
        return kin.xpos[:, body] + np.einsum("bsij,sj->bsi", kin.xmat[:, body], m.site_pos[sites])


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
        freejoint = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE][0]
        root = int(model.jnt_bodyid[freejoint])
        torso = self.ids.torso
        self._gyro = int(model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "walker/torso_gyro")])
        self._vel = int(model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "walker/torso_vel")])
        super().__init__(
            name="ant", model=model, physics_dt=ANT_PHYSICS_DT, control_dt=ANT_CONTROL_DT,
            proprio_groups=ANT_PROPRIO_GROUPS, root_body=root, torso=torso,
            root_qpos=int(model.jnt_qposadr[freejoint]),
            joint_qpos=self.ids.qpos, joint_dof=self.ids.dof,
            bodies=np.array([b for b in self.ids.bodies if b != torso], dtype=int),
            end_effectors=np.zeros(0, dtype=int),  # the Ant's pose reward has no r_app
            action_min=-np.ones(model.nu), action_max=np.ones(model.nu), mass_multiplier=1.0)

    def proprio_batch(self, states: np.ndarray) -> tuple[dict[str, np.ndarray], KinematicsBatch]:
        return ant_proprioception(self.kin, self.ids, states)

    def proprio_data(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        torso = self.ids.torso
        mat = data.xmat[torso].reshape(3, 3)
        feet = data.xpos[self.ids.feet] - data.xpos[torso]
        return {
            "joints_pos": data.qpos[self.joint_qpos].copy(),
            "joints_vel": data.qvel[self.joint_dof].copy(),
            "sensors_velocimeter": data.sensordata[self._vel:self._vel + 3].copy(),
            "sensors_gyro": data.sensordata[self._gyro:self._gyro + 3].copy(),
            "end_effectors_pos": (feet @ mat).reshape(12),
            "world_zaxis": mat[2].copy(),
        }

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        return np.clip(action, -1.0, 1.0)

    def hold_ctrl(self, data: mujoco.MjData, joint_targets: np.ndarray) -> np.ndarray:
        """PD torques (the Ant's motors are torque actuators)."""
        err = joint_targets - data.qpos[self.joint_qpos]
        return np.clip(2.0 * err - 0.1 * data.qvel[self.joint_dof], -1.0, 1.0)


@functools.lru_cache(maxsize=None)
def _cached(name: str, model_path: str | None) -> Any:
    if name == "ant":
        return AntEmbodiment()
    from mbrl_tools.envs.op3.walk import Op3Embodiment

    return Op3Embodiment(model_path)


def get_embodiment(name: str, model_path: str | None = None) -> Embodiment:
    """The (cached, shared, read-only) embodiment `ant` or `op3`."""
    from mbrl_tools.core.errors import MbrlError

    if name not in ("ant", "op3"):
        raise MbrlError(f"unknown embodiment {name!r}; choose ant or op3")
    return _cached(name, None if model_path is None else str(model_path))
