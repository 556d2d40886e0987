"""The embodiment interface of the GTTP tasks and the pose builder.

An `Embodiment` is a compiled robot-on-a-floor model with the indices the tasks need
(actuated joints, root free joint, bodies, end effectors), its proprioception from
MuJoCo's fields written twice with the same bits (`proprio_fields`: numpy, a batch of
states whose fields `MujocoFields` computed, for the planners; `proprio_one`: Python
floats, the `proprio_entries` of a live MjData, for the environment's step; tests hold
them equal), its action
mapping, and its fall rule. Each robot's lives in its own package
(`envs/ant/embodiment.py`, `envs/op3/embodiment.py`); `envs/embodiments.py` names them.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mbrl_tools.envs.data_gather import Entry
from mbrl_tools.envs.kinematics import BatchedKinematics
from mbrl_tools.envs.mujoco_fields import FieldsBatch, MujocoFields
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
        self.kin = BatchedKinematics(
            self.model
        )  # numpy, for logged states (poses, kinematics model)
        self.fields = MujocoFields(self.model)
        self.robot_bodies = self.kin.subtree_bodies(self.root_body)

    @property
    def num_joints(self) -> int:
        return len(self.joint_qpos)

    # Implemented by each embodiment.
    def proprio_fields(self, fields: FieldsBatch) -> dict[str, np.ndarray]:
        """The proprioceptive groups [B, ...] of a batch of MuJoCo fields (fresh arrays)."""
        raise NotImplementedError

    # What `proprio_one` reads, set by each embodiment: the sensordata columns observed
    # (velocimeter, gyro, ..., in the groups' order) and the end-effector points whose
    # torso-frame offsets follow them, as (MjData field, rows); none where sensors give them.
    # (class defaults, not dataclass fields: set after __init__)
    proprio_sensors = np.zeros(0, dtype=int)
    proprio_points = ("xpos", ())

    def proprio_entries(self) -> list[Entry]:
        """The MjData entries `proprio_one` reads (`data_gather.DataGather`), in its order."""
        return [
            ("qpos", self.joint_qpos),
            ("qvel", self.joint_dof),
            ("sensordata", self.proprio_sensors),
            ("xmat", [self.torso]),
            ("xpos", [self.torso]),
            self.proprio_points,
        ]

    def proprio_one(self, values: list[float], start: int = 0) -> list[float]:
        """`proprio_fields` of a live MjData (after a step: its fields are the new state's)
        from its `proprio_entries` values (`values[start:]`), as one new flat list in the
        groups' order (joints, joint velocities, sensors, end-effector points in the torso
        frame, world z axis), in Python floats: the same bits, without the cost of numpy
        calls on a handful of numbers (the environment's step)."""
        n = start + 2 * len(self.joint_qpos) + len(self.proprio_sensors)
        out = values[start:n]
        m0, m1, m2, m3, m4, m5, m6, m7, m8, tx, ty, tz = values[n : n + 12]
        points = iter(values[n + 12 :])
        for x, y, z in zip(points, points, points):  # geometry.in_frame_one of each offset, inlined
            x, y, z = x - tx, y - ty, z - tz
            out += (x * m0 + y * m3 + z * m6, x * m1 + y * m4 + z * m7, x * m2 + y * m5 + z * m8)
        out += (m6, m7, m8)
        return out

    def action_to_ctrl(self, action: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """MuJoCo controls of actions [..., nu]; written into `out` where given (an env's ctrl)."""
        raise NotImplementedError

    def hold_ctrl(self, data: mujoco.MjData, joint_targets: np.ndarray) -> np.ndarray:
        """Controls that hold the joints at `joint_targets` (pose builder)."""
        raise NotImplementedError

    can_fall = False  # whether `fallen` can be true (the env's step skips it otherwise)

    def fallen(self, root_height: np.ndarray, root_zaxis_z: np.ndarray) -> np.ndarray:
        """Whether the robot has fallen; never, by default."""
        return np.zeros(np.shape(root_height), dtype=bool)
