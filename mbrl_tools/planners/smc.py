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

On a learned model off the exact fp32 path (bf16 or compiled: `LearnedModel.fused`) with
a single-Gaussian proposal, each step's gather, proposal sample and model step run as
one prepared computation (`planners/fused.py`) on flat observations, drawing the same
random numbers in the same order as the unfused loop; fp32 without compile keeps the
unfused loop, bit for bit.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from mbrl_tools.envs.base import Environment
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.planners.base import (begin_call, Proposal, Timer, ValueFunction, fallback_action, finite_rows,
                                      keep_mask, to_numpy_action)
from mbrl_tools.models.interface import Model
from mbrl_tools.planners.fused import FusedPlanStep, fused_plan_step


class SMCPlanner:
    """`act(model, env, observation, seed_or_generator) -> (action, info)`."""

    def __init__(self, proposal: Proposal, config: PlannerConfig = PlannerConfig("smc"),
                 value: ValueFunction | None = None, fuse: bool = True):
        self.proposal, self.config, self.value = proposal, config, value
        self.fuse = fuse  # False: always the unfused loop (tests and benchmarks compare the two)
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
    def act(self, model: Model, env: Environment | None, observation: Any,
            generator: int | torch.Generator) -> tuple[np.ndarray, dict[str, Any]]:
        start_time = time.perf_counter()
        fused = fused_plan_step(model, self.proposal, self._fused_cache) if self.fuse else None
        if fused is not None:
            return self._act_fused(fused, model, env, observation, generator, start_time)
        cfg = self.config
        timer, rng, bounds, state, start_obs = begin_call(model, env, observation, cfg.samples, generator)
        obs = start_obs
        value = self._start_value(start_obs)
        first = torch.empty(0)
        nonfinite, ess = 0, []
        for t in range(cfg.horizon):
            with timer("proposal_ms"):
                actions = bounds.clip(self.proposal.sample(obs, rng))
            if t == 0:
                first = actions
            with timer("model_ms"):
                state, obs, reward, terminated = model.step(state, actions)
            advantage = reward.to(torch.float64)
            if self.value is not None:
                next_value = torch.where(terminated, 0.0, self.value(obs).to(torch.float64))
                advantage = advantage + cfg.discount * next_value - value
            ok = finite_rows(obs, advantage)
            nonfinite += int((~ok).sum())
            if not ok.any():
                action = fallback_action(self.proposal, start_obs, bounds)
                return to_numpy_action(action), self._info(start_time, timer, nonfinite, ess, fallback=True)
            keep = keep_mask(ok, terminated, cfg.terminated)
            log_w = torch.where(keep, advantage / cfg.temperature, -torch.inf)
            weights = torch.softmax(log_w, dim=0)
            ess.append(float(1.0 / (weights ** 2).sum()))
            index = torch.multinomial(weights, cfg.samples, replacement=True, generator=rng)
            state = model.reorder(state, index)
            obs = model.observe(state)
            first = first.index_select(0, index)  # not first[index]: see base.py
            if self.value is not None:
                value = next_value.index_select(0, index)
        pick = torch.randint(cfg.samples, (1,), generator=rng, device=model.device)
        action = first[pick[0]]
        if not torch.isfinite(action).all():  # cannot happen with a finite proposal; be safe
            action = fallback_action(self.proposal, start_obs, bounds)
        return to_numpy_action(action), self._info(start_time, timer, nonfinite, ess, fallback=False)

    def _act_fused(self, fused: FusedPlanStep, model: Model, env: Environment | None, observation: Any,
                   generator: int | torch.Generator, start_time: float) -> tuple[np.ndarray, dict[str, Any]]:
        """`act` with the fused step: the same algorithm on flat observations [S, D]
        (a learned model: nothing terminates); model_ms includes the proposal."""
        cfg = self.config
        timer, rng, bounds, state, start_obs = begin_call(model, env, observation, cfg.samples, generator)
        obs = state.observation
        index = torch.arange(cfg.samples, device=model.device)
        value = self._start_value(start_obs)
        first = torch.empty(0)
        nonfinite, ess = 0, []
        for t in range(cfg.horizon):
            with timer("model_ms"):
                actions, obs, reward = fused(obs, index, fused.noise(cfg.samples, rng))
            if t == 0:
                first = actions
            advantage = reward.to(torch.float64)
            if self.value is not None:
                next_value = self.value(model.layout.unflatten(obs)).to(torch.float64)
                advantage = advantage + cfg.discount * next_value - value
            ok = torch.isfinite(obs.sum(dim=1, dtype=torch.float64) + advantage)  # = finite_rows
            bad = int((~ok).sum())
            nonfinite += bad
            if bad == cfg.samples:
                action = fallback_action(self.proposal, start_obs, bounds)
                info = self._info(start_time, timer, nonfinite, [float(e) for e in ess], fallback=True)
                return to_numpy_action(action), {**info, "fused": True}
            log_w = torch.where(ok, advantage / cfg.temperature, -torch.inf)
            weights = torch.softmax(log_w, dim=0)
            ess.append(1.0 / (weights ** 2).sum())
            index = torch.multinomial(weights, cfg.samples, replacement=True, generator=rng)
            first = first.index_select(0, index)
            if self.value is not None:
                value = next_value.index_select(0, index)
        pick = torch.randint(cfg.samples, (1,), generator=rng, device=model.device)
        action = first[pick[0]]
        if not torch.isfinite(action).all():
            action = fallback_action(self.proposal, start_obs, bounds)
        info = self._info(start_time, timer, nonfinite, [float(e) for e in ess], fallback=False)
        return to_numpy_action(action), {**info, "fused": True}

    @staticmethod
    def _info(start_time: float, timer: Timer, nonfinite: int, ess: list[float],
              fallback: bool) -> dict[str, Any]:
        return {"plan_ms": (time.perf_counter() - start_time) * 1e3, **timer.ms, "nonfinite": nonfinite,
                "fallback": fallback, "ess_mean": float(np.mean(ess)) if ess else float("nan")}
