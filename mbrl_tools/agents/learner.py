"""`Learner`: what the agent stage (`mbrl finetune`) asks of a learner, written down once.

A learner owns its networks, optimisers and generators; the stage owns the run
directory, the replay, the rate limit and the actors. Per learner step the stage hands
`step` a replay batch and writes the returned statistics to metrics.jsonl; per episode
it calls `observe_episode` (before the episode is learned from, and again for every
replayed episode on --resume) and publishes `published()` to the actors when `steps`
moved. `actor_weights()` is the policy that policy.pt exports; `dynamics()` is the model
learner whose model the stage measures and exports as model.pt (None: the learner learns
no model); `proposal_weights()` the task-agnostic proposal exported as proposal.pt (None:
none). `state_dict` / `load_state_dict` resume a run bit for bit.

`MPOLearner` (agents/mpo/learner.py) and `MPCLearner` (agents/mpc/learner.py) implement
it; `tests/agents/test_learner_protocol.py` checks that both offer every member.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.sampler import SequenceBatch
from mbrl_tools.policies.gaussian import GaussianPolicy


@runtime_checkable
class Learner(Protocol):
    """The learner of a finetune run; see the module docstring."""

    spec: TaskSpec

    @property
    def steps(self) -> int:
        """Learner steps taken (the weights' version)."""
        ...

    @property
    def policy(self) -> GaussianPolicy:
        """The online policy (a --policy checkpoint starts it, and `target_policy`)."""
        ...

    @property
    def target_policy(self) -> GaussianPolicy:
        """The policy the actors act with."""
        ...

    def step(self, batch: SequenceBatch) -> dict[str, float]:
        """One update on a replay batch; its statistics (finite numbers, or MbrlError)."""
        ...

    def observe_episode(self, episode: Episode) -> None:
        """An episode that enters the replay (a learner may learn from its exact poses)."""
        ...

    def actor_weights(self) -> dict[str, torch.Tensor]:
        """The actors' policy's weights, CPU copies (what policy.pt holds)."""
        ...

    def published(self) -> Any:
        """What the actors load (CPU copies): the policy's weights, and whatever else they plan with."""
        ...

    def dynamics(self) -> Any | None:
        """The model learner (`agents.mpc.model_learning.ModelLearner`) or None."""
        ...

    def proposal_weights(self) -> dict[str, torch.Tensor] | None:
        """The task-agnostic proposal's weights (CPU copies), or None."""
        ...

    def enable_compile(self) -> None:
        """Run the heavy parts of a step under torch.compile (--compile)."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
