"""How a task's observation groups map onto the structured model.

`ObsLayout` fixes one flat order for observations inside models (proprioceptive groups
in spec order, then task groups), so that hot paths work on one [B, D] tensor and dicts
only appear at the boundaries. `EMBODIMENT_GROUPS` declares, per embodiment, which
proprioceptive groups are joint angles / joint velocities / gyro / velocimeter: the
model's joint-angle equation and the task-observation integrators need to know.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
import torch

from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.core.errors import MbrlError


@dataclass(frozen=True)
class EmbodimentGroups:
    """Names of the proprioceptive groups with a physical role in the model.

    Without joint angles (None) the model is plain per group: every group integrates its
    own predicted rate, with no joint-angle equation (see `dynamics.StructuredDynamics`)."""

    joint_angles: str | None = None
    joint_velocities: str | None = None
    gyro: str | None = (
        None  # torso angular velocity, torso frame (None: the body has no orientation)
    )
    velocimeter: str | None = None  # torso linear velocity, torso frame


# Extend here for a new embodiment (the group names its task spec uses).
EMBODIMENT_GROUPS: dict[str, EmbodimentGroups] = {
    "ant": EmbodimentGroups("joints_pos", "joints_vel", "sensors_gyro", "sensors_velocimeter"),
    "op3": EmbodimentGroups("joints_pos", "joints_vel", "sensors_gyro", "sensors_velocimeter"),
    # slide joints: q = the mass's position, qdot its velocity; no torso frame, so no task
    # observation that needs one (the walking and GTTP integrators refuse it)
    "point-mass": EmbodimentGroups("position", "velocity"),
    # The Control Suite: plain per-group models. The walker observes body orientations, not
    # joint angles; the humanoid's `velocity` also holds the free root's 6 DoF, so it is not
    # the joint-angle group's rate. No torso gyro / velocimeter groups, and no task groups.
    "walker": EmbodimentGroups(),
    "humanoid": EmbodimentGroups(),
}


def embodiment_groups(spec: TaskSpec) -> EmbodimentGroups:
    """The declared roles for `spec.embodiment`, checked against the spec's groups."""
    roles = EMBODIMENT_GROUPS.get(spec.embodiment)
    if roles is None:
        raise MbrlError(
            f"no structured-model group mapping for embodiment {spec.embodiment!r} "
            f"(known: {sorted(EMBODIMENT_GROUPS)}); add one to "
            f"mbrl_tools/models/structure.py:EMBODIMENT_GROUPS"
        )
    proprio = {g.name: g.size for g in spec.proprio_groups}
    for role, name in vars(roles).items():
        if name is not None and name not in proprio:
            raise MbrlError(
                f"task {spec.name}: embodiment {spec.embodiment!r} declares {role}={name!r}, "
                f"which is not a proprioceptive group of the task ({sorted(proprio)})"
            )
    if (roles.joint_angles is None) != (roles.joint_velocities is None):
        raise MbrlError(
            f"embodiment {spec.embodiment!r}: declare both joint_angles and joint_velocities, or neither"
        )
    if (
        roles.joint_angles is not None
        and proprio[roles.joint_angles] != proprio[roles.joint_velocities]
    ):
        raise MbrlError(
            f"task {spec.name}: {roles.joint_angles} and {roles.joint_velocities} differ in size"
        )
    return roles


@dataclass(frozen=True)
class ObsLayout:
    """Flat order of observation groups inside models: proprio groups, then task groups."""

    groups: tuple[ObsGroup, ...]
    slices: Mapping[str, slice]
    proprio_size: int
    size: int

    @classmethod
    def from_spec(cls, spec: TaskSpec) -> "ObsLayout":
        groups = spec.proprio_groups + spec.task_groups
        slices, offset = {}, 0
        for g in groups:
            slices[g.name] = slice(offset, offset + g.size)
            offset += g.size
        return cls(groups, slices, spec.proprio_size, offset)

    @property
    def proprio_groups(self) -> tuple[ObsGroup, ...]:
        return tuple(g for g in self.groups if g.proprioceptive)

    @property
    def task_groups(self) -> tuple[ObsGroup, ...]:
        return tuple(g for g in self.groups if not g.proprioceptive)

    def index(self, name: str | None) -> np.ndarray:
        """Flat positions of group `name` (none for None: a role the embodiment does not have)."""
        if name is None:
            return np.arange(0)
        s = self.slices[name]
        return np.arange(s.start, s.stop)

    def flatten(self, obs: Mapping[str, np.ndarray | torch.Tensor]) -> torch.Tensor:
        """[..., D] float tensor from a dict of [..., *shape] arrays (any leading dims)."""
        parts = []
        for g in self.groups:
            if g.name not in obs:
                raise MbrlError(f"observation has no group {g.name!r} (has {sorted(obs)})")
            v = torch.as_tensor(obs[g.name])
            lead = v.shape[: v.dim() - len(g.shape)]
            parts.append(v.reshape(*lead, g.size).float())
        return torch.cat(parts, dim=-1)

    def unflatten(self, flat: torch.Tensor, proprio_only: bool = False) -> dict[str, torch.Tensor]:
        """Dict of views [..., *shape] of a flat [..., D] (or [..., P]) tensor."""
        groups = self.proprio_groups if proprio_only else self.groups
        lead = flat.shape[:-1]
        return {g.name: flat[..., self.slices[g.name]].reshape(*lead, *g.shape) for g in groups}
