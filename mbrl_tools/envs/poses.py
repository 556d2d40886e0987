"""Pose libraries: the target poses of the go-to-target-pose tasks (HDF5).

The paper's targets (CMU mocap retargeted to the OP3; poses of trained Ant agents) are
not available offline, so `build_pose_library` makes physically plausible ones: random
joint targets held by the actuators (OP3 servos; PD torques for the Ant) from an upright
drop until the body comes to rest, keeping the poses that end upright, at rest, touching
the floor with the feet only and without penetration. `harvest_pose_library` takes the
poses of logged trajectories instead (`--from-log`).

File layout (a user's own file, e.g. retargeted mocap, loads if it has these):

    /joints       [N, J] float   joint angles, actuator order (attr joint_names)
    /root_height  [N] float      height of the root body's origin above the floor (m)
    /root_quat    [N, 4] float   root orientation (w, x, y, z) with the heading removed
                                 (any yaw is removed on load)
    /joints_vel   [N, J] float   optional reference joint velocities (default 0)
    attrs: format="mbrl-tools/poses", embodiment ("ant" | "op3"), joint_names (JSON),
           metadata (JSON, with the command that made the file)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import mujoco
import numpy as np

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.embodiment import Embodiment
from mbrl_tools.envs.embodiments import check_embodiment, get_embodiment
from mbrl_tools.envs.op3.embodiment import OP3_JOINTS
from mbrl_tools.core.errors import MbrlError

FORMAT = "mbrl-tools/poses"
DEFAULT_DIR = Path(__file__).resolve().parent / "data"
SETTLE_SECONDS = 1.2
REST_SPEED = 0.1  # max |qvel| (rad/s, m/s) to count as at rest
UPRIGHT_COS = {"ant": 0.5, "op3": 0.85}
# The embodiment a pose file that names none is read for (`library_embodiment`; every library
# this toolkit writes names its own)
UNLABELLED_EMBODIMENT = "op3"


def default_pose_path(embodiment: str) -> Path:
    return DEFAULT_DIR / f"{embodiment}_poses.h5"


def joint_names(body: Embodiment) -> list[str]:
    m = body.model
    return [
        mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(m.actuator_trnid[a, 0])) or ""
        for a in range(m.nu)
    ]


def remove_heading(quat: np.ndarray) -> np.ndarray:
    """Quaternions [N, 4] with their yaw about world z removed (x axis heading 0)."""
    quat = geo.quat_normalize(np.asarray(quat, dtype=np.float64))
    xaxis = geo.quat_to_mat(quat)[..., :, 0]
    yaw = np.arctan2(xaxis[..., 1], xaxis[..., 0])
    unyaw = np.stack([np.cos(-yaw / 2), 0 * yaw, 0 * yaw, np.sin(-yaw / 2)], axis=-1)
    out = geo.quat_mul(unyaw, quat)
    return out * np.where(out[..., :1] < 0, -1.0, 1.0)


@dataclass
class PoseLibrary:
    """Target poses of one embodiment (see the module docstring for the fields)."""

    embodiment: str
    joints: np.ndarray
    root_height: np.ndarray
    root_quat: np.ndarray
    joints_vel: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)
    path: str | None = None

    def __len__(self) -> int:
        return int(self.joints.shape[0])

    def save(self, path: str | os.PathLike, names: list[str]) -> None:
        import h5py

        import io

        from mbrl_tools.core.writes import atomic_output

        # Built in memory, then written in one plain write: a full disk is then Python's
        # OSError(ENOSPC) (one line, `atomic_output`), never HDF5 failing to flush a file it
        # has open (which has crashed the interpreter at exit).
        buffer = io.BytesIO()
        with h5py.File(buffer, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["embodiment"] = self.embodiment
            f.attrs["joint_names"] = json.dumps(names)
            f.attrs["metadata"] = json.dumps(self.metadata)
            opts = {"compression": "gzip", "compression_opts": 6, "shuffle": True}
            f.create_dataset("joints", data=self.joints.astype(np.float32), **opts)
            f.create_dataset("root_height", data=self.root_height.astype(np.float32), **opts)
            f.create_dataset("root_quat", data=self.root_quat.astype(np.float32), **opts)
            if np.any(self.joints_vel):
                f.create_dataset("joints_vel", data=self.joints_vel.astype(np.float32), **opts)
        with atomic_output(path) as tmp:
            tmp.write_bytes(buffer.getbuffer())

    def summary(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "embodiment": self.embodiment,
            "poses": len(self),
            "joints": int(self.joints.shape[1]),
            "root_height": {
                "min": float(self.root_height.min()),
                "max": float(self.root_height.max()),
            },
            "has_joints_vel": bool(np.any(self.joints_vel)),
            "command": self.metadata.get("command"),
            "source": self.metadata.get("source"),
        }


def library_embodiment(path: str | os.PathLike) -> str:
    """The embodiment a pose file says it is for: its `embodiment` attribute, or
    `UNLABELLED_EMBODIMENT` for a file without one (or one that cannot be opened: loading it
    then says what is wrong)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("embodiment", UNLABELLED_EMBODIMENT))
    except OSError:
        return UNLABELLED_EMBODIMENT


def load_pose_library(
    path: str | os.PathLike, embodiment: str, body: Embodiment | None = None
) -> PoseLibrary:
    """Read and validate a pose file for `embodiment`; MbrlError naming what is wrong."""
    import h5py

    check_embodiment(embodiment)
    path = Path(path)
    if not path.is_file():
        raise MbrlError(f"{path}: no such pose file")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise MbrlError(f"{path}: not an HDF5 pose file") from None
    with f:
        found = f.attrs.get("embodiment")
        if found is not None and str(found) != embodiment:
            raise MbrlError(f"{path}: poses are for embodiment {found!r}, not {embodiment!r}")
        missing = [k for k in ("joints", "root_height", "root_quat") if k not in f]
        if missing:
            raise MbrlError(
                f"{path}: pose file lacks dataset(s) {', '.join(missing)} "
                "(needs joints [N,J], root_height [N], root_quat [N,4])"
            )
        joints = np.asarray(f["joints"][()], dtype=np.float64)
        height = np.asarray(f["root_height"][()], dtype=np.float64)
        quat = np.asarray(f["root_quat"][()], dtype=np.float64)
        vel = (
            np.asarray(f["joints_vel"][()], dtype=np.float64)
            if "joints_vel" in f
            else np.zeros_like(joints)
        )
        names = json.loads(f.attrs["joint_names"]) if "joint_names" in f.attrs else None
        metadata = json.loads(f.attrs["metadata"]) if "metadata" in f.attrs else {}
    body = body or get_embodiment(embodiment)
    n_joints = body.num_joints
    if joints.ndim != 2 or joints.shape[1] != n_joints or joints.shape[0] == 0:
        raise MbrlError(
            f"{path}: joints has shape {joints.shape}, expected [N>0, {n_joints}] for {embodiment}"
        )
    n = joints.shape[0]
    if height.shape != (n,):
        raise MbrlError(f"{path}: root_height has shape {height.shape}, expected [{n}]")
    if quat.shape != (n, 4):
        raise MbrlError(f"{path}: root_quat has shape {quat.shape}, expected [{n}, 4]")
    if vel.shape != joints.shape:
        raise MbrlError(f"{path}: joints_vel has shape {vel.shape}, expected {joints.shape}")
    if names is not None and list(names) != joint_names(body):
        raise MbrlError(
            f"{path}: joint_names do not match the {embodiment} actuators "
            f"(expected {joint_names(body)})"
        )
    for name, value in (
        ("joints", joints),
        ("root_height", height),
        ("root_quat", quat),
        ("joints_vel", vel),
    ):
        if not np.all(np.isfinite(value)):
            raise MbrlError(f"{path}: {name} has non-finite values")
    norms = np.linalg.norm(quat, axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-2):
        raise MbrlError(
            f"{path}: root_quat rows are not unit quaternions (norms {norms.min():.3g}..{norms.max():.3g})"
        )
    return PoseLibrary(embodiment, joints, height, remove_heading(quat), vel, metadata, str(path))


# -- building ---------------------------------------------------------------------------
def _sample_joint_targets(body: Embodiment, rng: np.random.Generator) -> np.ndarray:
    if body.name == "op3":
        return _op3_joint_targets(rng)
    m = body.model
    ranges = m.jnt_range[m.actuator_trnid[:, 0]]
    return rng.uniform(ranges[:, 0], ranges[:, 1])


def _op3_joint_targets(rng: np.random.Generator) -> np.ndarray:
    """Mirrored legs with the feet kept about flat, free arms and head (radians)."""
    u = rng.uniform
    hip, knee = u(-0.9, 0.1), u(0.0, 1.4)
    q: dict[str, float] = {"head_pan": u(-0.8, 0.8), "head_tilt": u(-0.5, 0.5)}
    for side, s in (("l", 1.0), ("r", -1.0)):
        h, k = hip + u(-0.1, 0.1), max(knee + u(-0.1, 0.1), 0.0)
        roll = u(-0.1, 0.1)
        q.update(
            {
                f"{side}_hip_pitch": s * h,
                f"{side}_knee": s * k,
                f"{side}_ank_pitch": s * (h + k + u(-0.15, 0.15)),
                f"{side}_hip_yaw": u(-0.2, 0.2),
                f"{side}_hip_roll": roll,
                f"{side}_ank_roll": -roll + u(-0.05, 0.05),
                f"{side}_sho_pitch": u(-1.6, 1.6),
                f"{side}_sho_roll": s * max(1.3 + u(-0.6, 0.6), 0.3),
                f"{side}_el": u(-1.0, 1.0),
            }
        )
    return np.array([q[j] for j in OP3_JOINTS])


def _plausible(body: Embodiment, data: mujoco.MjData, floor_bodies: set[int]) -> bool:
    m = body.model
    if np.abs(data.qvel).max() > REST_SPEED:
        return False
    if data.xmat[body.root_body, 8] < UPRIGHT_COS[body.name]:
        return False
    robot = set(body.robot_bodies.tolist())
    for c in data.contact[: data.ncon]:
        if c.dist < -0.004:
            return False
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        if body.name == "op3" and (
            b1 in robot and b1 not in floor_bodies or b2 in robot and b2 not in floor_bodies
        ):
            return False  # only the feet may touch the floor
    return True


def build_pose_library(
    embodiment: str,
    count: int,
    seed: int = 0,
    metadata: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    max_trials_factor: int = 20,
) -> PoseLibrary:
    """`count` settled, upright, non-penetrating poses from random held joint targets."""
    if count <= 0:
        raise MbrlError(f"--count must be positive, got {count}")
    body = get_embodiment(embodiment)
    m = body.model
    data = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    steps = int(round(SETTLE_SECONDS / m.opt.timestep))
    feet = set()
    if embodiment == "op3":
        feet = {int(m.site_bodyid[s]) for s in body.end_effectors[2:4]}
    rq = body.root_qpos
    out: list[tuple[np.ndarray, float, np.ndarray]] = []
    trials = 0
    while len(out) < count:
        trials += 1
        if trials > max_trials_factor * count + 100:
            raise MbrlError(
                f"only {len(out)} of {count} poses were plausible after {trials} trials"
            )
        targets = _sample_joint_targets(body, rng)
        mujoco.mj_resetData(m, data)
        data.qpos[body.joint_qpos] = targets
        mujoco.mj_kinematics(m, data)
        lowest = min(
            data.geom_xpos[g, 2] - m.geom_rbound[g]
            for g in range(m.ngeom)
            if m.geom_bodyid[g] in set(body.robot_bodies.tolist()) and m.geom_contype[g]
        )
        data.qpos[rq + 2] += 0.005 - lowest + (data.qpos[rq + 2] - data.xpos[body.root_body, 2])
        for _ in range(steps):
            data.ctrl[:] = body.hold_ctrl(data, targets)
            mujoco.mj_step(m, data)
        mujoco.mj_forward(m, data)
        if _plausible(body, data, feet):
            out.append(
                (
                    data.qpos[body.joint_qpos].copy(),
                    float(data.qpos[rq + 2]),
                    data.qpos[rq + 3 : rq + 7].copy(),
                )
            )
            if progress is not None:
                progress(len(out), trials)
    meta = dict(metadata or {})
    meta.update(
        source="random-held-targets", seed=seed, trials=trials, settle_seconds=SETTLE_SECONDS
    )
    return PoseLibrary(
        embodiment,
        np.array([o[0] for o in out]),
        np.array([o[1] for o in out]),
        remove_heading(np.array([o[2] for o in out])),
        np.zeros((count, body.num_joints)),
        meta,
    )
