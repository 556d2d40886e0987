"""GTTP's dense reward and task observation, written twice with the same bits.

`dense_reward` and `task_observation` work on batches of `PoseFeatures` in numpy (the
planners' hundreds of particles); `OneState` computes the same for one state in Python
floats (the environment's step, where a numpy call on a 9-element array costs more than
its arithmetic: the step spent ~0.3 ms in ~100 such calls).

Why they agree bit for bit: every quantity is written as the same sequence of IEEE
operations, each correctly rounded the same way in numpy's elementwise loops and in
Python floats (+, -, *, /, sqrt, abs; atan2 is libm's in both): products and rotations
component by component, sums over bodies and joints added in order, never by numpy's
pairwise `sum`, einsum or BLAS. Only `exp` is numpy's in both (numpy's vectorised exp is
not libm's). tests/envs/test_gttp.py holds the two equal to each other and to the
batched functions on whole episodes.

The formulas (appendix A.2) are in gttp.py's docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.base import Observation


@dataclass
class PoseFeatures:
    """What rewards and observations read from one robot configuration; [B, ...]."""

    root_pos: np.ndarray  # torso position [B, 3]
    body_pos: np.ndarray  # pose bodies (torso first: body_pos[:, 0] is root_pos) [B, nb+1, 3]
    body_quat: np.ndarray  # [B, nb+1, 4]
    com: np.ndarray  # [B, 3]
    app: np.ndarray  # appendage sites [B, ne, 3]
    joints: np.ndarray  # [B, J]
    joints_vel: np.ndarray  # [B, J]


# -- batched (numpy) -------------------------------------------------------------------------
def _sq(v: np.ndarray) -> np.ndarray:
    """|v|^2 over the last axis (3), x + y + z in order."""
    return v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2]


def _sum_in_order(x: np.ndarray) -> np.ndarray:
    """Sum over the last axis, first to last."""
    out = x[..., 0]
    for k in range(1, x.shape[-1]):
        out = out + x[..., k]
    return out


def relative_quats(agent: PoseFeatures, target: PoseFeatures) -> np.ndarray:
    """conj(q_b) q_b_ref [B, nb+1, 4]: each pose body's rotation to its target (body frame)."""
    a, b = agent.body_quat, target.body_quat
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        [
            aw * bw + ax * bx + ay * by + az * bz,
            aw * bx - ax * bw - ay * bz + az * by,
            aw * by + ax * bz - ay * bw - az * bx,
            aw * bz - ax * by + ay * bx - az * bw,
        ],
        axis=-1,
    )


def _angle2(rel: np.ndarray) -> np.ndarray:
    """sum_b angle_b^2 [B]; angle_b = 2 atan2(|v|, |w|) is the rotation angle of rel_b."""
    angle = 2.0 * np.arctan2(np.sqrt(_sq(rel[..., 1:])), np.abs(rel[..., 0]))
    return _sum_in_order(angle * angle)


def _posture2(
    agent_points: np.ndarray,
    agent_root: np.ndarray,
    target_points: np.ndarray,
    target_root: np.ndarray,
) -> np.ndarray:
    """sum_k |(p_k - p_root) - (p_k_ref - p_root_ref)|^2 [B] over points [B, K, 3]."""
    rel = (agent_points - agent_root[:, None]) - (target_points - target_root[:, None])
    return _sum_in_order(_sq(rel))


def dense_reward(
    embodiment: str,
    mass_multiplier: float,
    agent: PoseFeatures,
    target: PoseFeatures,
    rel: np.ndarray | None = None,
) -> np.ndarray:
    """r_dense [B] of appendix A.2 (`rel`: `relative_quats(agent, target)`, if computed)."""
    if rel is None:
        rel = relative_quats(agent, target)
    d = np.sqrt(_sq(agent.com - target.com))
    angle2 = _angle2(rel)
    if embodiment == "ant":
        d_root = np.sqrt(_sq(agent.root_pos - target.root_pos))
        r_pos = np.exp(
            -0.85 * _posture2(agent.body_pos, agent.root_pos, target.body_pos, target.root_pos)
        )
        r_quat = np.exp(-4.0 * angle2)
        r_pose = 0.5 * np.exp(-d_root) * (0.4 * r_pos + 0.6 * r_quat) + 0.5 * np.exp(-0.1 * d_root)
    else:
        r_com = np.exp(-40.0 * (d * d))
        dv = agent.joints_vel - target.joints_vel
        r_vel = np.exp(-0.1 * _sum_in_order(dv * dv))
        r_app = np.exp(-160.0 * _posture2(agent.app, agent.root_pos, target.app, target.root_pos))
        r_quat = np.exp(-2.0 * angle2)
        r_pose = 0.1 * r_com + 0.1 * r_vel + 0.15 * r_app + 0.65 * r_quat
    md = mass_multiplier * d
    near, far = md / 0.3, md / 2.0
    return 0.6 * np.exp(-(near * near)) * r_pose + 0.4 * np.exp(-(far * far))


def _canonical(q: np.ndarray) -> np.ndarray:
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def task_observation(
    agent: PoseFeatures, target: PoseFeatures, torso_mat: np.ndarray, rel: np.ndarray | None = None
) -> Observation:
    """The egocentric `target_*` groups [B, ...]; `torso_mat` [B, 9] is the torso's xmat."""
    if rel is None:
        rel = relative_quats(agent, target)
    rel = _canonical(rel)
    batch = agent.joints.shape[0]
    return {
        "target_joints": target.joints - agent.joints,
        "target_root_pos": geo.in_frame(torso_mat, target.root_pos - agent.root_pos),
        "target_root_quat": rel[:, 0],
        "target_bodies_pos": geo.in_frame(
            torso_mat, target.body_pos[:, 1:] - agent.body_pos[:, 1:]
        ).reshape(batch, -1),
        "target_bodies_quat": rel[:, 1:].reshape(batch, -1),
    }


# -- one state (Python floats) ---------------------------------------------------------------
_exp = np.exp  # numpy's, in both paths (see above)


def _in_order(values: list[float]) -> float:
    """Sum first to last (as `_sum_in_order`; the built-in sum starts from 0 and, from
    Python 3.12, compensates)."""
    total = values[0]
    for v in values[1:]:
        total = total + v
    return total


class OneState:
    """The batched functions above for one state and a fixed target, in Python floats.

    Built once per target (its features and the target-only parts, as lists); `step`
    takes the agent's features as Python floats and returns (r_dense, task observation),
    equal to `dense_reward` and `task_observation` on the same state as a batch of one. Written
    out flat (no helper calls per body): the loop over bodies is most of the env's step.
    """

    def __init__(self, embodiment: str, mass_multiplier: float, target: PoseFeatures):
        self.ant, self.mass = embodiment == "ant", float(mass_multiplier)
        one = {
            name: np.asarray(getattr(target, name))[0].tolist()
            for name in PoseFeatures.__dataclass_fields__
        }
        self.root, self.com = one["root_pos"], one["com"]
        self.joints, self.joints_vel = one["joints"], one["joints_vel"]
        rx, ry, rz = self.root
        # per pose body: target position, target position - target root, target quaternion
        self.bodies = [
            (*p, p[0] - rx, p[1] - ry, p[2] - rz, *q)
            for p, q in zip(one["body_pos"], one["body_quat"])
        ]
        self.app_rel = [(p[0] - rx, p[1] - ry, p[2] - rz) for p in one["app"]]

    def step(
        self,
        root: Sequence[float],
        bodies: Iterable[Sequence[float]],
        com: Sequence[float],
        app: Iterable[Sequence[float]],
        joints: Sequence[float],
        joints_vel: Sequence[float],
        m: Sequence[float],
    ) -> tuple[float, list[float]]:
        """(r_dense, task observation) of the agent's features: `bodies` gives each pose
        body's position and quaternion (7 numbers, torso first), `app` each appendage's
        position, `m` is the torso's xmat (9).

        The observation is one flat list, the `target_*` groups in the spec's order. The
        torso is the first pose body (its position is `root`), so its terms are the loop's
        first: the sums over bodies start from 0.0 (0.0 + x is x for the non-negative
        squares summed), and its egocentric target offset is `target_root_pos`."""
        atan2, sqrt = math.atan2, math.sqrt
        m0, m1, m2, m3, m4, m5, m6, m7, m8 = m
        rx, ry, rz = root
        rel: list[float] = []  # canonical relative quaternions, flat, torso first
        ego: list[float] = []  # target minus current position in the torso frame, flat, torso first
        angle2 = posture = 0.0  # sums over the bodies, torso first, in order
        ant = self.ant  # only the Ant's reward has the posture term
        for (tx, ty, tz, ex, ey, ez, bw, bx, by, bz), (px, py, pz, aw, ax, ay, az) in zip(
            self.bodies, bodies
        ):
            w = aw * bw + ax * bx + ay * by + az * bz
            x = aw * bx - ax * bw - ay * bz + az * by
            y = aw * by + ax * bz - ay * bw - az * bx
            z = aw * bz - ax * by + ay * bx - az * bw
            angle = 2.0 * atan2(sqrt(x * x + y * y + z * z), abs(w))
            angle2 = angle2 + angle * angle
            rel += (-w, -x, -y, -z) if w < 0 else (w, x, y, z)
            if ant:
                ex, ey, ez = (px - rx) - ex, (py - ry) - ey, (pz - rz) - ez
                posture = posture + (ex * ex + ey * ey + ez * ez)
            x, y, z = tx - px, ty - py, tz - pz  # geo.in_frame_one, inlined
            ego += (x * m0 + y * m3 + z * m6, x * m1 + y * m4 + z * m7, x * m2 + y * m5 + z * m8)
        tcx, tcy, tcz = self.com
        cx, cy, cz = com[0] - tcx, com[1] - tcy, com[2] - tcz
        d = sqrt(cx * cx + cy * cy + cz * cz)
        md = self.mass * d
        near, far = md / 0.3, md / 2.0
        if self.ant:
            tx, ty, tz = self.root
            dx, dy, dz = rx - tx, ry - ty, rz - tz
            d_root = sqrt(dx * dx + dy * dy + dz * dz)
            e0, e1, e2, e3, e4, e5 = _exp(
                [
                    -0.85 * posture,
                    -4.0 * angle2,
                    -d_root,
                    -0.1 * d_root,
                    -(near * near),
                    -(far * far),
                ]
            ).tolist()
            r_pose = 0.5 * e2 * (0.4 * e0 + 0.6 * e1) + 0.5 * e3
        else:
            vel = _in_order([(v - t) * (v - t) for v, t in zip(joints_vel, self.joints_vel)])
            appendages = []
            for (px, py, pz), (ex, ey, ez) in zip(app, self.app_rel):
                ex, ey, ez = (px - rx) - ex, (py - ry) - ey, (pz - rz) - ez
                appendages.append(ex * ex + ey * ey + ez * ez)
            e0, e1, e2, e3, e4, e5 = _exp(
                [
                    -40.0 * (d * d),
                    -0.1 * vel,
                    -160.0 * _in_order(appendages),
                    -2.0 * angle2,
                    -(near * near),
                    -(far * far),
                ]
            ).tolist()
            r_pose = 0.1 * e0 + 0.1 * e1 + 0.15 * e2 + 0.65 * e3
        dense = 0.6 * e4 * r_pose + 0.4 * e5
        task = [t - a for t, a in zip(self.joints, joints)]
        task += ego[:3]  # the root, then the other bodies
        task += rel[:4]
        task += ego[3:]
        task += rel[4:]
        return dense, task
