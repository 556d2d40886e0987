"""Learned forward kinematics for GTTP (appendix C): joint angles -> body poses.

Two MLPs on the (normalised) joint angles: one for the bodies' positions [B, nb, 3], one
for their orientations as unit quaternions [B, nb, 4] (w, x, y, z), both in the torso
(egocentric) frame. Trained on logged joint angles against the true poses with the
squared position error plus a quaternion distance, 1 - |<q, q_hat>| (zero for q and -q,
which are the same rotation), summed over bodies and averaged over samples/time.
`torso_frame_poses` computes those training targets (and the exact poses the GTTP
integrator's tests use) from logged physics states with the numpy `BatchedKinematics`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn

from mbrl_tools.envs import geometry as geo
from mbrl_tools.envs.embodiment import Embodiment

from mbrl_tools.models.networks import mlp


def quaternion_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """1 - |<a, b>| per quaternion [...]: 0 for the same rotation, 1 for 180 degrees apart."""
    return 1.0 - (a * b).sum(-1).abs()


def torso_frame_poses(
    body: Embodiment, physics_states: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact poses of `body.bodies` relative to the torso [B, nb, 3], [B, nb, 4] (w >= 0).

    Position R_torso^T (p_b - p_torso); orientation conj(Q_torso) Q_b: what the GTTP
    integrator needs, and a function of the joint angles alone (the free joint drops out).
    """
    kin = body.kin.compute(np.atleast_2d(physics_states), velocities=False)
    torso_pos, torso_quat = kin.xpos[:, body.torso], kin.xquat[:, body.torso]
    mat = geo.quat_to_mat(torso_quat)
    pos = geo.rotate_inverse(mat[:, None], kin.xpos[:, body.bodies] - torso_pos[:, None])
    quat = geo.quat_mul(geo.quat_conj(torso_quat)[:, None], kin.xquat[:, body.bodies])
    return pos, quat * np.where(quat[..., :1] < 0, -1.0, 1.0)


class KinematicsModel(nn.Module):
    def __init__(
        self,
        num_joints: int,
        num_bodies: int,
        hidden: Sequence[int] = (256, 256),
        joint_mean: torch.Tensor | None = None,
        joint_std: torch.Tensor | None = None,
    ):
        super().__init__()
        self.num_bodies = int(num_bodies)
        self.register_buffer(
            "joint_mean", torch.zeros(num_joints) if joint_mean is None else joint_mean.float()
        )
        self.register_buffer(
            "joint_std", torch.ones(num_joints) if joint_std is None else joint_std.float()
        )
        self.position_net = mlp(num_joints, 3 * num_bodies, tuple(hidden), output_scale=1.0)
        self.orientation_net = mlp(num_joints, 4 * num_bodies, tuple(hidden), output_scale=1.0)
        with torch.no_grad():  # start near the identity rotation
            self.orientation_net[-1].bias.view(num_bodies, 4)[:, 0] += 1.0

    def forward(self, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions [..., nb, 3] and unit quaternions [..., nb, 4] from joint angles [..., nj]."""
        x = (joints - self.joint_mean) / self.joint_std
        lead = joints.shape[:-1]
        pos = self.position_net(x).view(*lead, self.num_bodies, 3)
        quat = torch.nn.functional.normalize(
            self.orientation_net(x).view(*lead, self.num_bodies, 4), dim=-1
        )
        return pos, quat


def kinematics_loss(
    model: KinematicsModel, joints: torch.Tensor, positions: torch.Tensor, quaternions: torch.Tensor
) -> torch.Tensor:
    """Squared position error + quaternion distance, summed over bodies, averaged over samples."""
    pos, quat = model(joints)
    per_sample = (pos - positions).pow(2).sum((-1, -2)) + quaternion_distance(
        quat, quaternions
    ).sum(-1)
    return per_sample.mean()


@torch.no_grad()
def kinematics_errors(
    model: KinematicsModel, joints: torch.Tensor, positions: torch.Tensor, quaternions: torch.Tensor
) -> dict[str, float]:
    """Position RMSE (m, per coordinate) and mean rotation error (degrees) over all bodies."""
    pos, quat = model(joints)
    dot = (quat * quaternions).sum(-1).abs().clamp(max=1.0)
    return {
        "position_rmse": float((pos - positions).pow(2).mean().sqrt()),
        "rotation_error_deg": float(torch.rad2deg(2.0 * torch.acos(dot)).mean()),
    }
