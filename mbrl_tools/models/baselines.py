"""Unstructured baselines for `mbrl model-eval`: no change, and one plain MLP.

`PlainMLPDynamics` is the ablation of the structure: a single MLP sees the whole
observation (proprio and task groups) and the action and predicts the change of the
whole observation, s_{t+1} = s_t + f(s_t, a_t) (normalised in and out, like the
structured model), with no per-group networks, no joint-angle equation and no closed-
form task observations. `NoChange` predicts s_{t+1} = s_t.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn

from mbrl_tools.data.episode import Episode
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.networks import mlp
from mbrl_tools.models.normalizer import MIN_LOSS_STD, MIN_STD
from mbrl_tools.models.structure import ObsLayout


class NoChange(nn.Module):
    def __init__(self, spec: TaskSpec):
        super().__init__()
        self.spec, self.layout = spec, ObsLayout.from_spec(spec)

    def step(self, obs: torch.Tensor, action: torch.Tensor, **_: object) -> torch.Tensor:
        return obs

    forward = step


class PlainMLPDynamics(nn.Module):
    """One MLP for the whole next observation (residual, normalised)."""

    def __init__(
        self, spec: TaskSpec, episodes: Sequence[Episode], hidden: Sequence[int] = (256, 256)
    ):
        super().__init__()
        self.spec, self.layout = spec, ObsLayout.from_spec(spec)
        obs = [self.layout.flatten(e.observations).numpy().astype(np.float64) for e in episodes]
        cur = np.concatenate([o[:-1] for o in obs])
        delta = np.concatenate([o[1:] - o[:-1] for o in obs])
        inputs = np.concatenate([cur, np.concatenate([e.actions for e in episodes])], axis=1)
        stats = {
            "input_mean": inputs.mean(0),
            "input_std": np.maximum(inputs.std(0), MIN_STD),
            "delta_mean": delta.mean(0),
            "delta_std": np.maximum(delta.std(0), MIN_STD * spec.control_dt),
            "loss_std": np.maximum(np.concatenate(obs).std(0), MIN_LOSS_STD),
        }
        for name, value in stats.items():
            self.register_buffer(name, torch.as_tensor(value, dtype=torch.float32))
        self.net = mlp(inputs.shape[1], self.layout.size, tuple(hidden))

    def step(self, obs: torch.Tensor, action: torch.Tensor, **_: object) -> torch.Tensor:
        x = (torch.cat([obs, action], dim=1) - self.input_mean) / self.input_std
        return obs + self.net(x) * self.delta_std + self.delta_mean

    forward = step
