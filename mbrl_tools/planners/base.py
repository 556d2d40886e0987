"""What planners share: the planner, proposal and value-function interfaces, action
bounds, per-call statistics, the safe fallback action, and the two rollouts that CEM and
MPPI both make (a proposal rollout, open-loop returns of action sequences).

A proposal maps a batch of (model-predicted) observations to sampled actions; a zero-
mean Gaussian ignores the observations. A value function maps observations to [S]
values (SMC's advantages r + γV(s') − V(s), CEM's and MPPI's terminal value).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Protocol, runtime_checkable

import numpy as np
import torch

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.interface import Model, TensorObservation

ValueFunction = Callable[[TensorObservation], torch.Tensor]
Seed = int | torch.Generator

# Resampling gathers rows with `tensor.index_select(0, index)`, never `tensor[index]`: on
# torch 2.13 CPU with 2 threads, `tensor[index]` of 2000 rows took ~8 ms, index_select 10 µs.


@runtime_checkable
class Proposal(Protocol):
    """An action distribution conditioned on observations, batched over particles."""

    def sample(self, observation: TensorObservation, generator: torch.Generator) -> torch.Tensor:
        """Actions [S, action_size] for observations [S, ...]."""

    def mean(self, observation: TensorObservation) -> torch.Tensor:
        """The distribution's mean [S, action_size] (the fallback action)."""


@runtime_checkable
class Planner(Protocol):
    """`act` plans one action from the current situation; `reset` starts an episode
    (MPPI forgets its warm start; SMC and CEM keep nothing between calls)."""

    def act(
        self, model: Any, env: Any, observation: Any, generator: Seed
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """(action [action_size] float64, info: plan_ms, nonfinite, fallback, ...)."""

    def reset(self) -> None:
        """Forget everything carried from earlier calls."""


def make_generator(
    seed_or_generator: int | torch.Generator, device: torch.device
) -> torch.Generator:
    """A torch.Generator on `device`: the one given, or a new one seeded with an int."""
    if isinstance(seed_or_generator, torch.Generator):
        return seed_or_generator
    generator = torch.Generator(device=device)
    generator.manual_seed(int(seed_or_generator))
    return generator


class ActionBounds:
    """The task's box action bounds as tensors, for clipping samples."""

    def __init__(self, spec: TaskSpec, device: torch.device, dtype: torch.dtype = torch.float32):
        self.low = torch.as_tensor(spec.action_minimum, device=device, dtype=dtype)
        self.high = torch.as_tensor(spec.action_maximum, device=device, dtype=dtype)

    def clip(self, actions: torch.Tensor) -> torch.Tensor:
        return torch.maximum(
            torch.minimum(actions, self.high.to(actions.dtype)), self.low.to(actions.dtype)
        )

    @property
    def center(self) -> torch.Tensor:
        return (self.low + self.high) / 2


def finite_rows(observation: TensorObservation, *values: torch.Tensor) -> torch.Tensor:
    """[S] bool: the particle's observation groups and values are all finite.

    One reduction instead of one check per group: a row sum is NaN/inf exactly when an
    entry is (or when finite entries overflow, which is no valid state either).
    """
    tensors = [t.reshape(t.shape[0], -1) for t in list(observation.values()) + list(values)]
    return torch.isfinite(torch.cat(tensors, dim=1).sum(dim=1))


def fallback_action(
    proposal: Proposal, observation: TensorObservation, bounds: ActionBounds
) -> torch.Tensor:
    """The proposal's mean at the first particle's observation, or the bounds' center."""
    try:
        mean = proposal.mean({k: v[:1] for k, v in observation.items()})[0]
    except Exception:  # a broken proposal must not break the actor
        mean = bounds.center
    if not torch.isfinite(mean).all():
        mean = bounds.center
    return bounds.clip(mean.to(bounds.low.dtype))


class Timer:
    """Accumulates milliseconds per named section of a planning call."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - start) * 1e3


def begin_call(
    model: Model, env: Any, observation: Any, samples: int, generator: int | torch.Generator
) -> tuple[Timer, torch.Generator, ActionBounds, Any, TensorObservation]:
    """What every planning call starts with: its timer, generator, action bounds, and the
    model's start state for `samples` particles with its observation (timed as model_ms)."""
    timer = Timer()
    rng = make_generator(generator, model.device)
    bounds = ActionBounds(model.spec, model.device)
    if hasattr(model, "seed_noise"):  # a stochastic learned model's noise, from this call's seed
        model.seed_noise(rng)
    with timer("model_ms"):
        state = model.start(env, observation, samples)
        start_obs = model.observe(state)
    return timer, rng, bounds, state, start_obs


def to_numpy_action(action: torch.Tensor) -> np.ndarray:
    return action.detach().to("cpu", torch.float64).numpy().copy()


def keep_mask(ok: torch.Tensor, ended: torch.Tensor, terminated: str) -> torch.Tensor:
    """[S] bool: the particles a planner may weight or keep. Always the finite ones (`ok`);
    with terminated="drop" only those whose episode has not ended, while any such is left
    (with "keep" an ended particle stays in the pool with reward 0 from its end)."""
    if terminated == "drop":
        alive = ok & ~ended
        if alive.any():
            return alive
    return ok


def proposal_rollout(
    model: Model,
    start: Any,
    proposal: Proposal,
    count: int,
    horizon: int,
    bounds: ActionBounds,
    rng: torch.Generator,
    timer: Timer,
    use_mean: bool = False,
) -> tuple[torch.Tensor, int]:
    """Actions [count, H, action] of `count` closed-loop proposal rollouts from the first
    start particle (samples, or the proposal's mean); non-finite entries -> the bounds'
    center, and the number of (sequence, step) pairs that had one."""
    state = model.reorder(start, torch.zeros(count, dtype=torch.long, device=model.device))
    obs = model.observe(state)
    plan = []
    for _ in range(horizon):
        with timer("proposal_ms"):
            action = bounds.clip(proposal.mean(obs) if use_mean else proposal.sample(obs, rng))
        plan.append(action)
        with timer("model_ms"):
            state, obs, _, _ = model.step(state, action)
    actions = torch.stack(plan, dim=1)
    bad = ~torch.isfinite(actions)
    actions = torch.where(bad, bounds.center.to(actions.dtype).expand_as(actions), actions)
    return actions, int(bad.any(dim=2).sum())


def open_loop_returns(
    model: Model,
    start: Any,
    candidates: torch.Tensor,
    discount: float,
    value: ValueFunction | None,
    timer: Timer,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns [S] of open-loop sequences [S, H, action] (NaN where anything was non-finite)
    and [S] bool: the particle's episode ended inside the plan.

    Σ_t γ^t r_t (+ γ^H V(s_H), 0 for an ended particle). Uses the model's optional
    `rollout(state, actions[S, H, ...])` (all H steps in one call, as the simulator has)
    and falls back to H calls of `step`.
    """
    horizon = candidates.shape[1]
    discounts = discount ** torch.arange(horizon, dtype=torch.float64, device=candidates.device)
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
    if value is not None:
        terminal = torch.where(terminated[:, -1], 0.0, value(obs).to(torch.float64))
        ok &= torch.isfinite(terminal)
        total = total + discount**horizon * terminal
    return torch.where(ok, total, torch.nan), terminated[:, -1].to(torch.bool)
