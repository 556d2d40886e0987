"""`checkpoint:PATH` behaviour policies: act with a trained proposal (or policy) checkpoint.

The action is a sample of the checkpoint's Gaussian at the current observation, drawn
with the episode's numpy generator (so runs do not depend on worker count), clipped to
the action bounds; its log-probability is the Gaussian log-density at the executed
action, as for `gaussian:STD`. `MeanPolicy` (the `run:PATH` spec) acts with the mean instead:
the amortized policy as it is deployed and evaluated, without planning or sampling.
"""

from __future__ import annotations

import numpy as np
import torch

from mbrl_tools.envs.base import Environment, Observation
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.policies.gaussian import GaussianPolicy, gaussian_log_prob


class CheckpointPolicy:
    def __init__(self, spec: TaskSpec, policy: GaussianPolicy):
        self.policy = policy
        self.low = np.asarray(spec.action_minimum)
        self.high = np.asarray(spec.action_maximum)

    def reset(self, env: Environment) -> None:
        pass

    @torch.no_grad()
    def act(self, env: Environment, observation: Observation,
            rng: np.random.Generator) -> tuple[np.ndarray, float]:
        obs = {g: torch.as_tensor(observation[g], dtype=torch.float32)[None] for g in self.policy.groups}
        mean, std = self.policy(obs)
        mean, std = mean[0].double().numpy(), std[0].double().numpy()
        action = np.clip(mean + std * rng.normal(size=mean.shape), self.low, self.high)
        log_prob = gaussian_log_prob(torch.from_numpy(mean), torch.from_numpy(std), torch.from_numpy(action))
        return action, float(log_prob)


class MeanPolicy:
    """Behaviour policy acting with a Gaussian policy's mean (clipped to the bounds)."""

    def __init__(self, spec: TaskSpec, policy: GaussianPolicy):
        self.policy = policy
        self.low = np.asarray(spec.action_minimum)
        self.high = np.asarray(spec.action_maximum)

    def reset(self, env: Environment) -> None:
        pass

    @torch.no_grad()
    def act(self, env: Environment, observation: Observation,
            rng: np.random.Generator) -> tuple[np.ndarray, float]:
        obs = {g: torch.as_tensor(observation[g], dtype=torch.float32)[None] for g in self.policy.groups}
        mean, std = self.policy(obs)
        action = np.clip(mean[0].double().numpy(), self.low, self.high)
        log_prob = gaussian_log_prob(mean[0].double(), std[0].double(), torch.from_numpy(action))
        return action, float(log_prob)
