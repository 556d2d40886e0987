"""`run_plan_eval`: one plan-eval from its plan to results.json and results.md, with their lineage.

The results record the metadata of every artifact (`core.artifacts.make_metadata`): the
task, the base seed, the seconds it took, and as parents every model and proposal
checkpoint a row used. Both files are written atomically; a sweep's Markdown adds the table
of the best parameters per row.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Sequence

from mbrl_tools.core.artifacts import make_metadata, parent_record
from mbrl_tools.core.outputs import atomic_write_text, dumps_json
from mbrl_tools.data.episode import Episode
from mbrl_tools.stages.plan_eval.evaluate import evaluate
from mbrl_tools.stages.plan_eval.markdown import results_markdown
from mbrl_tools.stages.plan_eval.plan import PlanEvalPlan
from mbrl_tools.stages.plan_eval.rows import Row


def results_parents(rows: Sequence[Row]) -> list[dict[str, Any]]:
    """Lineage of a results file: every model and proposal checkpoint its rows used."""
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
    on_episode: Callable[[int | None, Episode], None] | None = None,
    on_agent_episodes: Callable[[int], None] | None = None,
    kept: dict[int, dict[str, Any]] | None = None,
) -> tuple[dict[str, Any], str, str]:
    """Evaluate the plan's rows and write results.json and results.md (atomically); returns
    (results, their JSON text, their Markdown). `kept`: rows finished by an earlier run
    (`reuse.rows_to_keep`), taken as they are; `on_episode`, `on_agent_episodes`: as
    `evaluate`'s."""
    start = time.perf_counter()
    parents = results_parents(plan.rows)  # hashed before any episode reads the files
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
        on_agent_episodes=on_agent_episodes,
        budget=plan.budget,
        lineage=plan.lineage,
        kept=kept,
    )
    results["metadata"] = make_metadata(
        "plan-eval results",
        task,
        results["task_spec"],
        parents=parents,
        seeds={"base_seed": seed},
        seconds=round(time.perf_counter() - start, 1),
    )
    text = dumps_json(results)
    atomic_write_text(json_path, text)
    markdown = results_markdown(results)
    atomic_write_text(md_path, markdown)
    return results, text, markdown
