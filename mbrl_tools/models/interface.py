"""The one interface planners plan through: a batch of particles stepped by a model.

A planner never knows whether its model is the simulator or a network. Both implement
`Model`: `start` makes S particles at the current situation, `step` advances all of
them with one action each, `observe` reads their observations, `reorder` resamples
whole particles (trajectories) by index. States are opaque to planners.

Conventions:

* observations are dicts of torch tensors [S, *group shape] on `model.device`, keyed
  and shaped as the task spec's observation groups (float32 unless the model says
  otherwise), so a torch proposal or critic consumes them directly;
* `step` is functional: it returns a new state and leaves its input valid (CEM reuses
  one start state for every iteration);
* rewards are [S], the reward of the step just taken (`reward(s_t, a_t, s_{t+1})`);
* `terminated` [S] bool says a particle's episode has ended at or before this step;
  a model keeps a terminated particle terminated and gives it reward 0 afterwards;
* a model may return NaN/inf for some particles (a diverging network, a simulator
  error); planners treat those particles as failed, models need not raise.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np
import torch

from mbrl_tools.envs.base import Environment
from mbrl_tools.core.spec import TaskSpec

TensorObservation = dict[str, torch.Tensor]


class Transition(NamedTuple):
    """What `Model.step` returns for a batch of S particles."""

    state: Any
    observation: TensorObservation  # [S, *shape] per group, after the step
    reward: torch.Tensor  # [S]
    terminated: torch.Tensor  # [S] bool


@runtime_checkable
class Model(Protocol):
    """A batched dynamics model with a known reward, as planners see it."""

    spec: TaskSpec
    device: torch.device

    def start(
        self,
        env: Environment | None,
        observation: dict[str, np.ndarray] | TensorObservation,
        num_particles: int,
    ) -> Any:
        """S identical particles at the current situation.

        The simulator reads `env` (its full integration state); a learned model reads
        `observation` (the environment's current observation, numpy or torch).
        """

    def step(self, state: Any, actions: torch.Tensor) -> Transition:
        """Advance every particle by one control step with actions [S, action_size]."""

    def observe(self, state: Any) -> TensorObservation:
        """The particles' current observations."""

    def reorder(self, state: Any, indices: torch.Tensor) -> Any:
        """Particles `indices` [S'] (long) of `state`, in that order (resampling)."""


def as_tensor_observation(
    observation: dict[str, Any],
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> TensorObservation:
    """Numpy or torch observation dict -> torch tensors on `device` (no copy if possible)."""
    return {
        k: torch.as_tensor(
            np.asarray(v) if not isinstance(v, torch.Tensor) else v, device=device
        ).to(dtype)
        for k, v in observation.items()
    }
