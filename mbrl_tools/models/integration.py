"""Closed-form integration of task observations from predicted proprioception (app. C.2).

Task observations are never predicted by a network. Given the observation at t and the
(predicted) proprioception at t+1, each integrator computes its task groups at t+1:

* walking, `target_direction` = R_torso^T e_target: the torso turns by
  dR = exp([w dt]x) over one control step (w the torso-frame gyro), so
  e_{t+1} = dR^T e_t. The rotation is applied exactly (Rodrigues); the only error is
  treating w as constant over dt. `scheme="next"` uses w_{t+1} (the paper: the
  predicted gyro), `"midpoint"` the mean of w_t and w_{t+1} (trapezoidal; more exact).
* GTTP (`target_joints`, `target_root_pos/quat`, `target_bodies_pos/quat`):
  `gttp_integration.GttpIntegrator`, which also needs a kinematics model (joint angles
  -> torso-frame body poses); the dynamics model owns it and passes it in.

`task_integrators(spec)` picks the integrators covering every task group of a spec and
fails, naming the group, when one has none.
"""

from __future__ import annotations

from typing import Mapping, Protocol

import torch

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.models.gttp_integration import GTTP_GROUPS, GttpIntegrator, KinematicsFn
from mbrl_tools.models.structure import embodiment_groups

Obs = Mapping[str, torch.Tensor]


def rotate_by_rate_inverse(v: torch.Tensor, rate: torch.Tensor, dt: float) -> torch.Tensor:
    """dR^T v for dR = exp([rate*dt]x): a vector seen from a frame turning at `rate` (body frame)."""
    r = rate * dt
    theta2 = (r * r).sum(-1, keepdim=True)
    small = theta2 < 1e-8
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    sinc = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    cosc = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta * theta))
    cos = torch.where(small, 1.0 - theta2 / 2.0, torch.cos(theta))
    rv = (r * v).sum(-1, keepdim=True)
    return v * cos - torch.cross(r, v, dim=-1) * sinc + r * rv * cosc


class TaskIntegrator(Protocol):
    groups: tuple[str, ...]

    def __call__(self, obs: Obs, next_proprio: Obs, dt: float) -> dict[str, torch.Tensor]:
        """Task groups at t+1 from all groups at t and the proprioception at t+1."""


class WalkingIntegrator:
    """`target_direction` at t+1: the egocentric direction rotated by the integrated gyro."""

    def __init__(self, gyro: str, group: str = "target_direction", scheme: str = "midpoint"):
        if scheme not in ("next", "midpoint"):
            raise ValueError(f"unknown integration scheme {scheme!r}")
        self.gyro, self.group, self.scheme = gyro, group, scheme
        self.groups = (group,)

    def __call__(self, obs: Obs, next_proprio: Obs, dt: float) -> dict[str, torch.Tensor]:
        rate = next_proprio[self.gyro]
        if self.scheme == "midpoint":
            rate = 0.5 * (obs[self.gyro] + rate)
        return {self.group: rotate_by_rate_inverse(obs[self.group], rate, dt)}


DEFAULT_SCHEME = "midpoint"


def is_gttp(spec: TaskSpec) -> bool:
    """Whether `spec` has the GTTP task groups (and so needs a kinematics model)."""
    names = {g.name for g in spec.task_groups}
    return all(g in names for g in GTTP_GROUPS)


def task_integrators(
    spec: TaskSpec, scheme: str = DEFAULT_SCHEME, kinematics: KinematicsFn | None = None
) -> list[TaskIntegrator]:
    """Integrators producing every task group of `spec`, or an error naming the uncovered ones.

    GTTP specs need `kinematics` (joint angles -> torso-frame body positions, quaternions).
    """
    names = [g.name for g in spec.task_groups]
    integrators: list[TaskIntegrator] = []
    if not names:
        return integrators
    roles = embodiment_groups(spec)
    if roles.gyro is None or roles.velocimeter is None:
        raise MbrlError(
            f"task {spec.name}: embodiment {spec.embodiment!r} declares no gyro / velocimeter "
            f"groups, which its task observation groups {names} would be integrated from"
        )
    if "target_direction" in names:
        integrators.append(WalkingIntegrator(roles.gyro, scheme=scheme))
    if is_gttp(spec):
        if kinematics is None:
            raise MbrlError(f"task {spec.name}: GTTP task observations need a kinematics model")
        integrators.append(GttpIntegrator(embodiment_groups(spec), kinematics, scheme=scheme))
    covered = {g for i in integrators for g in i.groups}
    missing = [n for n in names if n not in covered]
    if missing:
        raise MbrlError(
            f"task {spec.name}: no closed-form integrator for task observation groups "
            f"{missing} (supported: walking's target_direction and the GTTP target_* groups)"
        )
    return integrators
