"""Planners (SMC, CEM) over one `Model` interface, and the ground-truth simulator model.

    model = SimulatorModel(task)                      # or a learned model
    planner = SMCPlanner(FixedGaussianProposal(task.spec, 1.0), SMCConfig(250, 10, 0.1))
    action, info = planner.act(model, env, timestep.observation, seed_or_generator)
"""

from mbrl_tools.planners.base import Proposal, ValueFunction
from mbrl_tools.planners.cem import CEMConfig, CEMPlanner
from mbrl_tools.models.interface import Model, Transition
from mbrl_tools.planners.proposal_only import ProposalOnly
from mbrl_tools.planners.smc import SMCConfig, SMCPlanner

__all__ = ["CEMConfig", "CEMPlanner", "Model", "Proposal", "ProposalOnly", "SMCConfig", "SMCPlanner",
           "Transition", "ValueFunction"]
