"""Batched forward kinematics and velocities from MuJoCo states, in numpy.

The planners score hundreds of particles at once, so observations and rewards are
computed from a *batch* of physics states without calling MuJoCo per state. This module
reproduces what `mj_kinematics`, `mj_comPos` and `mj_subtreeVel` give for a model's
bodies and sites (free, ball, slide and hinge joints; mocap bodies), looping over the
kinematic tree (tens of bodies) and vectorising over the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.physics_state import StateLayout

_FREE, _BALL, _SLIDE, _HINGE = (
    int(t)
    for t in (
        mujoco.mjtJoint.mjJNT_FREE,
        mujoco.mjtJoint.mjJNT_BALL,
        mujoco.mjtJoint.mjJNT_SLIDE,
        mujoco.mjtJoint.mjJNT_HINGE,
    )
)


@dataclass
class KinematicsBatch:
    """World-frame kinematics of a batch of states; arrays are [B, nbody, ...]."""

    xpos: np.ndarray  # body frame origins [B, nbody, 3]
    xquat: np.ndarray  # body orientations [B, nbody, 4]
    xmat: np.ndarray  # body rotation matrices [B, nbody, 3, 3]
    xipos: np.ndarray  # body centres of mass [B, nbody, 3]
    angvel: np.ndarray | None = None  # world angular velocity [B, nbody, 3]
    linvel: np.ndarray | None = None  # world linear velocity of the frame origin [B, nbody, 3]

    def point_velocity(self, body: int, point: np.ndarray) -> np.ndarray:
        """World velocity of a world-frame point [B, 3] rigidly attached to `body`."""
        assert self.linvel is not None and self.angvel is not None, "velocities not computed"
        return self.linvel[:, body] + geo.cross(self.angvel[:, body], point - self.xpos[:, body])


class BatchedKinematics:
    """Kinematics of one MjModel for batches of full physics states."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.layout = StateLayout.of(model)
        m = model
        self._mass = np.asarray(m.body_mass, dtype=np.float64)
        # Children lists for subtree sums (bodies are ordered parents first).
        self._parent = np.asarray(m.body_parentid)
        self._memo: list[tuple[tuple, KinematicsBatch]] = []

    # -- positions ----------------------------------------------------------------------
    def compute(self, states: np.ndarray, velocities: bool = True) -> KinematicsBatch:
        """Kinematics of a batch of states; the result's arrays are read-only.

        A task's observe, reward and termination functions all need the kinematics of the
        same states, so the last few results are remembered (keyed by the states' bytes):
        a planner step then pays for one pass, not three.
        """
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        key = (states.shape, states.tobytes())
        for memo_key, result in self._memo:
            if memo_key == key and (result.linvel is not None or not velocities):
                return result
        result = self._compute(states, velocities)
        for array in vars(result).values():
            if array is not None:
                array.setflags(write=False)
        self._memo = [(key, result)] + self._memo[:2]
        return result

    def _compute(self, states: np.ndarray, velocities: bool) -> KinematicsBatch:
        m = self.model
        qpos = self.layout.get(states, "qpos")
        qvel = self.layout.get(states, "qvel")
        batch = states.shape[0]
        nbody = m.nbody
        xpos = np.zeros((batch, nbody, 3))
        xquat = np.zeros((batch, nbody, 4))
        xquat[:, 0, 0] = 1.0
        xmat = np.zeros((batch, nbody, 3, 3))
        xmat[:, 0] = np.eye(3)
        angvel = np.zeros((batch, nbody, 3))
        linvel = np.zeros((batch, nbody, 3))
        if m.nmocap:
            mocap_pos = self.layout.get(states, "mocap_pos").reshape(batch, m.nmocap, 3)
            mocap_quat = self.layout.get(states, "mocap_quat").reshape(batch, m.nmocap, 4)

        for body in range(1, nbody):
            parent = self._parent[body]
            mocap_id = m.body_mocapid[body]
            if mocap_id >= 0:
                pos = mocap_pos[:, mocap_id].copy()
                quat = geo.quat_normalize(mocap_quat[:, mocap_id])
            else:
                pos = xpos[:, parent] + geo.rotate(xmat[:, parent], m.body_pos[body])
                quat = geo.quat_mul(xquat[:, parent], m.body_quat[body])
            # Motion contributed by this body's joints: (axis*rate, anchor) pairs.
            hinge_terms: list[tuple[np.ndarray, np.ndarray]] = []
            slide_terms: list[np.ndarray] = []
            free_vel = None
            for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]):
                jtype, qadr, dadr = m.jnt_type[j], m.jnt_qposadr[j], m.jnt_dofadr[j]
                if jtype == _FREE:
                    pos = qpos[:, qadr : qadr + 3].copy()
                    quat = geo.quat_normalize(qpos[:, qadr + 3 : qadr + 7])
                    free_vel = (qvel[:, dadr : dadr + 3], qvel[:, dadr + 3 : dadr + 6])
                    continue
                rot = geo.quat_to_mat(quat)
                anchor = pos + geo.rotate(rot, m.jnt_pos[j])
                if jtype == _SLIDE:
                    axis = geo.rotate(rot, m.jnt_axis[j])
                    pos = pos + axis * (qpos[:, qadr] - m.qpos0[qadr])[:, None]
                    slide_terms.append(axis * qvel[:, dadr, None])
                    continue
                if jtype == _HINGE:
                    axis = geo.rotate(rot, m.jnt_axis[j])
                    local = geo.axis_angle_to_quat(m.jnt_axis[j], qpos[:, qadr] - m.qpos0[qadr])
                    hinge_terms.append((axis * qvel[:, dadr, None], anchor))
                else:  # ball: angular velocity is expressed in the rotated (child) frame
                    local = geo.quat_normalize(qpos[:, qadr : qadr + 4])
                quat = geo.quat_mul(quat, local)
                pos = anchor - geo.rotate(geo.quat_to_mat(quat), m.jnt_pos[j])
                if jtype == _BALL:
                    omega = geo.rotate(geo.quat_to_mat(quat), qvel[:, dadr : dadr + 3])
                    hinge_terms.append((omega, anchor))
            xpos[:, body] = pos
            xquat[:, body] = quat
            xmat[:, body] = geo.quat_to_mat(quat)
            if not velocities:
                continue
            if free_vel is not None:
                linvel[:, body] = free_vel[0]
                angvel[:, body] = geo.rotate(xmat[:, body], free_vel[1])
                continue
            w = angvel[:, parent].copy()
            v = linvel[:, parent] + geo.cross(angvel[:, parent], pos - xpos[:, parent])
            for omega, anchor in hinge_terms:
                w = w + omega
                v = v + geo.cross(omega, pos - anchor)
            for lin in slide_terms:
                v = v + lin
            angvel[:, body] = w
            linvel[:, body] = v

        xipos = xpos + geo.rotate(xmat, m.body_ipos[None])
        return KinematicsBatch(
            xpos, xquat, xmat, xipos, angvel if velocities else None, linvel if velocities else None
        )

    # -- derived quantities ---------------------------------------------------------------
    def site_pose(self, kin: KinematicsBatch, site: int) -> tuple[np.ndarray, np.ndarray]:
        """World position [B, 3] and rotation matrix [B, 3, 3] of a site."""
        m = self.model
        body = m.site_bodyid[site]
        pos = kin.xpos[:, body] + geo.rotate(kin.xmat[:, body], m.site_pos[site])
        mat = kin.xmat[:, body] @ geo.quat_to_mat(m.site_quat[site])
        return pos, mat

    def subtree_com(self, kin: KinematicsBatch, root: int) -> np.ndarray:
        """Centre of mass [B, 3] of the subtree rooted at `root` (mj subtree_com)."""
        bodies = self.subtree_bodies(root)
        mass = self._mass[bodies]
        return np.einsum("b,nbk->nk", mass, kin.xipos[:, bodies]) / mass.sum()

    def subtree_linvel(self, kin: KinematicsBatch, root: int) -> np.ndarray:
        """Linear velocity [B, 3] of the subtree's centre of mass (mj subtree_linvel)."""
        bodies = self.subtree_bodies(root)
        mass = self._mass[bodies]
        com_vel = kin.linvel[:, bodies] + geo.cross(
            kin.angvel[:, bodies], kin.xipos[:, bodies] - kin.xpos[:, bodies]
        )
        return np.einsum("b,nbk->nk", mass, com_vel) / mass.sum()

    def subtree_bodies(self, root: int) -> np.ndarray:
        inside = np.zeros(self.model.nbody, dtype=bool)
        inside[root] = True
        for body in range(root + 1, self.model.nbody):
            inside[body] = inside[self._parent[body]]
        return np.flatnonzero(inside)
