"""Behaviour policies that `mbrl collect` can run, named by a spec string.

Specs: `gaussian:STD` (zero-mean Gaussian, clipped to the action bounds), `uniform`.
Other modules add specs (`checkpoint:PATH`, `planner:...`) with `register_policy`.

A behaviour policy returns the executed action and its log-probability under the
behaviour distribution (Retrace needs it). For the clipped Gaussian this is the Gaussian
log-density evaluated at the executed (clipped) action.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Protocol

import numpy as np

from mbrl_tools.envs.base import Environment, Observation
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError


class BehaviourPolicy(Protocol):
    def reset(self, env: Environment) -> None: ...

    def act(self, env: Environment, observation: Observation,
            rng: np.random.Generator) -> tuple[np.ndarray, float]: ...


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

    def act(self, env: Environment, observation: Observation,
            rng: np.random.Generator) -> tuple[np.ndarray, float]:
        action = np.clip(rng.normal(0.0, self.std, size=self.low.shape), self.low, self.high)
        log_prob = -0.5 * np.sum((action / self.std) ** 2) - action.size * (
            math.log(self.std) + 0.5 * math.log(2 * math.pi))
        return action, float(log_prob)


class UniformPolicy:
    """a ~ U(low, high) per action dimension."""

    def __init__(self, spec: TaskSpec):
        self.low = np.asarray(spec.action_minimum)
        self.high = np.asarray(spec.action_maximum)
        self._log_prob = -float(np.sum(np.log(self.high - self.low)))

    def reset(self, env: Environment) -> None:
        pass

    def act(self, env: Environment, observation: Observation,
            rng: np.random.Generator) -> tuple[np.ndarray, float]:
        return rng.uniform(self.low, self.high), self._log_prob


PolicyFactory = Callable[[TaskSpec, str, Any], BehaviourPolicy]
_FACTORIES: dict[str, PolicyFactory] = {}


def register_policy(kind: str, factory: PolicyFactory) -> None:
    """Make `KIND:ARGS` specs buildable; factory(spec, args, task) -> policy."""
    _FACTORIES[kind] = factory


def _gaussian(spec: TaskSpec, args: str, task: Any) -> BehaviourPolicy:
    try:
        std = float(args)
    except ValueError:
        raise MbrlError(f"gaussian policy spec needs a number, as in gaussian:1.0 (got {args!r})") from None
    return GaussianNoisePolicy(spec, std)


def _uniform(spec: TaskSpec, args: str, task: Any) -> BehaviourPolicy:
    if args:
        raise MbrlError(f"the uniform policy takes no argument (got uniform:{args})")
    return UniformPolicy(spec)


register_policy("gaussian", _gaussian)
register_policy("uniform", _uniform)
# Lazily imported kinds: the module registers the kind when imported.
_LAZY_KINDS = {"planner": "mbrl_tools.agents.builder", "checkpoint": "mbrl_tools.policies.checkpoint_policy"}


def policy_kinds() -> list[str]:
    return sorted(set(_FACTORIES) | set(_LAZY_KINDS))


def make_policy(policy_spec: str, task: Any) -> BehaviourPolicy:
    """Build the behaviour policy a spec string names, for `task`."""
    kind, _, args = policy_spec.partition(":")
    if kind not in _FACTORIES and kind in _LAZY_KINDS:
        import importlib

        try:
            importlib.import_module(_LAZY_KINDS[kind])
        except ModuleNotFoundError:
            pass
    factory = _FACTORIES.get(kind)
    if factory is None:
        raise MbrlError(f"unknown policy spec {policy_spec!r}; known kinds: "
                        f"{', '.join(k + ':...' if k != 'uniform' else k for k in sorted(_FACTORIES))}")
    return factory(task.spec, args, task)


def validate_policy_spec(policy_spec: str, task: Any) -> None:
    """Fail early (in the parent process) on a spec that cannot be built."""
    make_policy(policy_spec, task)
