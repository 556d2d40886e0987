"""Normalisation statistics computed once from training data and stored in checkpoints.

* inputs: mean/std of every proprioceptive dimension and every action dimension;
* outputs: mean/std of the per-second rate each group's MLP must predict
  ((s_{t+1} - s_t)/dt, and for joint angles (q_{t+1} - q_t)/dt - qdot_{t+1}), so that
  every MLP regresses a unit-scale target whatever its group's physical scale;
* loss scale: std of every observation dimension (proprio and task), used to weight the
  multi-step squared error so that no group dominates it by its units alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from mbrl_tools.data.episode import Episode
from mbrl_tools.models.structure import ObsLayout

MIN_STD = 1e-3
MIN_LOSS_STD = 1e-2


@dataclass
class Normalizer:
    input_mean: np.ndarray  # [P + nu]
    input_std: np.ndarray
    output_mean: np.ndarray  # [P]
    output_std: np.ndarray
    loss_std: np.ndarray  # [D]

    def to_json(self) -> dict[str, list[float]]:
        return {k: np.asarray(v, dtype=np.float64).tolist() for k, v in vars(self).items()}

    @classmethod
    def from_json(cls, data: dict[str, list[float]]) -> "Normalizer":
        return cls(**{k: np.asarray(v, dtype=np.float32) for k, v in data.items()})

    def tensors(self, device: torch.device | str | None = None) -> dict[str, torch.Tensor]:
        """Fresh copies (never views of these arrays): modules that register them as buffers,
        such as an ensemble's members, each own theirs."""
        return {
            k: torch.tensor(np.asarray(v), dtype=torch.float32, device=device)
            for k, v in vars(self).items()
        }


def fit_normalizer(
    episodes: Sequence[Episode],
    layout: ObsLayout,
    dt: float,
    joint_angles: str | None,
    joint_velocities: str | None,
) -> Normalizer:
    """Statistics over all transitions of `episodes` (the training split only)."""
    obs = np.concatenate([layout.flatten(e.observations).numpy() for e in episodes]).astype(
        np.float64
    )
    cur = np.concatenate([layout.flatten(e.observations).numpy()[:-1] for e in episodes]).astype(
        np.float64
    )
    nxt = np.concatenate([layout.flatten(e.observations).numpy()[1:] for e in episodes]).astype(
        np.float64
    )
    actions = np.concatenate([e.actions for e in episodes]).astype(np.float64)
    return normalizer_statistics(cur, nxt, actions, obs, layout, dt, joint_angles, joint_velocities)


def normalizer_statistics(
    cur: np.ndarray,
    nxt: np.ndarray,
    actions: np.ndarray,
    obs: np.ndarray,
    layout: ObsLayout,
    dt: float,
    joint_angles: str | None,
    joint_velocities: str | None,
) -> Normalizer:
    """Input, output-rate and loss statistics from flat transitions (cur -> nxt under actions)."""
    p = layout.proprio_size
    rate = (nxt[:, :p] - cur[:, :p]) / dt
    q, qd = layout.index(joint_angles), layout.index(joint_velocities)
    rate[:, q] -= nxt[:, qd]
    inputs = np.concatenate([cur[:, :p], actions], axis=1)
    return Normalizer(
        input_mean=inputs.mean(0).astype(np.float32),
        input_std=np.maximum(inputs.std(0), MIN_STD).astype(np.float32),
        output_mean=rate.mean(0).astype(np.float32),
        output_std=np.maximum(rate.std(0), MIN_STD).astype(np.float32),
        loss_std=np.maximum(obs.std(0), MIN_LOSS_STD).astype(np.float32),
    )
