"""Planners (SMC, CEM, the proposal alone) over the `Model` interface of mbrl_tools.models.

    model = SimulatorModel(task)                      # or a learned model
    planner = SMCPlanner(FixedGaussianProposal(task.spec, 1.0), PlannerConfig("smc", samples=250, horizon=10))
    action, info = planner.act(model, env, timestep.observation, seed_or_generator)
"""

from mbrl_tools.planners.base import Proposal, ValueFunction
from mbrl_tools.planners.cem import CEMPlanner
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.planners.proposal_only import ProposalOnly
from mbrl_tools.planners.smc import SMCPlanner

__all__ = ["CEMPlanner", "PlannerConfig", "Proposal", "ProposalOnly", "SMCPlanner", "ValueFunction"]
