"""Closed-form integration of the GTTP task observations (appendix C.2), torch, batched.

Notation (all egocentric, torso frame at t unless said): torso-frame gyro w and
velocimeter v (the IMU site sits at the torso origin with the torso's orientation on
both embodiments), joint angles q, and the non-torso bodies' poses relative to the torso
x_b (position, torso frame) and y_b (orientation, conj(Q_torso) Q_b) from the kinematics
model (or the true kinematics). Over one control step the torso turns by
dq = exp(w dt / 2) (quaternion; dR its matrix, R_{t+1} = R_t dR) and moves by
d = R_t^T (p_{t+1} - p_t), Euler-integrated as dt (v_t + dR v_{t+1}) / 2 ("midpoint")
or dt dR v_{t+1} ("next", the paper's predicted-velocity Euler step). Then, exactly:

  target_joints'      = target_joints - (q_{t+1} - q_t)
  target_root_pos'    = dR^T (target_root_pos - d)
  target_root_quat'   = conj(dq) target_root_quat
  target_bodies_pos'  = dR^T (target_bodies_pos + x_b,t - d) - x_b,t+1
  target_bodies_quat' = conj(y_b,t+1) conj(dq) y_b,t target_bodies_quat

(quaternions re-canonicalised to w >= 0, as the task observes them). The only errors
are those of dq and d (w and v treated as constant / trapezoidal over dt) and of the
kinematics model. Derivation: the target is fixed in the world, so each relative
quantity at t+1 is the one at t re-expressed through the torso's motion.
"""

from __future__ import annotations

from typing import Callable, Mapping

import torch

from mbrl_tools.models.structure import EmbodimentGroups

Obs = Mapping[str, torch.Tensor]
# joint angles [..., nj] -> (positions [..., nb, 3], unit quaternions [..., nb, 4]), torso frame
KinematicsFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]

GTTP_GROUPS = (
    "target_joints",
    "target_root_pos",
    "target_root_quat",
    "target_bodies_pos",
    "target_bodies_quat",
)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of (w, x, y, z) quaternions [..., 4] (broadcasting)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """R(q) v for unit quaternions q [..., 4] and vectors v [..., 3] (broadcasting)."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * torch.cross(u.expand_as(v), v, dim=-1)
    return v + w * t + torch.cross(u.expand_as(v), t, dim=-1)


def canonical(q: torch.Tensor) -> torch.Tensor:
    """q or -q, whichever has w >= 0 (the task's convention)."""
    return torch.where(q[..., :1] < 0, -q, q)


def quat_from_rate(rate: torch.Tensor, dt: float) -> torch.Tensor:
    """exp(rate dt / 2): the rotation by the body-frame angular velocity `rate` over dt."""
    r = rate * dt
    theta2 = (r * r).sum(-1, keepdim=True)
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    half_sinc = torch.where(small, 0.5 - theta2 / 48.0, torch.sin(0.5 * theta) / theta)
    cos = torch.where(small, 1.0 - theta2 / 8.0, torch.cos(0.5 * theta))
    return torch.cat([cos, r * half_sinc], dim=-1)


def torso_motion(
    obs: Obs, next_proprio: Obs, dt: float, roles: EmbodimentGroups, scheme: str = "midpoint"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Euler-integrated torso motion over one step: rotation dq [B, 4] (R_{t+1} = R_t dR)
    and translation d [B, 3] in the torso frame of t."""
    w1, v1 = next_proprio[roles.gyro], next_proprio[roles.velocimeter]
    rate = 0.5 * (obs[roles.gyro] + w1) if scheme == "midpoint" else w1
    dq = quat_from_rate(rate, dt)
    v1_t = quat_rotate(dq, v1)  # v_{t+1} in the frame of t
    d = 0.5 * dt * (obs[roles.velocimeter] + v1_t) if scheme == "midpoint" else dt * v1_t
    return dq, d


def integrate_gttp(
    obs: Obs,
    next_proprio: Obs,
    roles: EmbodimentGroups,
    dq: torch.Tensor,
    d: torch.Tensor,
    poses_t: tuple[torch.Tensor, torch.Tensor],
    poses_next: tuple[torch.Tensor, torch.Tensor],
) -> dict[str, torch.Tensor]:
    """The GTTP task groups at t+1 [B, ...] from the groups at t, the joint angles at t+1,
    the torso motion (dq, d; `torso_motion`) and the torso-frame body poses
    (pos [B, nb, 3], quat [B, nb, 4]) at t and t+1. Exact for the true motion and poses."""
    inv = quat_conj(dq)
    x0, y0 = poses_t
    x1, y1 = poses_next
    batch = d.shape[0]
    bodies_pos = obs["target_bodies_pos"].reshape(batch, -1, 3)
    bodies_quat = obs["target_bodies_quat"].reshape(batch, -1, 4)
    inv_b = inv[:, None]
    new_bodies_pos = quat_rotate(inv_b, bodies_pos + x0 - d[:, None]) - x1
    new_bodies_quat = quat_mul(quat_conj(y1), quat_mul(inv_b, quat_mul(y0, bodies_quat)))
    return {
        "target_joints": obs["target_joints"]
        - (next_proprio[roles.joint_angles] - obs[roles.joint_angles]),
        "target_root_pos": quat_rotate(inv, obs["target_root_pos"] - d),
        "target_root_quat": canonical(quat_mul(inv, obs["target_root_quat"])),
        "target_bodies_pos": new_bodies_pos.reshape(batch, -1),
        "target_bodies_quat": canonical(new_bodies_quat).reshape(batch, -1),
    }


class GttpIntegrator:
    """TaskIntegrator for the GTTP groups; body poses from a kinematics model of joint angles."""

    groups = GTTP_GROUPS

    def __init__(self, roles: EmbodimentGroups, kinematics: KinematicsFn, scheme: str = "midpoint"):
        if scheme not in ("next", "midpoint"):
            raise ValueError(f"unknown integration scheme {scheme!r}")
        self.roles, self.kinematics, self.scheme = roles, kinematics, scheme

    def __call__(self, obs: Obs, next_proprio: Obs, dt: float) -> dict[str, torch.Tensor]:
        q0, q1 = obs[self.roles.joint_angles], next_proprio[self.roles.joint_angles]
        pos, quat = self.kinematics(torch.stack([q0, q1]))  # one batched call for t and t+1
        dq, d = torso_motion(obs, next_proprio, dt, self.roles, self.scheme)
        return integrate_gttp(
            obs, next_proprio, self.roles, dq, d, (pos[0], quat[0]), (pos[1], quat[1])
        )
