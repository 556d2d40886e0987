"""The builder of the MPO variants' agent (mpo, mpo-bc): learner factory and actor.

The counterpart of `agents/mpc/builder.py`'s `MPCBuilder` for the variants with p_plan = 0,
with the same surface (`parents`, `fixed_episodes`, `learner_factory()`, `actor()`), so
the stage builds either without asking which it holds. MPO needs no checkpoint besides a
--policy (the stage loads that) and measures no model.
"""

from __future__ import annotations

from typing import Any, Callable

from mbrl_tools.agents.mpo.actor import Actor
from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.learner import MPOLearner
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.data.episode import Episode


def make_learner(spec: TaskSpec, config: MPOConfig, device: str, precision: str) -> MPOLearner:
    return MPOLearner(spec, config, device=device, precision=precision)


class MPOBuilder:
    """Builds one MPO run's agent: its learner factory and actor (config: the stage's resolved
    config)."""

    def __init__(self, config: Any, spec: TaskSpec):
        self.config, self.spec = config, spec
        self.parents: list[dict[str, Any]] = []
        self.fixed_episodes: list[Episode] | None = None

    def learner_factory(self) -> Callable[[TaskSpec, MPOConfig, str, str], MPOLearner]:
        return make_learner

    def actor(self) -> Actor:
        c = self.config
        return Actor(c.task, c.policy_hidden, c.seed, c.full_task_config())
