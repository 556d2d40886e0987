"""Sequential Monte Carlo planner (the paper's algorithm 2).

S particles start at s_0. At each of H steps every particle samples an action from the
proposal at its own (model-predicted) observation, the model steps all particles, and
whole trajectories are resampled with weights w ∝ exp(A/τ), where A is the reward or,
with a value function, the advantage r + γV(s') − V(s). The planner returns the first
action of a uniformly drawn surviving particle.

Particles whose observation, reward or value is NaN/inf get weight 0 and are counted
(`info["nonfinite"]`); if none is left the planner returns the proposal's mean. A particle
whose episode ended (a fall: the model says `terminated`) stays in the pool with reward 0
from then on (`terminated="keep"`, the default) or, with `terminated="drop"`, gets weight
0 while any particle that has not ended is left.

The particles are `particles.Particles`: on a learned model off the exact fp32 path
(bf16 or compiled: `LearnedModel.fused`) with a single-Gaussian proposal, each step's
gather, proposal sample and model step run as one prepared computation
(`planners/fused.py`), drawing the same random numbers in the same order as the unfused
path; fp32 without compile keeps the unfused path, bit for bit. One loop serves both.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbrl_tools.envs.base import Environment
from mbrl_tools.models.interface import Model
from mbrl_tools.planners.base import (
    Proposal,
    Timer,
    ValueFunction,
    fallback_action,
    keep_mask,
    to_numpy_action,
)
from mbrl_tools.planners.fused import fused_plan_step
from mbrl_tools.planners.params import SampledParams, param
from mbrl_tools.planners.particles import Particles
from mbrl_tools.planners.registry import PlannerEntry
from mbrl_tools.core.errors import MbrlError


@dataclass(frozen=True)
class SMCConfig(SampledParams):
    """SMC's parameters: S particles, H steps, the resampling temperature τ (γ: with a value function)."""

    temperature: float = param(0.1, "τ", "SMC temperature τ (resampling weights exp(A/τ))")

    def check(self) -> None:
        super().check()
        if not self.temperature > 0:
            raise MbrlError(f"SMC temperature must be positive, got {self.temperature}")
        if (
            not 1e-6 <= self.temperature <= 1e6
        ):  # weights exp(A/τ): beyond these, A/τ overflows float32
            raise MbrlError(f"SMC temperature must be in [1e-06, 1e+06], got {self.temperature}")


class SMCPlanner:
    """`act(model, env, observation, seed_or_generator) -> (action, info)`."""

    def __init__(
        self,
        proposal: Proposal,
        config: Any = SMCConfig(),
        value: ValueFunction | None = None,
        fuse: bool = True,
    ):
        self.proposal, self.config, self.value = proposal, SMCConfig.from_values(config), value
        self.fuse = fuse  # False: always the unfused path (tests and benchmarks compare the two)
        self._fused_cache: dict = {}

    def reset(self) -> None:
        """Nothing is carried between calls."""

    def _start_value(self, start_obs: Any) -> torch.Tensor | None:
        """V(s_0) once, for every particle: they all start in the same state, so the first
        advantage's −V(s_0) is one constant (which cancels in the softmax). One estimate per
        particle would add a different Monte-Carlo error (the critic value's action samples)
        to each, divided by τ."""
        if self.value is None:
            return None
        one = {k: v[:1] for k, v in start_obs.items()}
        return self.value(one).to(torch.float64).expand(self.config.samples)

    @torch.no_grad()
    def act(
        self,
        model: Model,
        env: Environment | None,
        observation: Any,
        generator: int | torch.Generator,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        start_time = time.perf_counter()
        cfg = self.config
        fused = fused_plan_step(model, self.proposal, self._fused_cache) if self.fuse else None
        particles = Particles(model, env, observation, self.proposal, cfg.samples, generator, fused)
        rng, bounds, start_obs = particles.rng, particles.bounds, particles.start_obs
        value = self._start_value(start_obs)
        first = torch.empty(0)
        nonfinite, ess = 0, []
        for t in range(cfg.horizon):
            actions, reward, terminated = particles.step()
            if t == 0:
                first = actions
            advantage = reward.to(torch.float64)
            if self.value is not None:
                next_value = torch.where(
                    terminated, 0.0, self.value(particles.observation()).to(torch.float64)
                )
                advantage = advantage + cfg.discount * next_value - value
            ok = particles.finite(advantage)
            nonfinite += int((~ok).sum())
            if not ok.any():
                action = fallback_action(self.proposal, start_obs, bounds)
                return to_numpy_action(action), self._info(
                    start_time, particles, nonfinite, ess, fallback=True
                )
            keep = keep_mask(ok, terminated, cfg.terminated)
            log_w = torch.where(keep, advantage / cfg.temperature, -torch.inf)
            weights = torch.softmax(log_w, dim=0)
            ess.append(1.0 / (weights**2).sum())  # a tensor: no sync per step
            index = torch.multinomial(weights, cfg.samples, replacement=True, generator=rng)
            particles.resample(index)
            first = first.index_select(0, index)  # not first[index]: see base.py
            if self.value is not None:
                value = next_value.index_select(0, index)
        pick = torch.randint(cfg.samples, (1,), generator=rng, device=model.device)
        action = first[pick[0]]
        if not torch.isfinite(action).all():  # cannot happen with a finite proposal; be safe
            action = fallback_action(self.proposal, start_obs, bounds)
        return to_numpy_action(action), self._info(
            start_time, particles, nonfinite, ess, fallback=False
        )

    @staticmethod
    def _info(
        start_time: float,
        particles: Particles,
        nonfinite: int,
        ess: list[torch.Tensor],
        fallback: bool,
    ) -> dict[str, Any]:
        timer: Timer = particles.timer
        ess_values = [float(e) for e in ess]
        return {
            "plan_ms": (time.perf_counter() - start_time) * 1e3,
            **timer.ms,
            "nonfinite": nonfinite,
            "fallback": fallback,
            "ess_mean": float(np.mean(ess_values)) if ess_values else float("nan"),
            **particles.info(),
        }


PLANNER = PlannerEntry(
    name="smc",
    title="SMC",
    config=SMCConfig,
    build=lambda proposal, config, value: SMCPlanner(proposal, config, value),
    rank=10,
    samples_first_action=True,
    temperature="temperature",
    task_temperature=True,
)
