"""Cross-entropy method planner (the paper's algorithm 3).

The plan μ [H, action] starts as the actions of one proposal rollout through the model
(σ = σ_init). Each of I iterations samples S open-loop sequences from N(μ, σ), clipped
to the action bounds, scores them by their model return Σ γ^t r_t (+ γ^H V(s_H) with a
value function), and moves μ and σ towards the mean and per-dimension std of the top
E fraction: μ ← (1−α_mean)μ + α_mean μ_elite, σ ← (1−α_std)σ + α_std σ_elite. The
planner returns μ's first action.

Sequences whose return or observations are NaN/inf are never elites and are counted
(`info["nonfinite"]`); an iteration without a finite sequence leaves μ, σ unchanged.
With `terminated="drop"`, sequences whose episode ended inside the plan (a fall) are
never elites while any other finite sequence is left.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.base import Environment
from mbrl_tools.planners.base import (
    begin_call,
    Proposal,
    ValueFunction,
    fallback_action,
    keep_mask,
    open_loop_returns,
    proposal_rollout,
    to_numpy_action,
)
from mbrl_tools.models.interface import Model
from mbrl_tools.planners.params import SampledParams, param
from mbrl_tools.planners.registry import PlannerEntry

ALPHA_MEAN = 0.9  # smoothing of the sequence mean
ALPHA_STD = 0.5  # smoothing of the sequence std


@dataclass(frozen=True)
class CEMConfig(SampledParams):
    """CEM's parameters: S sequences of H steps, I iterations, the elite fraction E, σ_init."""

    iterations: int = param(2, "I", "CEM iterations I")
    elite: float = param(0.15, "E", "CEM elite fraction E")
    sigma: float = param(0.5, "σ", "CEM initial std σ_init")

    def check(self) -> None:
        super().check()
        if not 0 < self.elite <= 1:
            raise MbrlError(f"CEM elite fraction must be in (0, 1], got {self.elite}")
        if self.sigma < 0:
            raise MbrlError(f"CEM sigma must be non-negative, got {self.sigma}")

    @property
    def num_elites(self) -> int:
        return max(1, int(round(self.elite * self.samples)))


class CEMPlanner:
    """`act(model, env, observation, seed_or_generator) -> (action, info)`."""

    def __init__(
        self, proposal: Proposal, config: Any = CEMConfig(), value: ValueFunction | None = None
    ):
        self.proposal, self.config, self.value = proposal, CEMConfig.from_values(config), value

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
        timer, rng, bounds, start, start_obs = begin_call(
            model, env, observation, cfg.samples, generator
        )
        plan, nonfinite = proposal_rollout(
            model, start, self.proposal, 1, cfg.horizon, bounds, rng, timer
        )
        mean = plan[0]  # [H, action]: the actions of one proposal rollout
        std = torch.full_like(mean, cfg.sigma)
        best = float("nan")
        for _ in range(cfg.iterations):
            noise = torch.randn(
                (cfg.samples,) + tuple(mean.shape), generator=rng, device=mean.device
            )
            candidates = bounds.clip(mean + std * noise)  # [S, H, action]
            returns, ended = open_loop_returns(
                model, start, candidates, cfg.discount, self.value, timer
            )
            ok = torch.isfinite(returns)
            nonfinite += int((~ok).sum())
            if not ok.any():
                continue
            pool = keep_mask(ok, ended, cfg.terminated)
            k = min(cfg.num_elites, int(pool.sum()))
            top = torch.topk(torch.where(pool, returns, -torch.inf), k).indices
            elites = candidates.index_select(0, top)
            mean = (1 - ALPHA_MEAN) * mean + ALPHA_MEAN * elites.mean(dim=0)
            std = (1 - ALPHA_STD) * std + ALPHA_STD * elites.std(dim=0, unbiased=False)
            best = float(returns[top[0]])
        action = bounds.clip(mean[0])
        fallback = not bool(torch.isfinite(action).all())
        if fallback:
            action = fallback_action(self.proposal, start_obs, bounds)
        return to_numpy_action(action), {
            "plan_ms": (time.perf_counter() - start_time) * 1e3,
            **timer.ms,
            "nonfinite": nonfinite,
            "fallback": fallback,
            "best_return": best,
        }


PLANNER = PlannerEntry(
    name="cem",
    title="CEM",
    config=CEMConfig,
    build=lambda proposal, config, value: CEMPlanner(proposal, config, value),
    rank=20,
)
