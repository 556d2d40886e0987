"""PETS-style ensemble of stochastic structured models (appendix F.1 ablation).

K members with Gaussian outputs, each trained with the one-step NLL on its own random
half of every batch (`member_masks`). At planning time the particles are split evenly
across members and each particle keeps its member for the whole rollout (TS-infinity):
by default particle slot i belongs to member i * K // B (contiguous blocks, so a
resampling planner that copies trajectories into slots keeps the split even); pass
`members` [B] to choose the assignment explicitly. GTTP: all members share one
kinematics model (`self.kinematics`).
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.normalizer import Normalizer


class Ensemble(nn.Module):
    def __init__(
        self,
        spec: TaskSpec,
        normalizer: Normalizer,
        size: int,
        hidden: Sequence[int] = (256, 256),
        stochastic: bool = True,
        integration_scheme: str = "midpoint",
        kinematics_hidden: Sequence[int] | None = None,
        activation: str = "elu",
    ):
        super().__init__()
        if size < 1:
            raise ValueError("ensemble size must be >= 1")
        self.members = nn.ModuleList(
            StructuredDynamics(
                spec,
                normalizer,
                hidden,
                stochastic,
                integration_scheme,
                kinematics_hidden,
                activation,
            )
            for _ in range(size)
        )
        self.spec, self.layout = spec, self.members[0].layout
        # GTTP: one kinematics model shared by all members (it is deterministic and exact-able).
        self.kinematics = self.members[0].kinematics
        for m in list(self.members)[1:]:
            if self.kinematics is not None:
                m.set_kinematics(self.kinematics)
        self.stochastic = stochastic

    @property
    def size(self) -> int:
        return len(self.members)

    def architecture(self) -> dict:
        return {**self.members[0].architecture(), "class": "Ensemble", "ensemble": self.size}

    def step(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        sample: bool = True,
        members: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """One step of every particle on its own member (TS-infinity)."""
        k, b = self.size, obs.shape[0]
        if members is None:
            bounds = [(i * b) // k for i in range(k + 1)]
            outs = [
                m.step(obs[lo:hi], action[lo:hi], sample=sample, generator=generator)
                for m, lo, hi in zip(self.members, bounds[:-1], bounds[1:])
                if hi > lo
            ]
            return torch.cat(outs, dim=0)
        out = torch.empty_like(obs)
        for i, m in enumerate(self.members):
            idx = torch.nonzero(members == i).squeeze(1)
            if idx.numel():
                out[idx] = m.step(obs[idx], action[idx], sample=sample, generator=generator)
        return out

    forward = step


def member_masks(
    size: int,
    batch: int,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """[K, B] 0/1 masks: each member's own random half of the batch."""
    scores = torch.rand(size, batch, generator=generator).to(device)
    order = scores.argsort(dim=1)
    masks = torch.zeros(size, batch, device=device)
    masks.scatter_(1, order[:, : max(1, batch // 2)], 1.0)
    return masks


def single_model_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The `StructuredDynamics` state of a one-model checkpoint: a stochastic model is an
    Ensemble of one (keys `members.0.*`), a deterministic one a StructuredDynamics (as is)."""
    prefix = "members.0."
    if all(key.startswith(prefix) for key in state):
        return {key[len(prefix) :]: value for key, value in state.items()}
    if any(key.startswith("members.") for key in state):
        raise ValueError("an ensemble of more than one member is not a single model")
    return dict(state)


def ensemble_state(member_states: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The `Ensemble` state_dict whose member k is the single model `member_states[k]`
    (`StructuredDynamics` states: `single_model_state`).

    Each member keeps its own weights and normaliser buffers, so members trained as separate
    runs (each its own seed, validation split and normaliser fit) form one TS-infinity
    ensemble. Models with a kinematics model (GTTP) are not joined here: an ensemble shares
    one kinematics model, and separately trained members each have their own.
    """
    if any(key.startswith("kinematics.") for state in member_states for key in state):
        raise ValueError("members with a kinematics model (GTTP) cannot be joined")
    return {
        f"members.{k}.{key}": value
        for k, state in enumerate(member_states)
        for key, value in state.items()
    }
