"""`mbrl plan-eval`: evaluate planners, models and proposals over episodes (Table 1).

A row is one planner configuration (`PlannerSpec`); a sweep is the cartesian product of
comma-separated options; `table_rows` builds the paper's Table 1 rows. Every row runs
the same episode seeds (episode i's seed derives from (seed, i)), so rows are compared
on the same initial states. Episodes of all rows are spread over worker processes or Ray
tasks (`runners.backend.Backend`); the results do not depend on which.

A budget (`planners/budget.py`: `resolve_budget`) names the planner compute and the sweeps:
`cheap` is the learning runs' (S 250, H 10, the task's τ, Gaussian std 1), `paper` the
paper's Table 1 (S 2000, H 30; inside `--table` τ ∈ {0.001, 0.01, 0.1} for SMC and Gaussian
std ∈ {0.5, 1, 2} swept, best per row). The results record it, and `--table` adds the
"near-optimal" row (`near_optimal`): the last evaluation of the agent run whose data
trained the model and proposal, found through their lineage.

The package, by role: `rows.py` (a row, sweeps, Table 1's rows, the planner lists and swept
parameters), `plan.py` (`plan_rows`: the CLI's options checked and turned into rows),
`evaluate.py` (the episodes run and summarised), `near_optimal.py` (the agent row),
`markdown.py` (results.md's table), `run.py` (`run_plan_eval`: the results files).
"""

from __future__ import annotations

from mbrl_tools.planners.budget import BUDGETS, describe_budget, resolve_budget
from mbrl_tools.stages.plan_eval.evaluate import evaluate
from mbrl_tools.stages.plan_eval.markdown import results_markdown, to_markdown
from mbrl_tools.stages.plan_eval.near_optimal import NO_AGENT, near_optimal
from mbrl_tools.stages.plan_eval.plan import PlanEvalPlan, plan_rows, proposal_list
from mbrl_tools.stages.plan_eval.rows import (
    BUDGET_PARAMETERS,
    MODEL_PLANNERS,
    PLANNER_DEFAULTS,
    PLANNER_NAMES,
    SWEEPABLE,
    SWEPT_PARAMETERS,
    TABLE_PLANNERS,
    Row,
    sweep_rows,
    table_rows,
    with_ground_truth_reward,
)
from mbrl_tools.stages.plan_eval.reuse import rows_to_keep
from mbrl_tools.stages.plan_eval.run import results_parents, run_plan_eval

__all__ = [
    "BUDGETS",
    "BUDGET_PARAMETERS",
    "MODEL_PLANNERS",
    "NO_AGENT",
    "PLANNER_DEFAULTS",
    "PLANNER_NAMES",
    "SWEEPABLE",
    "SWEPT_PARAMETERS",
    "TABLE_PLANNERS",
    "PlanEvalPlan",
    "Row",
    "describe_budget",
    "evaluate",
    "near_optimal",
    "plan_rows",
    "proposal_list",
    "resolve_budget",
    "results_markdown",
    "results_parents",
    "rows_to_keep",
    "run_plan_eval",
    "sweep_rows",
    "table_rows",
    "to_markdown",
    "with_ground_truth_reward",
]
