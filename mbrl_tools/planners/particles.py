"""Particles stepped by the proposal: the loop SMC and random shooting share.

`Particles` starts S copies of the current state in the model and steps each with an
action sampled from the proposal at its own (model-predicted) observation, one batched
model call per step; a planner may reorder them (`resample`: SMC) or not (random
shooting). It runs one of two paths and the planners never see which:

  - the unfused path: `proposal.sample` then `model.step`, on the model's own state
    (any model, any proposal; fp32 learned models and the simulator, bit for bit);
  - the fused path (`planners/fused.py`: a learned model off the exact fp32 path, bf16
    or compiled, and a single-Gaussian proposal): gather, proposal sample and model step
    as one prepared computation on flat observations, drawing the same random numbers in
    the same order (model_ms then includes the proposal; nothing terminates).

A reorder is applied lazily, at the next step (the fused computation gathers first),
so a reorder after the last step costs nothing.
"""

from __future__ import annotations

from typing import Any

import torch

from mbrl_tools.models.interface import Model, TensorObservation
from mbrl_tools.planners.base import Proposal, Seed, begin_call, finite_rows
from mbrl_tools.planners.fused import FusedPlanStep


class Particles:
    """S particles from the current state; see the module docstring."""

    def __init__(
        self,
        model: Model,
        env: Any,
        observation: Any,
        proposal: Proposal,
        samples: int,
        generator: Seed,
        fused: FusedPlanStep | None = None,
    ):
        self.model, self.proposal, self.samples, self.fused = model, proposal, samples, fused
        self.timer, self.rng, self.bounds, self.state, self.start_obs = begin_call(
            model, env, observation, samples, generator
        )
        self._obs: Any = (
            self.state.observation if fused is not None else self.start_obs
        )  # flat when fused
        self._index: torch.Tensor | None = None  # a reorder not applied yet
        self._no_end = torch.zeros(samples, dtype=torch.bool, device=model.device)

    def step(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(actions [S, action], reward [S], terminated [S]) of one proposal step of every particle."""
        if self.fused is not None:
            index = (
                self._index
                if self._index is not None
                else torch.arange(self.samples, device=self.model.device)
            )
            self._index = None
            with self.timer("model_ms"):
                actions, self._obs, reward = self.fused(
                    self._obs, index, self.fused.noise(self.samples, self.rng)
                )
            return actions, reward, self._no_end
        if self._index is not None:
            self.state = self.model.reorder(self.state, self._index)
            self._obs, self._index = self.model.observe(self.state), None
        with self.timer("proposal_ms"):
            actions = self.bounds.clip(self.proposal.sample(self._obs, self.rng))
        with self.timer("model_ms"):
            self.state, self._obs, reward, terminated = self.model.step(self.state, actions)
        return actions, reward, terminated

    def observation(self) -> TensorObservation:
        """The particles' observations after the last step (a value function's input)."""
        return self.model.layout.unflatten(self._obs) if self.fused is not None else self._obs

    def finite(self, value: torch.Tensor) -> torch.Tensor:
        """[S] bool: the particle's last observation and `value` [S] are all finite (one
        reduction per row: `base.finite_rows`)."""
        if self.fused is not None:
            return torch.isfinite(self._obs.sum(dim=1, dtype=torch.float64) + value)
        return finite_rows(self._obs, value)

    def resample(self, index: torch.Tensor) -> None:
        """Particle i continues from particle index[i] (applied at the next step)."""
        self._index = index

    def info(self) -> dict[str, Any]:
        """The path taken, for a planner's info: {"fused": True} on the fused path."""
        return {"fused": True} if self.fused is not None else {}
