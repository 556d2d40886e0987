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

import math
from typing import Any

import dm_env
import mujoco
import numpy as np

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.embodiment import Embodiment, get_embodiment
from mbrl_tools.envs.kinematics import KinematicsBatch
from mbrl_tools.envs.op3.assets import find_op3_dir
from mbrl_tools.envs.physics_env import PhysicsEnv, make_physics
from mbrl_tools.core.spec import ObsGroup, TaskSpec

OP3_PHYSICS_DT = 0.002
OP3_CONTROL_DT = 0.03
ACTION_SCALE = math.pi
OP3_JOINTS = (
    "head_pan", "head_tilt", "l_sho_pitch", "l_sho_roll", "l_el", "r_sho_pitch", "r_sho_roll",
    "r_el", "l_hip_yaw", "l_hip_roll", "l_hip_pitch", "l_knee", "l_ank_pitch", "l_ank_roll",
    "r_hip_yaw", "r_hip_roll", "r_hip_pitch", "r_knee", "r_ank_pitch", "r_ank_roll")
_WALK = {"l_sho_roll": 1.3, "r_sho_roll": -1.3, "l_hip_pitch": -0.4, "l_knee": 0.8,
         "l_ank_pitch": 0.4, "r_hip_pitch": 0.4, "r_knee": -0.8, "r_ank_pitch": -0.4}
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
WALK_POSE_WEIGHT = 0.1


def build_op3_model(model_path: str | None = None) -> mujoco.MjModel:
    """Menagerie's OP3 on a floor, with the IMU and end-effector sites added."""
    spec = mujoco.MjSpec.from_file(str(find_op3_dir(model_path) / "op3.xml"))
    spec.option.timestep = OP3_PHYSICS_DT
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                            rgba=[0.25, 0.35, 0.45, 1.0])
    spec.worldbody.add_light(pos=[0, 0, 2.5], dir=[0, 0, -1],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    for name, body, pos in _END_EFFECTORS:
        spec.body(body).add_site(name=name, pos=list(pos), size=[0.01, 0.01, 0.01])
    for name, kind in (("torso_gyro", mujoco.mjtSensor.mjSENS_GYRO),
                       ("torso_vel", mujoco.mjtSensor.mjSENS_VELOCIMETER)):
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
        self._gyro = int(model.sensor_adr[mujoco.mj_name2id(model, obj.mjOBJ_SENSOR, "torso_gyro")])
        self._vel = int(model.sensor_adr[mujoco.mj_name2id(model, obj.mjOBJ_SENSOR, "torso_vel")])
        sites = np.array([mujoco.mj_name2id(model, obj.mjOBJ_SITE, s[0]) for s in _END_EFFECTORS])
        self.model_dir = str(find_op3_dir(model_path))
        super().__init__(
            name="op3", model=model, physics_dt=OP3_PHYSICS_DT, control_dt=OP3_CONTROL_DT,
            proprio_groups=OP3_PROPRIO_GROUPS, root_body=self.torso, torso=self.torso, root_qpos=0,
            joint_qpos=model.jnt_qposadr[joints].astype(int), joint_dof=model.jnt_dofadr[joints].astype(int),
            bodies=np.arange(self.torso + 1, model.nbody), end_effectors=sites,
            action_min=-np.ones(model.nu), action_max=np.ones(model.nu), mass_multiplier=4.0)

    def proprio_batch(self, states: np.ndarray) -> tuple[dict[str, np.ndarray], KinematicsBatch]:
        states = np.atleast_2d(states)
        kin = self.kin.compute(states)
        qpos = self.kin.layout.get(states, "qpos")
        qvel = self.kin.layout.get(states, "qvel")
        site_pos, site_mat = self.kin.site_pose(kin, self.torso_site)
        torso_mat = kin.xmat[:, self.torso]
        ends = self.sites_batch(kin, self.end_effectors) - kin.xpos[:, self.torso, None]
        obs = {
            "joints_pos": qpos[:, self.joint_qpos],
            "joints_vel": qvel[:, self.joint_dof],
            "sensors_velocimeter": geo.rotate_inverse(site_mat, kin.point_velocity(self.torso, site_pos)),
            "sensors_gyro": geo.rotate_inverse(site_mat, kin.angvel[:, self.torso]),
            "end_effectors_pos": np.einsum("bji,bfj->bfi", torso_mat, ends).reshape(-1, 15),
            "world_zaxis": torso_mat[:, 2, :],
        }
        return obs, kin

    def proprio_data(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        mat = data.xmat[self.torso].reshape(3, 3)
        ends = data.site_xpos[self.end_effectors] - data.xpos[self.torso]
        return {
            "joints_pos": data.qpos[self.joint_qpos].copy(),
            "joints_vel": data.qvel[self.joint_dof].copy(),
            "sensors_velocimeter": data.sensordata[self._vel:self._vel + 3].copy(),
            "sensors_gyro": data.sensordata[self._gyro:self._gyro + 3].copy(),
            "end_effectors_pos": (ends @ mat).reshape(15),
            "world_zaxis": mat[2].copy(),
        }

    def action_to_ctrl(self, action: np.ndarray) -> np.ndarray:
        return np.clip(WALK_POSE + ACTION_SCALE * np.clip(action, -1.0, 1.0), -np.pi, np.pi)

    def ctrl_to_action(self, ctrl: np.ndarray) -> np.ndarray:
        """The action whose servo targets are `ctrl` (e.g. to hold a pose)."""
        return np.clip((np.asarray(ctrl) - WALK_POSE) / ACTION_SCALE, -1.0, 1.0)

    def hold_ctrl(self, data: mujoco.MjData, joint_targets: np.ndarray) -> np.ndarray:
        return np.asarray(joint_targets, dtype=np.float64)

    def fallen(self, root_height: np.ndarray, root_zaxis_z: np.ndarray) -> np.ndarray:
        return (np.asarray(root_height) < FALL_HEIGHT) | (np.asarray(root_zaxis_z) < FALL_TILT_COS)

    def place_on_floor(self, data: mujoco.MjData) -> None:
        """Shift the root vertically so that the lower foot sole touches the floor."""
        mujoco.mj_kinematics(self.model, data)
        soles = data.site_xpos[self.end_effectors[2:4], 2]
        data.qpos[self.root_qpos + 2] += 0.001 - soles.min()


def op3_embodiment(model_path: str | None = None) -> Op3Embodiment:
    return get_embodiment("op3", model_path)  # type: ignore[return-value]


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
        data.qpos[body.root_qpos + 3:body.root_qpos + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        data.qpos[body.joint_qpos] = joints
        data.ctrl[:] = joints
        body.place_on_floor(data)

    def before_step(self, physics: Any, action: np.ndarray) -> None:
        physics.data.ptr.ctrl[:] = self.body.action_to_ctrl(action)

    def observation(self, physics: Any) -> dict[str, np.ndarray]:
        data = physics.data.ptr
        obs = self.body.proprio_data(data)
        obs["target_direction"] = data.xmat[self.body.torso].reshape(3, 3).T @ self.task.direction
        return obs

    def reward(self, physics: Any) -> float:
        obs = self.observation(physics)
        return float(walk_reward(obs["sensors_velocimeter"][None], obs["target_direction"][None],
                                 obs["joints_pos"][None])[0])

    def terminated(self, physics: Any) -> bool:
        data = physics.data.ptr
        return bool(self.body.fallen(data.xpos[self.body.torso, 2], data.xmat[self.body.torso, 8]))

    def after_step(self, physics: Any, rng: np.random.RandomState) -> None:
        pass


def walk_reward(velocimeter: np.ndarray, target_direction: np.ndarray,
                joints: np.ndarray) -> np.ndarray:
    """v . e_target plus the small pose regulariser toward WALK_POSE, batched [B]."""
    pose = np.exp(-2.0 * np.sum((joints - WALK_POSE) ** 2, axis=-1) / len(WALK_POSE))
    return np.einsum("bi,bi->b", velocimeter, target_direction) + WALK_POSE_WEIGHT * pose


class Op3WalkTask(Task):
    """`op3-walk-forward` / `op3-walk-backward` on an open floor."""

    def __init__(self, name: str, direction: float, episode_steps: int = 1000,
                 joint_noise: float = 0.05, yaw_noise: float = 0.2, model_path: str | None = None):
        self.body = op3_embodiment(model_path)
        self.direction = np.array([float(direction), 0.0, 0.0])
        self.config = {"episode_steps": int(episode_steps), "joint_noise": float(joint_noise),
                       "yaw_noise": float(yaw_noise), "direction": float(direction)}
        if model_path is not None:
            self.config["model_path"] = str(model_path)
        self.spec = TaskSpec(
            name=name, embodiment="op3",
            observation_groups=OP3_PROPRIO_GROUPS + (ObsGroup("target_direction", (3,), False),),
            action_shape=(20,), action_minimum=tuple([-1.0] * 20), action_maximum=tuple([1.0] * 20),
            control_dt=OP3_CONTROL_DT, physics_dt=OP3_PHYSICS_DT, episode_steps=int(episode_steps),
            task_state_size=3, physics_state_size=self.body.kin.layout.size, config=self.config)

    @property
    def model(self) -> mujoco.MjModel:
        return self.body.model

    def make_env(self, seed: int) -> Environment:
        physics = make_physics(self.body.model)
        env = PhysicsEnv(physics, _WalkHooks(self), self.physics_steps_per_control, seed,
                         _action_spec(self.spec))
        return Environment(self, env, {g.name: g.name for g in self.spec.observation_groups})

    def current_task_state(self, env: Environment) -> np.ndarray:
        return self.direction.copy()

    def observe(self, physics_states: np.ndarray, task_states: np.ndarray) -> Observation:
        obs, kin = self.body.proprio_batch(physics_states)
        obs["target_direction"] = geo.rotate_inverse(kin.xmat[:, self.body.torso],
                                                     np.atleast_2d(task_states)[:, :3])
        return obs

    def reward(self, physics_states: np.ndarray, task_states: np.ndarray,
               actions: np.ndarray) -> np.ndarray:
        obs = self.observe(physics_states, task_states)
        return walk_reward(obs["sensors_velocimeter"], obs["target_direction"], obs["joints_pos"])

    def terminated(self, physics_states: np.ndarray, task_states: np.ndarray) -> np.ndarray:
        obs, kin = self.body.proprio_batch(physics_states)
        return self.body.fallen(kin.xpos[:, self.body.torso, 2], obs["world_zaxis"][:, 2])


def _action_spec(spec: TaskSpec) -> dm_env.specs.BoundedArray:
    return dm_env.specs.BoundedArray(spec.action_shape, np.float64, spec.action_minimum,
                                     spec.action_maximum, name="action")


def make_op3_walk_task(name: str, direction: float, **config: Any) -> Op3WalkTask:
    """Registry factory of the OP3 walking tasks."""
    return Op3WalkTask(name=name, direction=direction, **config)
