"""`plan_rows`: what one `plan-eval` will run, every option checked before any episode.

The CLI hands over its options as given; here the budget is resolved (`planners.budget`),
the sweeps expanded (or the paper's Table 1 rows built), the episode count bounded, and the
outputs kept apart from the checkpoints the rows read. Each value is checked by what
defines it (`PlannerSpec`, the planners' config classes), in one line naming the option.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.agents.policy_specs import PlannerSpec, gaussian_proposal_std
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import check_not_inputs
from mbrl_tools.core.validation import MAX_EPISODES
from mbrl_tools.planners.budget import resolve_budget
from mbrl_tools.stages.plan_eval.rows import (
    SWEPT_PARAMETERS,
    Row,
    sweep_rows,
    table_rows,
    with_ground_truth_reward,
)


@dataclass(frozen=True)
class PlanEvalPlan:
    """What one `plan-eval` will run: its rows, the budget they were resolved from, the
    checkpoints whose agent run gives the near-optimal row (--table), the learned models' device."""

    rows: list[Row]
    budget: dict[str, Any]
    lineage: list[str] | None
    device: str


def proposal_list(text: str) -> list[str]:
    """Comma-separated proposals; `gaussian:0.5,1,2` is shorthand for three Gaussian stds."""
    out: list[str] = []
    for item in [v.strip() for v in text.split(",") if v.strip()]:
        if out and out[-1].startswith("gaussian:") and item.replace(".", "", 1).isdigit():
            out.append(f"gaussian:{item}")
        else:
            out.append(item)
    return out


def plan_rows(
    task: str,
    *,
    table: bool,
    episodes: int,
    budget: str,
    model: str,
    proposal: str,
    planners: list[str] | None,
    table_planners: list[str] | None,
    gaussian_std: list[float] | None,
    sweeps: dict[str, list | None],
    reward: str,
    ground_truth_reward: str | None,
    precision: str,
    compile: bool,
    device: str,
    outputs: Sequence[Path],
    agent_runs: Sequence[str] = (),
) -> PlanEvalPlan:
    """The rows of a plan-eval, every check made before any episode: the budget resolved
    (`planners.budget`), sweeps expanded (or the paper's Table 1 rows for `table`; `sweeps`:
    lists of values by planner parameter, None for the budget's or the parameter's default), the
    episode count bounded, and the `outputs` never one of the checkpoints the rows read.
    `agent_runs`: finetune run directories of `task` added to the table's lineage
    (--agent-run). Every value is checked by what defines it (`PlannerSpec`, the planners'
    config classes), each in one line naming it."""
    # (outside --table the stds are unused, and still refused when bad)
    for std in gaussian_std or []:
        try:
            gaussian_proposal_std(f"gaussian:{std}")
        except MbrlError as exc:
            raise MbrlError(f"--gaussian-std: {exc}") from None
    sweeps = dict(sweeps)  # the caller's stays as given
    for name, _, default, _, _ in SWEPT_PARAMETERS:
        if sweeps.get(name) is None:
            sweeps[name] = [default]
    resolved = resolve_budget(
        budget,
        task,
        table,
        samples=sweeps.pop("samples"),
        horizon=sweeps.pop("horizon"),
        temperature=sweeps.pop("temperature"),
        gaussian_std=gaussian_std,
    )
    sweeps = {
        "samples": resolved["samples"],
        "horizon": resolved["horizon"],
        "temperature": resolved["temperature"],
        **sweeps,
    }
    base = PlannerSpec(reward=reward, precision=precision, compile=int(compile), device=device)
    if ground_truth_reward is not None:
        try:
            base.with_(reward=ground_truth_reward)
        except MbrlError as exc:
            raise MbrlError(f"--ground-truth-reward: {exc}") from None
    lineage = None
    if table:
        rows = table_rows(
            base,
            model,
            proposal,
            [f"gaussian:{std}" for std in resolved["gaussian_std"]],
            sweeps,
            planners=table_planners,
            ground_truth_reward=ground_truth_reward,
        )
        lineage = [model, proposal, *_checked_agent_runs(agent_runs, task)]
    else:
        if agent_runs:
            raise MbrlError("--agent-run names the near-optimal row of --table; give --table too")
        models = [m.strip() for m in model.split(",") if m.strip()]
        if not models:
            raise MbrlError("--model needs at least one value")
        sweeps.update(planner=planners, model=models, proposal=proposal_list(proposal))
        rows = with_ground_truth_reward(sweep_rows(base, sweeps), ground_truth_reward)
    if len(rows) * episodes > MAX_EPISODES:
        raise MbrlError(
            f"--episodes {episodes} x {len(rows)} rows = {len(rows) * episodes:,} episodes: at most "
            f"{MAX_EPISODES:,} in one plan-eval"
        )
    check_not_inputs(
        {"--out": list(outputs)},
        {"--model": [r.spec.model for r in rows], "--proposal": [r.spec.proposal for r in rows]},
    )
    return PlanEvalPlan(rows, resolved, lineage, device)


def _checked_agent_runs(runs: Sequence[str], task: str) -> list[str]:
    """--agent-run: each a finetune run directory (run.json and metrics.jsonl) of `task`."""
    for run in runs:
        path = Path(run)
        if not (path / "metrics.jsonl").is_file() or not (path / "run.json").is_file():
            raise MbrlError(
                f"--agent-run {run}: not a finetune run directory (no run.json and metrics.jsonl)"
            )
        try:
            recorded = json.loads((path / "run.json").read_text()).get("task")
        except (OSError, ValueError, AttributeError):
            raise MbrlError(f"--agent-run {run}: run.json is not a JSON object") from None
        if recorded != task:
            raise MbrlError(f"--agent-run {run}: a run of task {recorded!r}, not {task!r}")
    return list(runs)
