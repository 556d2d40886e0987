"""The rows of a plan-eval: one planner configuration each, built by sweeps or as Table 1.

A `Row` is a label and a `PlannerSpec`; rows that share a label are one row of the table
swept over parameters (the best of them is marked). `sweep_rows` makes the cartesian
product of comma-separated options, `table_rows` the paper's Table 1. The planner lists
and the swept parameters come from the planners' registry and config classes, so a new
planner or parameter is on the command line and in the tables by itself.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Sequence

from mbrl_tools.agents.policy_specs import PlannerSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.planners import registry
from mbrl_tools.planners.config import (
    FLOAT_PARAMETERS,
    INT_PARAMETERS,
    PARAMETERS,
    STR_PARAMETERS,
    PlannerConfig,
    parameter_field,
)

SWEEPABLE = ("model", "proposal") + PARAMETERS
TABLE_PLANNERS = ("cem", "smc")  # the paper's Table 1; add others with --table-planners
# every registered planner (planners/registry.py), for the CLI's lists
PLANNER_NAMES = registry.names()
# those that plan through a model: --table-planners, finetune
MODEL_PLANNERS = registry.names(uses_model=True)
# defaulted by the budget (`resolve_budget`)
BUDGET_PARAMETERS = ("samples", "horizon", "temperature")
# (name, int, float or str, default, help, choices) of every other planner parameter: plan-eval's comma-list
# sweep options, made from the registry (a planner's new parameter is on the command line by itself,
# numbers first, then the text ones); the values are validated by the planner's config class alone
SWEPT_PARAMETERS = tuple(
    (
        name,
        kind,
        parameter_field(name).default,
        parameter_field(name).metadata["help"],
        parameter_field(name).metadata["choices"],
    )
    for kinds, kind in ((INT_PARAMETERS, int), (FLOAT_PARAMETERS, float), (STR_PARAMETERS, str))
    for name in PARAMETERS
    if name in kinds and name not in BUDGET_PARAMETERS + ("planner",)
)
# the one default of every planner parameter (the CLI's option defaults)
PLANNER_DEFAULTS = PlannerConfig()


@dataclass(frozen=True)
class Row:
    label: str
    spec: PlannerSpec

    def describe(self) -> dict[str, Any]:
        return {"label": self.label, "policy_spec": str(self.spec), **self.spec.describe()}


def _label(spec: PlannerSpec) -> str:
    proposal = (
        "Gaussian proposal" if spec.proposal.startswith("gaussian:") else "pre-trained proposal"
    )
    if not spec.uses_model:
        return f"{proposal} alone"
    model = "ground truth" if spec.model == "ground-truth" else "learned model"
    return f"{model} + {registry.entry(spec.planner).title}, {proposal}"


def sweep_rows(base: PlannerSpec, sweeps: dict[str, Sequence[Any]]) -> list[Row]:
    """One row per combination of the swept values (labels group a sweep's rows)."""
    for key in sweeps:
        if key not in SWEEPABLE:
            raise MbrlError(f"cannot sweep {key!r}; sweepable: {', '.join(SWEEPABLE)}")
    keys = list(sweeps)
    rows = []
    for values in itertools.product(*(sweeps[k] for k in keys)):
        spec = base.with_(**dict(zip(keys, values)))
        if not spec.uses_model and spec.model != "ground-truth":
            spec = spec.with_(model="ground-truth")  # a proposal alone runs no model: one row
        rows.append(Row(_label(spec), spec))
    return distinct(rows)  # e.g. `none` rows do not depend on horizon or samples


def table_rows(
    base: PlannerSpec,
    model: str,
    proposal: str,
    gaussian: str | Sequence[str],
    sweeps: dict[str, Sequence[Any]] | None = None,
    planners: Sequence[str] = TABLE_PLANNERS,
    ground_truth_reward: str | None = None,
) -> list[Row]:
    """The paper's Table 1: {Gaussian, pre-trained} proposal x {alone, GT/learned x CEM/SMC}.

    `gaussian`: one or several `gaussian:STD` proposals (their rows share a label, so the
    best per label is the best std); `planners`: the planner rows (any of `MODEL_PLANNERS`);
    `ground_truth_reward`: the reward of the simulator rows (None: `base.reward`).
    """
    if model == "ground-truth" or proposal.startswith("gaussian:"):
        raise MbrlError("--table needs a learned --model CKPT and a pre-trained --proposal CKPT")
    for planner in planners:
        if planner not in MODEL_PLANNERS:
            raise MbrlError(
                f"--table-planners: {planner!r} is not one of {', '.join(MODEL_PLANNERS)}"
            )
    sweeps = {k: v for k, v in (sweeps or {}).items() if k not in ("planner", "model", "proposal")}
    gaussians = [gaussian] if isinstance(gaussian, str) else list(gaussian)
    rows: list[Row] = []
    for props in (gaussians, [proposal]):
        # the proposal alone: its own parameters only
        rows += sweep_rows(base.with_(planner="none"), {"proposal": props, **sweeps})
        for mdl in ("ground-truth", model):
            for planner in planners:
                rows += sweep_rows(
                    base.with_(planner=planner, model=mdl), {"proposal": props, **sweeps}
                )
    return distinct(with_ground_truth_reward(rows, ground_truth_reward))


def distinct(rows: Sequence[Row]) -> list[Row]:
    """`rows` without repeats (the same planner spec twice, as `--table-planners smc,smc`
    gives), first occurrences in order: rows are told apart by their spec."""
    seen: set[str] = set()
    out = []
    for row in rows:
        if str(row.spec) not in seen:
            seen.add(str(row.spec))
            out.append(row)
    return out


def with_ground_truth_reward(rows: Sequence[Row], reward: str | None) -> list[Row]:
    """Rows whose simulator planners score particles with `reward` (None: unchanged)."""
    if reward is None:
        return list(rows)
    out = []
    for row in rows:
        if row.spec.uses_model and row.spec.model == "ground-truth":
            row = Row(row.label, row.spec.with_(reward=reward))
        out.append(row)
    return out
