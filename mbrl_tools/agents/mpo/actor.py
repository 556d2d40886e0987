"""The MPO agent's actor: runs episodes of the learner's latest policy (paper Alg. 1, p_plan = 0).

`Actor` is a plain object built from picklable arguments (task name and config, policy
hidden sizes, run seed), holding its own environment and its own `GaussianPolicy` copy,
so it runs unchanged in-process, in a worker process or on a Ray actor.

`run_episode(weights, index)` loads the weights and samples a ~ N(μ(o), σ(o)²), clipped to
the action bounds, at every step. The stored behaviour log-prob is the Gaussian
log-density of the EXECUTED (clipped) action under N(μ, σ²), exactly as the
`gaussian:STD` noise policy and `checkpoint:PATH` policies of `mbrl collect` do
(mbrl_tools/policies/noise.py, checkpoint_policy.py), so Retrace's importance ratios π(a|o) / b(a|o) compare
two densities evaluated at the same logged action. (Clipping puts mass on the bounds that
this density ignores; for the tanh-bounded means and moderate stds of a learning policy
the clipped fraction is small.) Seeds derive from (run seed, episode index) as in
`rollout.EpisodeJob` (`data.recording.episode_seeds`), so episode i is the same however many actors ran the run.

`evaluate(weights, episodes, seed)` runs the policy mean (no noise, no planning): the
amortized policy's return, the paper's second curve.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch

from mbrl_tools.data.episode import Episode
from mbrl_tools.data.recording import episode_seeds, evaluation_returns, record_episode
from mbrl_tools.envs.registry import make_task
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.policies.checkpoint_policy import CheckpointPolicy
from mbrl_tools.policies.gaussian import GaussianPolicy


class Actor:
    """One environment and one policy copy; episodes are functions of (weights, index)."""

    def __init__(
        self,
        task: str,
        policy_hidden: Sequence[int],
        seed: int,
        task_config: Mapping[str, Any] | None = None,
    ):
        self.task_name = task
        self.task_config = dict(task_config or {})
        self.policy_hidden = tuple(int(h) for h in policy_hidden)
        self.seed = int(seed)
        self.task = make_task(task, **self.task_config)
        self.spec = self.task.spec
        self.env = self.task.make_env(seed=0)
        self.policy = GaussianPolicy.policy(self.spec, self.policy_hidden).eval()
        self._sampler = CheckpointPolicy(self.spec, self.policy)
        self._mean = CheckpointPolicy(self.spec, self.policy, sample=False)

    def __reduce__(self):  # rebuilt from its arguments (the environment is not picklable)
        return (Actor, (self.task_name, self.policy_hidden, self.seed, self.task_config))

    def load_weights(self, weights: Mapping[str, torch.Tensor] | None) -> None:
        """Load policy weights (any device or float dtype); None keeps the current ones."""
        if weights is None:
            return
        state = {
            k: torch.as_tensor(v).detach().to("cpu", torch.float32) for k, v in weights.items()
        }
        missing, unexpected = self.policy.load_state_dict(state, strict=False)
        params = {name for name, _ in self.policy.named_parameters()}
        if unexpected or params & set(missing):
            raise MbrlError(
                f"actor weights do not fit a policy with hidden sizes {list(self.policy_hidden)}: "
                f"missing {sorted(params & set(missing))}, unexpected {sorted(unexpected)}"
            )

    def run_episode(self, weights: Mapping[str, torch.Tensor] | None, index: int) -> Episode:
        """Episode `index` of the run, acting with a ~ π(·|o) under `weights`."""
        self.load_weights(weights)
        env_seed, rng = episode_seeds(self.seed, index)
        episode = record_episode(self.task, self.env, self._sampler, env_seed, rng, index)
        if not (np.all(np.isfinite(episode.actions)) and np.all(np.isfinite(episode.log_probs))):
            raise MbrlError(f"episode {index}: the policy produced non-finite actions or log-probs")
        return episode

    def evaluate(
        self, weights: Mapping[str, torch.Tensor] | None, episodes: int, seed: int
    ) -> list[float]:
        """Returns of `episodes` episodes of the policy mean; episode i starts from seed (seed, i)."""
        self.load_weights(weights)
        return evaluation_returns(self.task, self.env, self._mean, episodes, seed)
