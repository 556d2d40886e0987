"""Cross-entropy method planner (the paper's algorithm 3).

The plan μ [H, action] starts as the actions of one proposal rollout through the model
(σ = σ_init). Each of I iterations samples S open-loop sequences from N(μ, σ), clipped
to the action bounds, scores them by their model return Σ γ^t r_t (+ γ^H V(s_H) with a
value function), and moves μ and σ towards the mean and per-dimension std of the top
E fraction: μ ← (1−α_mean)μ + α_mean μ_elite, σ ← (1−α_std)σ + α_std σ_elite. The
planner returns μ's first action.

Sequences whose return or observations are NaN/inf are never elites and are counted
(`info["nonfinite"]`); an iteration without a finite sequence leaves μ, σ unchanged.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from mbrl_tools.envs.base import Environment
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.planners.base import (ActionBounds, Proposal, Timer, ValueFunction, fallback_action,
                                      finite_rows, make_generator, to_numpy_action)
from mbrl_tools.models.interface import Model

ALPHA_MEAN = 0.9  # smoothing of the sequence mean
ALPHA_STD = 0.5  # smoothing of the sequence std


class CEMPlanner:
    """`act(model, env, observation, seed_or_generator) -> (action, info)`."""

    def __init__(self, proposal: Proposal, config: PlannerConfig = PlannerConfig("cem"),
                 value: ValueFunction | None = None):
        self.proposal, self.config, self.value = proposal, config, value

    @torch.no_grad()
    def act(self, model: Model, env: Environment | None, observation: Any,
            generator: int | torch.Generator) -> tuple[np.ndarray, dict[str, Any]]:
        start_time = time.perf_counter()
        cfg, timer = self.config, Timer()
        rng = make_generator(generator, model.device)
        bounds = ActionBounds(model.spec, model.device)
        with timer("model_ms"):
            start = model.start(env, observation, cfg.samples)
        start_obs = model.observe(start)
        mean, nonfinite = self._proposal_plan(model, start, bounds, rng, timer)
        std = torch.full_like(mean, cfg.sigma)
        best = float("nan")
        for _ in range(cfg.iterations):
            noise = torch.randn((cfg.samples,) + tuple(mean.shape), generator=rng, device=mean.device)
            candidates = bounds.clip(mean + std * noise)  # [S, H, action]
            returns = self._evaluate(model, start, candidates, timer)
            ok = torch.isfinite(returns)
            nonfinite += int((~ok).sum())
            if not ok.any():
                continue
            k = min(cfg.num_elites, int(ok.sum()))
            top = torch.topk(torch.where(ok, returns, -torch.inf), k).indices
            elites = candidates.index_select(0, top)
            mean = (1 - ALPHA_MEAN) * mean + ALPHA_MEAN * elites.mean(dim=0)
            std = (1 - ALPHA_STD) * std + ALPHA_STD * elites.std(dim=0, unbiased=False)
            best = float(returns[top[0]])
        action = bounds.clip(mean[0])
        fallback = not bool(torch.isfinite(action).all())
        if fallback:
            action = fallback_action(self.proposal, start_obs, bounds)
        return to_numpy_action(action), {
            "plan_ms": (time.perf_counter() - start_time) * 1e3, **timer.ms, "nonfinite": nonfinite,
            "fallback": fallback, "best_return": best}

    def _proposal_plan(self, model: Model, start: Any, bounds: ActionBounds, rng: torch.Generator,
                       timer: Timer) -> tuple[torch.Tensor, int]:
        """The actions [H, action] of one proposal rollout; non-finite entries -> the bounds' center."""
        state = model.reorder(start, torch.zeros(1, dtype=torch.long, device=model.device))
        obs = model.observe(state)
        plan = []
        for _ in range(self.config.horizon):
            with timer("proposal_ms"):
                action = bounds.clip(self.proposal.sample(obs, rng))
            plan.append(action[0])
            with timer("model_ms"):
                state, obs, _, _ = model.step(state, action)
        mean = torch.stack(plan)
        bad = ~torch.isfinite(mean)
        mean = torch.where(bad, bounds.center.to(mean.dtype).expand_as(mean), mean)
        return mean, int(bad.any(dim=1).sum())

    def _evaluate(self, model: Model, start: Any, candidates: torch.Tensor, timer: Timer) -> torch.Tensor:
        """Returns [S] of open-loop sequences; NaN where anything was non-finite.

        Uses the model's optional `rollout(state, actions[S, H, ...])` (all H steps in one
        call, as the simulator has) and falls back to H calls of `step`.
        """
        cfg, horizon = self.config, candidates.shape[1]
        discounts = cfg.discount ** torch.arange(horizon, dtype=torch.float64, device=candidates.device)
        with timer("model_ms"):
            if hasattr(model, "rollout"):
                _, obs, rewards, terminated = model.rollout(start, candidates)
                ok = finite_rows(obs)
            else:
                state, columns = start, []
                ok = torch.ones(candidates.shape[0], dtype=torch.bool, device=candidates.device)
                for t in range(horizon):
                    state, obs, reward, terminated = model.step(state, candidates[:, t])
                    ok &= finite_rows(obs)
                    columns.append(reward)
                rewards = torch.stack(columns, dim=1)
                terminated = terminated[:, None]
        rewards = rewards.to(torch.float64)
        ok &= torch.isfinite(rewards).all(dim=1)
        total = (rewards * discounts).sum(dim=1)
        if self.value is not None:
            terminal = torch.where(terminated[:, -1], 0.0, self.value(obs).to(torch.float64))
            ok &= torch.isfinite(terminal)
            total = total + cfg.discount ** horizon * terminal
        return torch.where(ok, total, torch.nan)
