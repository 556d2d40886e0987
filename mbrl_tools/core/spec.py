"""Task specifications: observation groups, action bounds, timing.

A spec is plain data (JSON-serialisable) so that logs and checkpoints can carry it and a
stage can refuse an artifact whose spec does not fit the task it is asked to run.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class ObsGroup:
    """One named observation group, e.g. `joints_pos` (8,), proprioceptive or task."""

    name: str
    shape: tuple[int, ...]
    proprioceptive: bool

    @property
    def size(self) -> int:
        return int(math.prod(self.shape))


@dataclass(frozen=True)
class TaskSpec:
    """Everything a consumer needs to know about a task without building it."""

    name: str
    embodiment: str
    observation_groups: tuple[ObsGroup, ...]
    action_shape: tuple[int, ...]
    action_minimum: tuple[float, ...]
    action_maximum: tuple[float, ...]
    control_dt: float
    physics_dt: float
    episode_steps: int
    task_state_size: int
    physics_state_size: int
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def proprio_groups(self) -> tuple[ObsGroup, ...]:
        return tuple(g for g in self.observation_groups if g.proprioceptive)

    @property
    def task_groups(self) -> tuple[ObsGroup, ...]:
        return tuple(g for g in self.observation_groups if not g.proprioceptive)

    @property
    def proprio_size(self) -> int:
        return sum(g.size for g in self.proprio_groups)

    @property
    def action_size(self) -> int:
        return int(math.prod(self.action_shape))

    def group(self, name: str) -> ObsGroup:
        for g in self.observation_groups:
            if g.name == name:
                return g
        raise KeyError(f"task {self.name} has no observation group {name!r}")

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["observation_groups"] = [
            {"name": g.name, "shape": list(g.shape), "proprioceptive": g.proprioceptive}
            for g in self.observation_groups
        ]
        for key in ("action_shape", "action_minimum", "action_maximum"):
            out[key] = list(out[key])
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "TaskSpec":
        data = dict(data)
        data["observation_groups"] = tuple(
            ObsGroup(g["name"], tuple(g["shape"]), bool(g["proprioceptive"]))
            for g in data["observation_groups"]
        )
        for key in ("action_shape", "action_minimum", "action_maximum"):
            data[key] = tuple(data[key])
        return cls(**data)

    def compatibility_errors(self, other: "TaskSpec", proprio_only: bool = False) -> list[str]:
        """What differs between two specs in ways that break a model/policy/log."""
        errors = []
        if self.embodiment != other.embodiment:
            errors.append(f"embodiment {other.embodiment!r} != {self.embodiment!r}")
        mine = self.proprio_groups if proprio_only else self.observation_groups
        theirs = other.proprio_groups if proprio_only else other.observation_groups
        a = {g.name: g.shape for g in mine}
        b = {g.name: g.shape for g in theirs}
        if a != b:
            missing = sorted(set(a) - set(b))
            extra = sorted(set(b) - set(a))
            changed = sorted(k for k in set(a) & set(b) if a[k] != b[k])
            parts = []
            if missing:
                parts.append(f"missing groups {missing}")
            if extra:
                parts.append(f"unexpected groups {extra}")
            if changed:
                parts.append(f"shape differs for {changed}")
            errors.append("observation groups differ: " + "; ".join(parts))
        if tuple(self.action_shape) != tuple(other.action_shape):
            errors.append(f"action shape {tuple(other.action_shape)} != {tuple(self.action_shape)}")
        return errors
