"""The "no planner" rows of Table 1: act with the proposal alone, behind the planner API."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbrl_tools.envs.base import Environment
from mbrl_tools.planners.base import (
    ActionBounds,
    Proposal,
    fallback_action,
    make_generator,
    to_numpy_action,
)
from mbrl_tools.models.interface import Model, as_tensor_observation
from mbrl_tools.planners.params import PlannerParams, param
from mbrl_tools.planners.registry import PlannerEntry


@dataclass(frozen=True)
class ProposalOnlyConfig(PlannerParams):
    """The proposal alone: sample it (the paper's rows) or act with its mean."""

    proposal_mode: str = param(
        "sample",
        help="Proposal-alone rows: sample the proposal (the paper's rows) or act with its mean",
        choices=("sample", "mean"),
        labels={"mean": "proposal mean"},
        optional=True,
    )


class ProposalOnly:
    """Samples the proposal at the current observation (or takes its mean); no model call."""

    def __init__(self, proposal: Proposal, use_mean: bool = False):
        self.proposal, self.use_mean = (
            proposal,
            use_mean,
        )  # ProposalOnlyConfig.proposal_mode == "mean"

    def reset(self) -> None:
        """Nothing is carried between calls."""

    @torch.no_grad()
    def act(
        self,
        model: Model | None,
        env: Environment | None,
        observation: Any,
        generator: int | torch.Generator,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        start = time.perf_counter()
        device = model.device if model is not None else torch.device("cpu")
        spec = model.spec if model is not None else getattr(self.proposal, "spec")
        bounds = ActionBounds(spec, device)
        obs = {k: v.unsqueeze(0) for k, v in as_tensor_observation(observation, device).items()}
        if self.use_mean:
            action = self.proposal.mean(obs)
        else:
            action = self.proposal.sample(obs, make_generator(generator, device))
        action = bounds.clip(action[0])
        fallback = not bool(torch.isfinite(action).all())
        if fallback:
            action = fallback_action(self.proposal, obs, bounds)
        info = {
            "plan_ms": (time.perf_counter() - start) * 1e3,
            "nonfinite": int(fallback),
            "fallback": fallback,
        }
        return to_numpy_action(action), info


PLANNER = PlannerEntry(
    name="none",
    title="the proposal alone",
    config=ProposalOnlyConfig,
    rank=90,
    uses_model=False,
    build=lambda proposal, config, value: ProposalOnly(
        proposal, use_mean=config.proposal_mode == "mean"
    ),
)
