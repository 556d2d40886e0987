"""Random shooting: S proposal rollouts through the model, act with the best one's first action.

The simplest sampling-based MPC (the baseline of PETS-style and TD-MPC2-style planning
code): S particles start at s_0 and each follows the proposal for H steps, sampling its
action at its own model-predicted observation (`particles.Particles`, one batched model
call per step, the fused learned-model step where there is one). Each rollout is
scored by its model return R = Σ_t γ^t r_t (+ γ^H V(s_H) with a value function, 0 for a
rollout whose episode ended), and the planner returns the first action of the rollout
with the highest R. Nothing is resampled or refit and nothing is carried between calls;
unlike CEM and MPPI the action is one of S first actions drawn i.i.d. from the proposal
at the real state (so the MPC actor can bound its density as it does SMC's).

Rollouts whose observation, reward or value is NaN/inf at any step are never picked and
are counted once each (`info["nonfinite"]`); if none is left the planner returns the
proposal's mean (`info["fallback"]`). With `terminated="drop"`, rollouts whose episode ended
inside the plan are never picked while any other finite one is left.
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
    ValueFunction,
    fallback_action,
    keep_mask,
    to_numpy_action,
)
from mbrl_tools.planners.fused import fused_plan_step
from mbrl_tools.planners.params import SampledParams
from mbrl_tools.planners.particles import Particles
from mbrl_tools.planners.registry import PlannerEntry


@dataclass(frozen=True)
class RandomShootingConfig(SampledParams):
    """Random shooting's parameters: S rollouts of H steps (γ, terminated: as every planner's)."""


class RandomShootingPlanner:
    """`act(model, env, observation, seed_or_generator) -> (action, info)`."""

    def __init__(
        self,
        proposal: Proposal,
        config: Any = RandomShootingConfig(),
        value: ValueFunction | None = None,
    ):
        self.proposal, self.config, self.value = (
            proposal,
            RandomShootingConfig.from_values(config),
            value,
        )
        self._fused_cache: dict = {}

    def reset(self) -> None:
        """Nothing is carried between calls."""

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
        particles = Particles(
            model,
            env,
            observation,
            self.proposal,
            cfg.samples,
            generator,
            fused_plan_step(model, self.proposal, self._fused_cache),
        )
        bounds = particles.bounds
        returns = torch.zeros(cfg.samples, dtype=torch.float64, device=model.device)
        ok = torch.ones(cfg.samples, dtype=torch.bool, device=model.device)
        ended = torch.zeros_like(ok)
        first = torch.empty(0)
        for t in range(cfg.horizon):
            actions, reward, terminated = particles.step()
            if t == 0:
                first = actions
            reward = reward.to(torch.float64)
            ok &= particles.finite(reward)
            ended |= terminated
            returns = returns + cfg.discount**t * torch.where(ok, reward, 0.0)
        if self.value is not None:
            terminal = torch.where(
                ended, 0.0, self.value(particles.observation()).to(torch.float64)
            )
            ok &= torch.isfinite(terminal)
            returns = returns + cfg.discount**cfg.horizon * torch.where(ok, terminal, 0.0)
        nonfinite = int((~ok).sum())
        if not ok.any():
            action = fallback_action(self.proposal, particles.start_obs, bounds)
            return to_numpy_action(action), self._info(
                start_time, particles, nonfinite, True, float("nan")
            )
        scores = torch.where(keep_mask(ok, ended, cfg.terminated), returns, -torch.inf)
        best = int(torch.argmax(scores))
        return to_numpy_action(first[best]), self._info(
            start_time, particles, nonfinite, False, float(scores[best])
        )

    @staticmethod
    def _info(
        start_time: float, particles: Particles, nonfinite: int, fallback: bool, best: float
    ) -> dict[str, Any]:
        return {
            "plan_ms": (time.perf_counter() - start_time) * 1e3,
            **particles.timer.ms,
            "nonfinite": nonfinite,
            "fallback": fallback,
            "best_return": best,
            **particles.info(),
        }


PLANNER = PlannerEntry(
    name="random-shooting",
    title="random shooting",
    config=RandomShootingConfig,
    rank=40,
    build=lambda proposal, config, value: RandomShootingPlanner(proposal, config, value),
    samples_first_action=True,
)
