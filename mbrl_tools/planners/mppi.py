"""Model predictive path integral planner (MPPI; Williams et al., information-theoretic MPC).

MPPI keeps a nominal action sequence μ [H, action] across the calls of one episode: each
call starts from the previous call's μ shifted by one step (the new last step is the
bounds' center), and the first call after `reset` from the actions of the proposal's
mean rollout through the model (for a zero-mean Gaussian: zeros, standard MPPI).
Each of I iterations draws S open-loop sequences: round(F·S) of them are closed-loop
proposal rollouts through the model (the proposal's say at every call; F =
`mppi_proposal`), the rest μ + ε, ε ~ N(0, σ²) (σ = `mppi_noise`), all clipped to the
action bounds. Each sequence k is scored by its model return R_k = Σ γ^t r_t
(+ γ^H V(s_H) with a value function) and μ becomes the weighted average
μ ← Σ_k w_k A_k, w = softmax(R/λ) (λ = `mppi_temperature`: λ → 0 takes the best
sequence, λ → ∞ the plain mean). The planner returns μ's first action.

Sequences whose return or observations are NaN/inf get weight 0 and are counted
(`info["nonfinite"]`); an iteration without a finite sequence leaves μ unchanged, and a
call in which no iteration had one returns the proposal's mean (`info["fallback"]`).
With `terminated="drop"` sequences whose episode ended inside the plan get weight 0
while any other finite sequence is left.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.base import Environment
from mbrl_tools.models.interface import Model
from mbrl_tools.planners.base import (
    ActionBounds,
    begin_call,
    Proposal,
    Timer,
    ValueFunction,
    fallback_action,
    keep_mask,
    open_loop_returns,
    proposal_rollout,
    to_numpy_action,
)
from mbrl_tools.planners.params import SampledParams, param
from mbrl_tools.planners.registry import PlannerEntry


@dataclass(frozen=True)
class MPPIConfig(SampledParams):
    """MPPI's parameters: S sequences of H steps, λ, the perturbation std, I, the proposal's share.

    The defaults: the best of λ ∈ {0.1, 0.3, 1} x σ ∈ {0.5, 1} on ant-walk-forward, ground
    truth, Gaussian proposal std 1, S 250, H 10 (2 episodes of 50 steps: 47 vs 26 for λ 1, σ 0.5).
    """

    mppi_temperature: float = param(
        0.1, "λ", "MPPI temperature λ (weights softmax(R/λ) over sequence returns R)"
    )
    mppi_noise: float = param(
        1.0, "σ", "MPPI std of the Gaussian perturbations of the nominal sequence"
    )
    mppi_iterations: int = param(1, "I", "MPPI updates of the nominal sequence per action")
    mppi_proposal: float = param(
        0.1,
        "proposal share",
        "Share of MPPI's sequences sampled from the proposal through the model, in [0, 1]",
    )

    def check(self) -> None:
        super().check()
        if not self.mppi_temperature > 0:
            raise MbrlError(f"MPPI temperature must be positive, got {self.mppi_temperature}")
        if (
            not 1e-6 <= self.mppi_temperature <= 1e6
        ):  # weights exp(R/λ): beyond these, R/λ overflows float32
            raise MbrlError(
                f"MPPI temperature must be in [1e-06, 1e+06], got {self.mppi_temperature}"
            )
        if not self.mppi_noise > 0:
            raise MbrlError(f"MPPI noise must be positive, got {self.mppi_noise}")
        if not 0 <= self.mppi_proposal <= 1:
            raise MbrlError(f"MPPI proposal fraction must be in [0, 1], got {self.mppi_proposal}")

    @property
    def num_proposal_sequences(self) -> int:
        """How many of MPPI's S sequences come from the proposal."""
        return int(round(self.mppi_proposal * self.samples))


def mppi_weights(returns: torch.Tensor, temperature: float, keep: torch.Tensor) -> torch.Tensor:
    """[S] weights softmax(R/λ) over the kept sequences (0 elsewhere), in float64."""
    logits = torch.where(keep, returns.to(torch.float64) / temperature, -torch.inf)
    return torch.softmax(logits, dim=0)


class MPPIPlanner:
    """`act(model, env, observation, seed_or_generator) -> (action, info)`; `reset()` per episode."""

    def __init__(
        self, proposal: Proposal, config: Any = MPPIConfig(), value: ValueFunction | None = None
    ):
        self.proposal, self.config, self.value = proposal, MPPIConfig.from_values(config), value
        self.plan: torch.Tensor | None = None  # the nominal sequence μ after the last call

    def reset(self) -> None:
        """Forget the warm start: the next call starts from the proposal's mean rollout."""
        self.plan = None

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
        mean, nonfinite = self._warm_start(model, start, bounds, rng, timer)
        n_proposal = cfg.num_proposal_sequences
        best, ess, updated = float("nan"), [], False
        for _ in range(cfg.mppi_iterations):
            noise = torch.randn(
                (cfg.samples - n_proposal,) + tuple(mean.shape), generator=rng, device=mean.device
            )
            candidates = bounds.clip(mean + cfg.mppi_noise * noise)  # [S - n, H, action]
            if n_proposal:
                sampled, bad = proposal_rollout(
                    model, start, self.proposal, n_proposal, cfg.horizon, bounds, rng, timer
                )
                candidates, nonfinite = (
                    torch.cat([candidates, sampled.to(candidates.dtype)]),
                    nonfinite + bad,
                )
            returns, ended = open_loop_returns(
                model, start, candidates, cfg.discount, self.value, timer
            )
            ok = torch.isfinite(returns)
            nonfinite += int((~ok).sum())
            if not ok.any():
                continue
            weights = mppi_weights(
                returns, cfg.mppi_temperature, keep_mask(ok, ended, cfg.terminated)
            )
            mean = (weights[:, None, None] * candidates.to(torch.float64)).sum(dim=0).to(mean.dtype)
            ess.append(float(1.0 / (weights**2).sum()))
            best, updated = float(torch.where(ok, returns, -torch.inf).max()), True
        self.plan = mean
        action = bounds.clip(mean[0])
        fallback = not updated or not bool(torch.isfinite(action).all())
        if fallback:
            action = fallback_action(self.proposal, start_obs, bounds)
        return to_numpy_action(action), {
            "plan_ms": (time.perf_counter() - start_time) * 1e3,
            **timer.ms,
            "nonfinite": nonfinite,
            "fallback": fallback,
            "best_return": best,
            "ess_mean": float(np.mean(ess)) if ess else float("nan"),
        }

    def _warm_start(
        self, model: Model, start: Any, bounds: ActionBounds, rng: torch.Generator, timer: Timer
    ) -> tuple[torch.Tensor, int]:
        """μ [H, action]: the last plan shifted by one step, else the proposal's mean rollout."""
        horizon = self.config.horizon
        previous = self.plan
        if previous is None or previous.shape[0] != horizon or previous.device != bounds.low.device:
            plan, bad = proposal_rollout(
                model, start, self.proposal, 1, horizon, bounds, rng, timer, use_mean=True
            )
            return plan[0], bad
        tail = bounds.center.to(previous.dtype)[None]
        return torch.cat([previous[1:], tail]), 0


PLANNER = PlannerEntry(
    name="mppi",
    title="MPPI",
    config=MPPIConfig,
    build=lambda proposal, config, value: MPPIPlanner(proposal, config, value),
    rank=30,
    temperature="mppi_temperature",
)
