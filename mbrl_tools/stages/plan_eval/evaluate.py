"""`evaluate`: run every row's episodes and summarise them into the results document.

Every row runs the same episode seeds (episode i's seed derives from (seed, i)), so rows
are compared on the same initial states. The episodes of all rows are spread over worker
processes or Ray tasks (`runners.backend.Backend`); the results do not depend on which.
A row's summary holds mean and standard error of its returns, lengths and planning
time, its non-finite particles and planner fallbacks, and every episode's record.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Sequence

import numpy as np

from mbrl_tools.agents.policy_specs import validate_policy_spec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.episode import Episode
from mbrl_tools.runners.backend import Backend
from mbrl_tools.runners.episode import EpisodeJob, cached_task, run_episode
from mbrl_tools.stages.plan_eval.near_optimal import near_optimal
from mbrl_tools.stages.plan_eval.reuse import kept_episodes
from mbrl_tools.stages.plan_eval.rows import Row


def _stats(values: list[float]) -> dict[str, Any]:
    """Mean and standard error (None for n < 2). A value that is not finite (NaN, inf) makes
    both None and is counted in `nonfinite`: no mean is made of it, and no row is ranked by one."""
    n = len(values)
    bad = sum(not math.isfinite(v) for v in values)
    if bad:
        return {"mean": None, "stderr": None, "nonfinite": bad}
    mean = float(np.mean(values)) if n else None
    stderr = float(np.std(values, ddof=1) / math.sqrt(n)) if n > 1 else None
    return {"mean": mean, "stderr": stderr}


def _score(row: dict[str, Any]) -> float:
    """A results row's mean return for ranking; -inf where it has none (a non-finite return)."""
    mean = row["return"]["mean"]
    return -math.inf if mean is None else float(mean)


def mark_best(results: list[dict[str, Any]]) -> int:
    """Set each row's `best_of_label` (the highest mean return among the rows of its label) and
    return the index of the best row overall; rows without a mean rank last."""
    best: dict[str, int] = {}
    for i, res in enumerate(results):
        j = best.get(res["label"])
        if j is None or _score(res) > _score(results[j]):
            best[res["label"]] = i
    for i, res in enumerate(results):
        res["best_of_label"] = best[res["label"]] == i
    return max(range(len(results)), key=lambda i: _score(results[i]))


def evaluate(
    task_name: str,
    rows: Sequence[Row],
    episodes: int,
    *,
    seed: int = 0,
    workers: int | None = 1,
    task_config: dict[str, Any] | None = None,
    on_episode: Callable[[int | None, Episode], None] | None = None,
    on_agent_episodes: Callable[[int], None] | None = None,
    budget: dict[str, Any] | None = None,
    lineage: Sequence[str] | None = None,
    ray: str | None = None,
    actor_cpus: float | None = None,
    kept: dict[int, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Run `episodes` episodes of every row; returns the results document (JSON-able).

    `budget` (from `resolve_budget`) is recorded as is; `lineage`: the checkpoints whose
    agent gives the near-optimal row (`--table`): its last evaluation, and its policy's mean
    on these same episodes (`these_episodes`). `workers`, `ray` and `actor_cpus` choose
    the backend (`runners.backend.Backend`). `kept`: finished results rows by row index
    (`reuse.rows_to_keep`, for `--resume`); those rows run only the episodes after the ones
    they hold. `on_episode(r, episode)` follows every finished episode: `r` its row's index,
    None for the near-optimal agent's; `on_agent_episodes(n)` says, before any episode runs,
    how many of those the agent adds to the rows' (0 without one)."""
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
    # and on an agent's metrics.jsonl with a bad line; its policy runs the rows' episodes too
    near = near_optimal(lineage, task=task_name) if lineage is not None else None
    agent_specs = _agent_specs(near, task)
    kept = kept or {}
    first = {r: min(kept_episodes(kept[r]), episodes) if r in kept else 0 for r in range(len(rows))}
    jobs = [
        EpisodeJob(task_name, task_config, str(row.spec), seed, i)
        for r, row in enumerate(rows)
        for i in range(first[r], episodes)
    ]
    per_agent: dict[str, list[dict[str, Any]]] = {spec: [] for spec in agent_specs.values()}
    agent_jobs = [
        EpisodeJob(task_name, task_config, spec, seed, i)
        for spec in per_agent
        for i in range(episodes)
    ]
    if on_agent_episodes is not None:
        on_agent_episodes(len(agent_jobs))
    row_of = {str(row.spec): r for r, row in enumerate(rows)}
    if len(row_of) < len(rows):  # episodes are matched to rows by spec (`rows.distinct`)
        raise MbrlError("two rows have the same planner spec; give each configuration once")
    per_row: list[list[dict[str, Any]]] = [[] for _ in rows]
    for job, episode in backend.map(run_episode, jobs) if jobs else ():
        r = row_of[job.policy_spec]
        record = _record(episode)
        per_row[r].append(record)
        if on_episode is not None:
            on_episode(r, episode)
    for job, episode in backend.map(run_episode, agent_jobs) if agent_jobs else ():
        per_agent[job.policy_spec].append(_record(episode))
        if on_episode is not None:
            on_episode(None, episode)
    results = []
    for r, (row, records) in enumerate(zip(rows, per_row)):
        if r in kept and first[r] == episodes:
            results.append(dict(kept[r]))
            continue
        records.sort(key=lambda rec: rec["episode"])
        if r in kept:  # extended: the kept episodes, then this run's
            summary = _summary(row, list(kept[r]["per_episode"]) + records)
            summary["reused"] = {**kept[r]["reused"], "episodes": first[r]}
        else:
            summary = _summary(row, records)
        results.append(summary)
    overall = mark_best(results)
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
    if near is not None:
        for a, agent in enumerate(near["agents"]):
            if a in agent_specs:
                records = sorted(per_agent[agent_specs[a]], key=lambda rec: rec["episode"])
                agent["these_episodes"] = _episode_stats(records)
        doc["near_optimal"] = near
    return doc


def _summary(row: Row, records: list[dict[str, Any]]) -> dict[str, Any]:
    """A results row: `row`'s description and the statistics of its episode records."""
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
    return summary


def _record(episode: Episode) -> dict[str, Any]:
    return {
        "episode": episode.index,
        "seed": episode.seed,
        "return": episode.episode_return,
        "length": episode.length,
        "terminated": episode.terminated,
        **episode.info,
    }


def _episode_stats(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and standard error of the agent's returns and lengths on the rows' episodes."""
    stats = {
        "episodes": len(records),
        "return": _stats([rec["return"] for rec in records]),
        "length": _stats([rec["length"] for rec in records]),
    }
    if any("targets_reached" in rec for rec in records):
        stats["targets_reached"] = _stats([rec.get("targets_reached", 0) for rec in records])
    return stats | {"per_episode": records}


def _agent_specs(near: dict[str, Any] | None, task: Any) -> dict[int, str]:
    """The near-optimal agents' policies as `run:` specs (their mean, as their evaluations act),
    by agent index; a policy that does not fit the table's task is left out with the reason
    in the agent's record."""
    specs: dict[int, str] = {}
    for a, agent in enumerate((near or {}).get("agents") or []):
        if not agent.get("policy"):
            continue
        spec = f"run:{agent['policy']}"
        try:
            validate_policy_spec(spec, task)
        except MbrlError as exc:
            agent["these_episodes"] = {"error": str(exc)}
            continue
        specs[a] = spec
    return specs
