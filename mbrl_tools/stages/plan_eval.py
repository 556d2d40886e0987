"""`mbrl plan-eval`: evaluate planners, models and proposals over episodes (Table 1).

A row is one planner configuration (`PlannerSpec`); a sweep is the cartesian product of
comma-separated options; `table_rows` builds the paper's Table 1 rows. Every row runs
the same episode seeds (episode i's seed derives from (seed, i)), so rows are compared
on the same initial states. Episodes of all rows are spread over worker processes or Ray
tasks (`runners.backend.Backend`); the results do not depend on which.

A budget (`planners/budget.py`: `resolve_budget`) names the planner compute and the sweeps: `cheap` is the
learning runs' (S 250, H 10, the task's τ, Gaussian std 1), `paper` the paper's Table 1
(S 2000, H 30; inside `--table` τ ∈ {0.001, 0.01, 0.1} for SMC and Gaussian std ∈
{0.5, 1, 2} swept, best per row). The results record it, and `--table` adds the
"near-optimal" row (`near_optimal`): the last evaluation of the agent run whose data
trained the model and proposal, found through their lineage.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from mbrl_tools.agents.policy_specs import PlannerSpec, gaussian_proposal_std, validate_policy_spec
from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogFile
from mbrl_tools.planners.budget import BUDGETS, describe_budget, resolve_budget  # noqa: F401 (re-exported)
from mbrl_tools.planners import registry
from mbrl_tools.planners.config import (
    FLOAT_PARAMETERS,
    INT_PARAMETERS,
    PARAMETERS,
    STR_PARAMETERS,
    PlannerConfig,
    parameter_field,
)
from mbrl_tools.planners.config import table_parameters
from mbrl_tools.runners.backend import Backend
from mbrl_tools.core.validation import MAX_EPISODES
from mbrl_tools.runners.episode import EpisodeJob, cached_task, run_episode

SWEEPABLE = ("model", "proposal") + PARAMETERS
TABLE_PLANNERS = ("cem", "smc")  # the paper's Table 1; add others with --table-planners
PLANNER_NAMES = (
    registry.names()
)  # every registered planner (planners/registry.py), for the CLI's lists
MODEL_PLANNERS = registry.names(
    uses_model=True
)  # those that plan through a model: --table-planners, finetune
BUDGET_PARAMETERS = (
    "samples",
    "horizon",
    "temperature",
)  # defaulted by the budget (`resolve_budget`)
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

NO_AGENT = "n/a (no agent run in lineage)"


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
    rows, seen = [], set()
    for values in itertools.product(*(sweeps[k] for k in keys)):
        spec = base.with_(**dict(zip(keys, values)))
        if str(spec) in seen:  # e.g. `none` rows do not depend on horizon or samples
            continue
        seen.add(str(spec))
        rows.append(Row(_label(spec), spec))
    return rows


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
        rows += sweep_rows(
            base.with_(planner="none"), {"proposal": props, **sweeps}
        )  # (its own parameters only)
        for mdl in ("ground-truth", model):
            for planner in planners:
                rows += sweep_rows(
                    base.with_(planner=planner, model=mdl), {"proposal": props, **sweeps}
                )
    return with_ground_truth_reward(rows, ground_truth_reward)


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


def near_optimal(checkpoints: Sequence[str], depth: int = 3) -> dict[str, Any]:
    """The agents whose data trained `checkpoints`: each finetune run (a directory with
    metrics.jsonl) found through the checkpoints' parents (and their logs' parents, up to
    `depth` links), with its last evaluation of the policy mean; none found -> `NO_AGENT`."""
    runs: list[Path] = []
    for path in checkpoints:
        for run in _lineage_runs(Path(path), depth):
            if run.resolve() not in [r.resolve() for r in runs]:
                runs.append(run)
    agents = []
    for run in runs:
        evals = [
            r
            for r in _read_jsonl(run / "metrics.jsonl")
            if r.get("kind") == "eval" and isinstance(r.get("return_mean"), (int, float))
        ]
        if not evals:
            continue
        last = evals[-1]
        try:
            episode_steps = json.loads((run / "run.json").read_text())["task_spec"]["episode_steps"]
        except (OSError, ValueError, KeyError, TypeError):
            episode_steps = None
        agents.append(
            {
                "run": str(run),
                "env_steps": last.get("env_steps"),
                "episode_steps": episode_steps,
                "episodes": len(last.get("returns") or []),
                "return": {"mean": float(last["return_mean"]), "stderr": last.get("return_stderr")},
            }
        )
    return {"agents": agents, "text": None if agents else NO_AGENT}


def _lineage_runs(path: Path, depth: int) -> list[Path]:
    if not path.exists():
        return []
    if path.is_dir():
        return [path] if (path / "metrics.jsonl").is_file() else []
    if (path.parent / "metrics.jsonl").is_file() and (path.parent / "run.json").is_file():
        return [path.parent]  # agent.pt, policy.pt, proposal.pt, episodes.h5 or run.json of a run
    if depth <= 0:
        return []
    try:
        if path.suffix in (".h5", ".hdf5"):
            meta = LogFile(path).metadata
        else:
            meta = load_checkpoint(path)["metadata"]
    except MbrlError:
        return []
    parents = [p.get("path") for p in meta.get("parents") or [] if isinstance(p, dict)]
    parents += [meta["finetune_run"]] if isinstance(meta.get("finetune_run"), str) else []
    return [run for p in parents if isinstance(p, str) for run in _lineage_runs(Path(p), depth - 1)]


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    out = []
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return []
    for line in lines:
        try:
            record = json.loads(line)
        except ValueError:
            continue  # a line cut by a kill
        if isinstance(record, dict):
            out.append(record)
    return out


def _stats(values: list[float]) -> dict[str, float | None]:
    n = len(values)
    mean = float(np.mean(values)) if n else None
    stderr = float(np.std(values, ddof=1) / math.sqrt(n)) if n > 1 else None
    return {"mean": mean, "stderr": stderr}


def evaluate(
    task_name: str,
    rows: Sequence[Row],
    episodes: int,
    *,
    seed: int = 0,
    workers: int | None = 1,
    task_config: dict[str, Any] | None = None,
    on_episode: Callable[[int, Episode], None] | None = None,
    budget: dict[str, Any] | None = None,
    lineage: Sequence[str] | None = None,
    ray: str | None = None,
    actor_cpus: float | None = None,
) -> dict[str, Any]:
    """Run `episodes` episodes of every row; returns the results document (JSON-able).

    `budget` (from `resolve_budget`) is recorded as is; `lineage`: the checkpoints whose
    agent gives the near-optimal row (`--table`). `workers`, `ray` and `actor_cpus` choose
    the backend (`runners.backend.Backend`)."""
    if episodes < 1:
        raise MbrlError(f"--episodes must be at least 1, got {episodes}")
    backend = Backend(workers, ray, actor_cpus)
    if not rows:
        raise MbrlError("nothing to evaluate")
    task_config = dict(task_config or {})
    task = cached_task(task_name, task_config)
    for row in rows:  # fail before any work on a checkpoint that does not fit
        if not row.spec.uses_model or row.spec.model != "ground-truth":
            validate_policy_spec(str(row.spec), task)
    jobs = [
        EpisodeJob(task_name, task_config, str(row.spec), seed, i)
        for row in rows
        for i in range(episodes)
    ]
    row_of = {str(row.spec): r for r, row in enumerate(rows)}
    per_row: list[list[dict[str, Any]]] = [[] for _ in rows]
    for job, episode in backend.map(run_episode, jobs):
        r = row_of[job.policy_spec]
        record = {
            "episode": episode.index,
            "seed": episode.seed,
            "return": episode.episode_return,
            "length": episode.length,
            "terminated": episode.terminated,
            **episode.info,
        }
        per_row[r].append(record)
        if on_episode is not None:
            on_episode(r, episode)
    results = []
    for row, records in zip(rows, per_row):
        records.sort(key=lambda rec: rec["episode"])
        summary = {
            **row.describe(),
            "episodes": len(records),
            "return": _stats([rec["return"] for rec in records]),
            "length": _stats([rec["length"] for rec in records]),
            "planning_ms_per_action": _stats(
                [rec.get("planning_ms_per_action", 0.0) for rec in records]
            ),
            "nonfinite_particles": int(sum(rec.get("nonfinite_particles", 0) for rec in records)),
            "planner_fallbacks": int(sum(rec.get("planner_fallbacks", 0) for rec in records)),
            "per_episode": records,
        }
        if any("targets_reached" in rec for rec in records):
            summary["targets_reached"] = _stats([rec.get("targets_reached", 0) for rec in records])
        results.append(summary)
    best: dict[str, int] = {}
    for i, res in enumerate(results):
        j = best.get(res["label"])
        if j is None or res["return"]["mean"] > results[j]["return"]["mean"]:
            best[res["label"]] = i
    for i, res in enumerate(results):
        res["best_of_label"] = best[res["label"]] == i
    overall = max(range(len(results)), key=lambda i: results[i]["return"]["mean"])
    doc = {
        "task": task_name,
        "task_spec": task.spec.to_json(),
        "episodes_per_row": episodes,
        "episode_steps": task.spec.episode_steps,
        "seed": seed,
        "rows": results,
        "best_row": overall,
    }
    if budget is not None:
        doc["budget"] = dict(budget)
    if lineage is not None:
        doc["near_optimal"] = near_optimal(lineage)
    return doc


def _pm(stats: dict[str, float | None], digits: int = 1) -> str:
    if stats["mean"] is None:
        return "-"
    if stats["stderr"] is None:
        return f"{stats['mean']:.{digits}f}"
    return f"{stats['mean']:.{digits}f} ± {stats['stderr']:.{digits}f}"


def _params(res: dict[str, Any]) -> str:
    """The row's parameters that matter (`PlannerConfig.keys`, shown with the symbols their
    planner declares: `planners.config.table_parameters`), and the Gaussian proposal's std."""
    config = PlannerConfig(**{k: res[k] for k in PARAMETERS if k in res})
    parts = table_parameters(config)
    if res.get("proposal", "").startswith("gaussian:"):
        parts.append(f"std={float(res['proposal'].partition(':')[2]):g}")
    simulator = registry.entry(res["planner"]).uses_model and res.get("model") == "ground-truth"
    if simulator and res.get("reward", "task") != "task":
        parts.append(f"{res['reward']} reward")
    return " ".join(parts) or "-"


def _near_optimal_lines(near: dict[str, Any], cells: int) -> list[str]:
    blanks = ["-"] * (cells - 3)
    if not near["agents"]:
        return ["| near-optimal | " + " | ".join([near["text"] or NO_AGENT, "-"] + blanks) + " |"]
    lines = []
    for agent in near["agents"]:
        where = f"agent {agent['run']}, last evaluation at {agent['env_steps']} env steps"
        length = f"{agent['episode_steps']}" if agent.get("episode_steps") else "-"
        lines.append(
            "| near-optimal | "
            + " | ".join([where, _pm(agent["return"]), length] + blanks[1:])
            + " |"
        )
    return lines


def to_markdown(results: dict[str, Any], best_only: bool = False) -> str:
    """The results as a Markdown table: mean ± standard error over episodes."""
    rows = [r for r in results["rows"] if r["best_of_label"]] if best_only else results["rows"]
    gttp = any("targets_reached" in r for r in rows)
    header = (
        ["row", "parameters", "return", "episode length"]
        + (["targets reached"] if gttp else [])
        + ["ms / action"]
    )
    steps = results.get("episode_steps")
    title = (
        f"**{results['task']}**: mean ± standard error over {results['episodes_per_row']} episodes per row"
        + (f" of at most {steps} steps" if steps else "")
        + (" (best parameters per row)" if best_only else "")
    )
    if results.get("budget"):
        title += f"; budget {describe_budget(results['budget'])}"
    lines = [title, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    if results.get("near_optimal") is not None:
        lines += _near_optimal_lines(results["near_optimal"], len(header))
    for i, r in enumerate(results["rows"]):
        if r not in rows:
            continue
        mark = " **(best)**" if i == results["best_row"] else ""
        cells = [r["label"] + mark, _params(r), _pm(r["return"]), _pm(r["length"], 0)]
        if gttp:
            cells.append(_pm(r.get("targets_reached", {"mean": None, "stderr": None}), 2))
        cells.append(_pm(r["planning_ms_per_action"], 1))
        lines.append("| " + " | ".join(cells) + " |")
    notes = [
        f"- {r['label']} ({_params(r)}): {r['nonfinite_particles']} non-finite particle(s); the planner "
        f"fell back to the proposal at {r.get('planner_fallbacks', 0)} step(s)"
        for r in rows
        if r.get("nonfinite_particles") or r.get("planner_fallbacks")
    ]
    if notes:
        lines += [
            "",
            "**Warning**: non-finite predictions (the model diverged); these returns are not the "
            "planner's:",
        ] + notes
    return "\n".join(lines) + "\n"


# -- the stage as the CLI calls it ----------------------------------------------------------

PLANNER_DEFAULTS = (
    PlannerConfig()
)  # the one default of every planner parameter (the CLI's option defaults)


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
) -> PlanEvalPlan:
    """The rows of a plan-eval, every check made before any episode: the budget resolved
    (`planners.budget`), sweeps expanded (or the paper's Table 1 rows for `table`; `sweeps`:
    lists of values by planner parameter, None for the budget's or the parameter's default), the
    episode count bounded, and the `outputs` never one of the checkpoints the rows read. Every
    value is checked by what defines it (`PlannerSpec`, the planners' config classes), each in
    one line naming it."""
    from mbrl_tools.core.outputs import check_not_inputs

    for std in (
        gaussian_std or []
    ):  # (outside --table the stds are unused, and still refused when bad)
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
        lineage = [model, proposal]
    else:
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


def results_parents(rows: Sequence[Row]) -> list[dict[str, Any]]:
    """Lineage of a results file: every model and proposal checkpoint its rows used."""
    from mbrl_tools.core.artifacts import parent_record

    parents, seen = [], set()
    for row in rows:
        for kind, text in (("dynamics-model", row.spec.model), ("proposal", row.spec.proposal)):
            if (
                text not in seen
                and text != "ground-truth"
                and not text.startswith("gaussian:")
                and Path(text).is_file()
            ):
                seen.add(text)
                parents.append(parent_record(text, kind))
    return parents


def run_plan_eval(
    task: str,
    plan: PlanEvalPlan,
    episodes: int,
    *,
    seed: int,
    workers: int | None,
    ray: str | None,
    actor_cpus: float | None,
    task_config: dict[str, Any],
    json_path: Path,
    md_path: Path,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> tuple[dict[str, Any], str, str]:
    """Evaluate the plan's rows and write results.json and results.md (atomically); returns
    (results, their JSON text, their Markdown)."""
    import time

    from mbrl_tools.core.artifacts import make_metadata
    from mbrl_tools.core.outputs import atomic_write_text, dumps_json

    start = time.perf_counter()
    results = evaluate(
        task,
        plan.rows,
        episodes,
        seed=seed,
        workers=workers,
        ray=ray,
        actor_cpus=actor_cpus,
        task_config=task_config,
        on_episode=on_episode,
        budget=plan.budget,
        lineage=plan.lineage,
    )
    results["metadata"] = make_metadata(
        "plan-eval results",
        task,
        results["task_spec"],
        parents=results_parents(plan.rows),
        seeds={"base_seed": seed},
        seconds=round(time.perf_counter() - start, 1),
    )
    text = dumps_json(results)
    atomic_write_text(json_path, text)
    markdown = to_markdown(results)
    if len({r["label"] for r in results["rows"]}) < len(results["rows"]):
        markdown += "\n" + to_markdown(results, best_only=True)
    atomic_write_text(md_path, markdown)
    return results, text, markdown
