"""Noise behaviour policies (`gaussian:STD`, `uniform`) and the behaviour-policy interface.

Specs name them (see mbrl_tools/agents/policy_specs.py, which turns every spec into a policy).

A behaviour policy returns the executed action and its log-probability under the
behaviour distribution (Retrace needs it). For the clipped Gaussian this is the Gaussian
log-density evaluated at the executed (clipped) action.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from mbrl_tools.envs.base import Environment, Observation
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError


class BehaviourPolicy(Protocol):
    def reset(self, env: Environment) -> None: ...

    def act(
        self, env: Environment, observation: Observation, rng: np.random.Generator
    ) -> tuple[np.ndarray, float]: ...


class GaussianNoisePolicy:
    """a ~ N(0, std² I), clipped to the action bounds."""

    def __init__(self, spec: TaskSpec, std: float):
        if not std > 0:
            raise MbrlError(f"gaussian policy needs a positive std, got {std}")
        self.std = float(std)
        self.low = np.asarray(spec.action_minimum)
        self.high = np.asarray(spec.action_maximum)

    def reset(self, env: Environment) -> None:
        pass

    def act(
        self, env: Environment, observation: Observation, rng: np.random.Generator
    ) -> tuple[np.ndarray, float]:
        action = np.clip(rng.normal(0.0, self.std, size=self.low.shape), self.low, self.high)
        log_prob = -0.5 * np.sum((action / self.std) ** 2) - action.size * (
            math.log(self.std) + 0.5 * math.log(2 * math.pi)
        )
        return action, float(log_prob)


class UniformPolicy:
    """a ~ U(low, high) per action dimension."""

    def __init__(self, spec: TaskSpec):
        self.low = np.asarray(spec.action_minimum)
        self.high = np.asarray(spec.action_maximum)
        self._log_prob = -float(np.sum(np.log(self.high - self.low)))

    def reset(self, env: Environment) -> None:
        pass

    def act(
        self, env: Environment, observation: Observation, rng: np.random.Generator
    ) -> tuple[np.ndarray, float]:
        return rng.uniform(self.low, self.high), self._log_prob
