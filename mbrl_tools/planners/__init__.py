"""Planners (SMC, CEM, MPPI, the proposal alone) over the `Model` interface of mbrl_tools.models.

    model = SimulatorModel(task)                      # or a learned model
    planner = SMCPlanner(FixedGaussianProposal(task.spec, 1.0), PlannerConfig("smc", samples=250, horizon=10))
    action, info = planner.act(model, env, timestep.observation, seed_or_generator)
"""

from __future__ import annotations

from mbrl_tools.planners.base import Planner, Proposal, ValueFunction
from mbrl_tools.planners.cem import CEMPlanner
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.planners.mppi import MPPIPlanner
from mbrl_tools.planners.proposal_only import ProposalOnly
from mbrl_tools.planners.smc import SMCPlanner

__all__ = ["CEMPlanner", "MPPIPlanner", "Planner", "PlannerConfig", "Proposal", "ProposalOnly", "SMCPlanner",
           "ValueFunction", "make_planner"]


def make_planner(proposal: Proposal, config: PlannerConfig, value: ValueFunction | None = None) -> Planner:
    """The planner `config.planner` names (`none`: the proposal alone, sampled or its mean)."""
    if config.planner == "none":
        return ProposalOnly(proposal, use_mean=config.proposal_mode == "mean")
    planner = {"smc": SMCPlanner, "cem": CEMPlanner, "mppi": MPPIPlanner}[config.planner]
    return planner(proposal, config, value)
