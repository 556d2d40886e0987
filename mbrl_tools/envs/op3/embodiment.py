"""The OP3's body: Menagerie's `robotis_op3` on a floor, its proprioception, its `Embodiment`.

See `envs/op3/walk.py` for the model additions (IMU, end-effector sites), the action
mapping and the fall rule.
"""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np

from mbrl_tools.core.spec import ObsGroup
from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.embodiment import Embodiment
from mbrl_tools.envs.mujoco_fields import FieldsBatch
from mbrl_tools.envs.op3.assets import find_op3_dir

OP3_PHYSICS_DT = 0.002
OP3_CONTROL_DT = 0.03
ACTION_SCALE = math.pi
OP3_JOINTS = (
    "head_pan",
    "head_tilt",
    "l_sho_pitch",
    "l_sho_roll",
    "l_el",
    "r_sho_pitch",
    "r_sho_roll",
    "r_el",
    "l_hip_yaw",
    "l_hip_roll",
    "l_hip_pitch",
    "l_knee",
    "l_ank_pitch",
    "l_ank_roll",
    "r_hip_yaw",
    "r_hip_roll",
    "r_hip_pitch",
    "r_knee",
    "r_ank_pitch",
    "r_ank_roll",
)
_WALK = {
    "l_sho_roll": 1.3,
    "r_sho_roll": -1.3,
    "l_hip_pitch": -0.4,
    "l_knee": 0.8,
    "l_ank_pitch": 0.4,
    "r_hip_pitch": 0.4,
    "r_knee": -0.8,
    "r_ank_pitch": -0.4,
}
WALK_POSE = np.array([_WALK.get(j, 0.0) for j in OP3_JOINTS])
# (site, body, position in the body frame)
_END_EFFECTORS = (
    ("l_hand", "l_el_link", (-0.019, 0.12, 0.0)),
    ("r_hand", "r_el_link", (-0.019, -0.12, 0.0)),
    ("l_foot", "l_ank_roll_link", (0.024, 0.013, -0.0305)),
    ("r_foot", "r_ank_roll_link", (0.024, -0.013, -0.0305)),
    ("head", "head_tilt_link", (0.01425, -0.019, 0.04975)),
)
OP3_PROPRIO_GROUPS = (
    ObsGroup("joints_pos", (20,), True),
    ObsGroup("joints_vel", (20,), True),
    ObsGroup("sensors_velocimeter", (3,), True),
    ObsGroup("sensors_gyro", (3,), True),
    ObsGroup("end_effectors_pos", (15,), True),
    ObsGroup("world_zaxis", (3,), True),
)
FALL_HEIGHT = 0.15
FALL_TILT_COS = 0.5


def build_op3_model(model_path: str | None = None) -> mujoco.MjModel:
    """Menagerie's OP3 on a floor, with the IMU and end-effector sites added."""
    spec = mujoco.MjSpec.from_file(str(find_op3_dir(model_path) / "op3.xml"))
    spec.option.timestep = OP3_PHYSICS_DT
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0, 0, 0.05],
        rgba=[0.25, 0.35, 0.45, 1.0],
    )
    spec.worldbody.add_light(
        pos=[0, 0, 2.5], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )
    for name, body, pos in _END_EFFECTORS:
        spec.body(body).add_site(name=name, pos=list(pos), size=[0.01, 0.01, 0.01])
    for name, kind in (
        ("torso_gyro", mujoco.mjtSensor.mjSENS_GYRO),
        ("torso_vel", mujoco.mjtSensor.mjSENS_VELOCIMETER),
    ):
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="torso")
    return spec.compile()


class Op3Embodiment(Embodiment):
    """The OP3: 20 position servos, actions in [-1, 1]: pi-scaled offsets from WALK_POSE."""

    def __init__(self, model_path: str | None = None):
        model = build_op3_model(model_path)
        obj = mujoco.mjtObj
        joints = [mujoco.mj_name2id(model, obj.mjOBJ_JOINT, j) for j in OP3_JOINTS]
        assert [int(model.actuator_trnid[a, 0]) for a in range(model.nu)] == joints
        self.torso = mujoco.mj_name2id(model, obj.mjOBJ_BODY, "body_link")
        self.torso_site = mujoco.mj_name2id(model, obj.mjOBJ_SITE, "torso")
        self._gyro = int(
            model.sensor_adr[mujoco.mj_name2id(model, obj.mjOBJ_SENSOR, "torso_gyro")]
        ) + np.arange(3)
        self._vel = int(
            model.sensor_adr[mujoco.mj_name2id(model, obj.mjOBJ_SENSOR, "torso_vel")]
        ) + np.arange(3)
        sites = np.array([mujoco.mj_name2id(model, obj.mjOBJ_SITE, s[0]) for s in _END_EFFECTORS])
        self.model_dir = str(find_op3_dir(model_path))
        super().__init__(
            name="op3",
            model=model,
            physics_dt=OP3_PHYSICS_DT,
            control_dt=OP3_CONTROL_DT,
            proprio_groups=OP3_PROPRIO_GROUPS,
            root_body=self.torso,
            torso=self.torso,
            root_qpos=0,
            joint_qpos=model.jnt_qposadr[joints].astype(int),
            joint_dof=model.jnt_dofadr[joints].astype(int),
            bodies=np.arange(self.torso + 1, model.nbody),
            end_effectors=sites,
            action_min=-np.ones(model.nu),
            action_max=np.ones(model.nu),
            mass_multiplier=4.0,
        )
        self.proprio_sensors, self.proprio_points = (
            np.concatenate([self._vel, self._gyro]),
            ("site_xpos", sites),
        )

    def proprio_fields(self, fields: FieldsBatch) -> dict[str, np.ndarray]:
        torso, take = self.torso, FieldsBatch.take
        ends = take(fields.site_xpos, self.end_effectors) - fields.xpos[:, torso, None]
        return {
            "joints_pos": take(fields.qpos, self.joint_qpos),
            "joints_vel": take(fields.qvel, self.joint_dof),
            "sensors_velocimeter": take(fields.sensordata, self._vel),
            "sensors_gyro": take(fields.sensordata, self._gyro),
            "end_effectors_pos": geo.in_frame(fields.xmat[:, torso], ends).reshape(-1, 15),
            "world_zaxis": fields.xmat[:, torso, 6:9].copy(),
        }

    def action_to_ctrl(self, action: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        # np.clip as minimum(maximum()), without its per-call overhead (the env's step)
        return np.minimum(
            np.maximum(
                WALK_POSE + ACTION_SCALE * np.minimum(np.maximum(action, -1.0), 1.0), -np.pi
            ),
            np.pi,
            out=out,
        )

    def ctrl_to_action(self, ctrl: np.ndarray) -> np.ndarray:
        """The action whose servo targets are `ctrl` (e.g. to hold a pose)."""
        return np.clip((np.asarray(ctrl) - WALK_POSE) / ACTION_SCALE, -1.0, 1.0)

    def hold_ctrl(self, data: mujoco.MjData, joint_targets: np.ndarray) -> np.ndarray:
        return np.asarray(joint_targets, dtype=np.float64)

    can_fall = True

    def fallen(self, root_height: np.ndarray, root_zaxis_z: np.ndarray) -> np.ndarray:
        return (np.asarray(root_height) < FALL_HEIGHT) | (np.asarray(root_zaxis_z) < FALL_TILT_COS)

    def place_on_floor(self, data: mujoco.MjData) -> None:
        """Shift the root vertically so that the lower foot sole touches the floor."""
        mujoco.mj_kinematics(self.model, data)
        soles = data.site_xpos[self.end_effectors[2:4], 2]
        data.qpos[self.root_qpos + 2] += 0.001 - soles.min()


@functools.lru_cache(maxsize=None)
def _op3(model_path: str | None) -> Op3Embodiment:
    return Op3Embodiment(model_path)


def op3_embodiment(model_path: str | None = None) -> Op3Embodiment:
    """The (cached, shared, read-only) OP3 embodiment of a model directory (None: found)."""
    return _op3(None if model_path is None else str(model_path))
