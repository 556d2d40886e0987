"""Planners (SMC, CEM, MPPI, random shooting, the proposal alone) over the `Model` interface.

    model = SimulatorModel(task)                      # or a learned model
    planner = make_planner(FixedGaussianProposal(task.spec, 1.0), PlannerConfig("smc", samples=250, horizon=10))
    action, info = planner.act(model, env, timestep.observation, seed_or_generator)

Each planner is one module with its own config class and a `PLANNER` entry
(`registry.py` finds them; every list of planners in the toolkit reads the registry).
Import a planner's classes from its module (`mbrl_tools.planners.smc`); the few
re-exported here are the ones older code imports from the package.
"""

from __future__ import annotations

from mbrl_tools.planners.base import Planner, Proposal, ValueFunction
from mbrl_tools.planners.registry import PlannerEntry, make_planner
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.planners.cem import CEMPlanner
from mbrl_tools.planners.mppi import MPPIPlanner
from mbrl_tools.planners.proposal_only import ProposalOnly
from mbrl_tools.planners.smc import SMCPlanner

__all__ = [
    "CEMPlanner",
    "MPPIPlanner",
    "Planner",
    "PlannerConfig",
    "PlannerEntry",
    "Proposal",
    "ProposalOnly",
    "SMCPlanner",
    "ValueFunction",
    "make_planner",
]
