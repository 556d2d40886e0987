"""`checkpoint:PATH` behaviour policies: act with a trained proposal (or policy) checkpoint.

The action is a sample of the checkpoint's Gaussian at the current observation, drawn
with the episode's numpy generator (so runs do not depend on worker count), clipped to
the action bounds; its log-probability is the Gaussian log-density at the executed
action, as for `gaussian:STD`. With `sample=False` (the `run:PATH` spec) it acts with the mean instead:
the amortized policy as it is deployed and evaluated, without planning or sampling.
"""

from __future__ import annotations

import numpy as np
import torch

from mbrl_tools.envs.base import Environment, Observation
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.policies.gaussian import GaussianPolicy, gaussian_log_prob


class CheckpointPolicy:
    """Samples (or, with `sample=False`, takes the mean of) a Gaussian policy, clipped to the bounds."""

    def __init__(self, spec: TaskSpec, policy: GaussianPolicy, sample: bool = True):
        self.policy = policy
        self.sample = sample
        self.low = np.asarray(spec.action_minimum)
        self.high = np.asarray(spec.action_maximum)

    def reset(self, env: Environment) -> None:
        pass

    @torch.no_grad()
    def act(
        self, env: Environment, observation: Observation, rng: np.random.Generator
    ) -> tuple[np.ndarray, float]:
        obs = {
            g: torch.as_tensor(observation[g], dtype=torch.float32)[None]
            for g in self.policy.groups
        }
        mean, std = self.policy(obs)
        mean, std = mean[0].double().numpy(), std[0].double().numpy()
        action = np.clip(
            mean + std * rng.normal(size=mean.shape) if self.sample else mean, self.low, self.high
        )
        log_prob = gaussian_log_prob(
            torch.from_numpy(mean), torch.from_numpy(std), torch.from_numpy(action)
        )
        return action, float(log_prob)
