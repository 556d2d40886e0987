"""What planners share: the proposal and value-function interfaces, action bounds,
per-call statistics and the safe fallback action.

A proposal maps a batch of (model-predicted) observations to sampled actions; a zero-
mean Gaussian ignores the observations. A value function maps observations to [S]
values (SMC's advantages r + γV(s') − V(s), CEM's terminal value).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Callable, Iterator, Protocol, runtime_checkable

import numpy as np
import torch

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.interface import TensorObservation

ValueFunction = Callable[[TensorObservation], torch.Tensor]

# Resampling gathers rows with `tensor.index_select(0, index)`, never `tensor[index]`: on
# torch 2.13 CPU with 2 threads, `tensor[index]` of 2000 rows took ~8 ms, index_select 10 µs.


@runtime_checkable
class Proposal(Protocol):
    """An action distribution conditioned on observations, batched over particles."""

    def sample(self, observation: TensorObservation, generator: torch.Generator) -> torch.Tensor:
        """Actions [S, action_size] for observations [S, ...]."""

    def mean(self, observation: TensorObservation) -> torch.Tensor:
        """The distribution's mean [S, action_size] (the fallback action)."""


def make_generator(seed_or_generator: int | torch.Generator, device: torch.device) -> torch.Generator:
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
        return torch.maximum(torch.minimum(actions, self.high.to(actions.dtype)), self.low.to(actions.dtype))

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


def fallback_action(proposal: Proposal, observation: TensorObservation, bounds: ActionBounds) -> torch.Tensor:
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


def to_numpy_action(action: torch.Tensor) -> np.ndarray:
    return action.detach().to("cpu", torch.float64).numpy().copy()
