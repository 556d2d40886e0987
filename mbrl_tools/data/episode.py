"""The in-memory record of one episode, as logged.

Lengths: T actions and rewards, T + 1 observations / physics states / task states (the
last one is the state the episode ended in).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

STEP_FIELDS = ("actions", "rewards", "discounts", "log_probs")
STATE_FIELDS = ("physics_states", "task_states")


@dataclass
class Episode:
    index: int
    seed: int
    observations: dict[str, np.ndarray]  # group -> [T+1, *shape] float32
    actions: np.ndarray  # [T, nu] float32, the executed action
    rewards: np.ndarray  # [T] float32
    discounts: np.ndarray  # [T] float32: 0 where the episode terminated, else 1
    log_probs: np.ndarray  # [T] float32: behaviour log-probability of each action
    physics_states: np.ndarray  # [T+1, nstate] float64 (mjSTATE_FULLPHYSICS)
    task_states: np.ndarray  # [T+1, ntask] float64
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])

    @property
    def episode_return(self) -> float:
        return float(np.sum(self.rewards, dtype=np.float64))

    @property
    def terminated(self) -> bool:
        return bool(self.length and self.discounts[-1] == 0.0)

    def validate(self) -> None:
        """Raise ValueError if the arrays' lengths disagree."""
        t = self.length
        for name in STEP_FIELDS:
            if getattr(self, name).shape[0] != t:
                raise ValueError(f"{name} has {getattr(self, name).shape[0]} steps, expected {t}")
        for name in STATE_FIELDS:
            if getattr(self, name).shape[0] != t + 1:
                raise ValueError(
                    f"{name} has {getattr(self, name).shape[0]} rows, expected {t + 1}"
                )
        for name, value in self.observations.items():
            if value.shape[0] != t + 1:
                raise ValueError(f"observation {name} has {value.shape[0]} rows, expected {t + 1}")
