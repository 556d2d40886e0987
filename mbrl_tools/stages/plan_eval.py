"""`mbrl plan-eval`: evaluate planners, models and proposals over episodes (Table 1).

A row is one planner configuration (`PlannerSpec`); a sweep is the cartesian product of
comma-separated options; `table_rows` builds the paper's Table 1 rows. Every row runs
the same episode seeds (episode i's seed derives from (seed, i)), so rows are compared
on the same initial states. Episodes of all rows are spread over worker processes or Ray
tasks (`runners.backend.Backend`); the results do not depend on which.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from mbrl_tools.agents.builder import PlannerSpec, validate_policy_spec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.episode import Episode
from mbrl_tools.planners.config import PARAMETERS
from mbrl_tools.runners.backend import Backend
from mbrl_tools.runners.episode import EpisodeJob, cached_task, run_episode

SWEEPABLE = ("model", "proposal") + PARAMETERS


@dataclass(frozen=True)
class Row:
    label: str
    spec: PlannerSpec

    def describe(self) -> dict[str, Any]:
        return {"label": self.label, "policy_spec": str(self.spec), **self.spec.describe()}


def _label(spec: PlannerSpec) -> str:
    model = "-" if spec.planner == "none" else ("ground truth" if spec.model == "ground-truth" else "learned model")
    proposal = "Gaussian proposal" if spec.proposal.startswith("gaussian:") else "pre-trained proposal"
    return f"{proposal} alone" if spec.planner == "none" else f"{model} + {spec.planner.upper()}, {proposal}"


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


def table_rows(base: PlannerSpec, model: str, proposal: str, gaussian: str,
               sweeps: dict[str, Sequence[Any]] | None = None) -> list[Row]:
    """The paper's Table 1: {Gaussian, pre-trained} proposal x {alone, GT/learned x CEM/SMC}."""
    if model == "ground-truth" or proposal.startswith("gaussian:"):
        raise MbrlError("--table needs a learned --model CKPT and a pre-trained --proposal CKPT")
    sweeps = {k: v for k, v in (sweeps or {}).items() if k not in ("planner", "model", "proposal")}
    rows: list[Row] = []
    for prop in (gaussian, proposal):
        rows += sweep_rows(base.with_(planner="none", proposal=prop), {})
        for mdl in ("ground-truth", model):
            for planner in ("cem", "smc"):
                rows += sweep_rows(base.with_(planner=planner, model=mdl, proposal=prop), sweeps)
    return rows


def _stats(values: list[float]) -> dict[str, float | None]:
    n = len(values)
    mean = float(np.mean(values)) if n else None
    stderr = float(np.std(values, ddof=1) / math.sqrt(n)) if n > 1 else None
    return {"mean": mean, "stderr": stderr}


def evaluate(task_name: str, rows: Sequence[Row], episodes: int, *, seed: int = 0, workers: int | None = 1,
             task_config: dict[str, Any] | None = None,
             on_episode: Callable[[int, Episode], None] | None = None, ray: str | None = None,
             actor_cpus: float | None = None) -> dict[str, Any]:
    """Run `episodes` episodes of every row; returns the results document (JSON-able).

    `workers`, `ray` and `actor_cpus` choose the backend (`runners.backend.Backend`).
    """
    if episodes < 1:
        raise MbrlError(f"--episodes must be at least 1, got {episodes}")
    backend = Backend(workers, ray, actor_cpus)
    if not rows:
        raise MbrlError("nothing to evaluate")
    task_config = dict(task_config or {})
    task = cached_task(task_name, task_config)
    for row in rows:  # fail before any work on a checkpoint that does not fit
        if row.spec.planner == "none" or row.spec.model != "ground-truth":
            validate_policy_spec(str(row.spec), task)
    jobs = [EpisodeJob(task_name, task_config, str(row.spec), seed, i) for row in rows for i in range(episodes)]
    row_of = {str(row.spec): r for r, row in enumerate(rows)}
    per_row: list[list[dict[str, Any]]] = [[] for _ in rows]
    for job, episode in backend.map(run_episode, jobs):
        r = row_of[job.policy_spec]
        record = {"episode": episode.index, "seed": episode.seed, "return": episode.episode_return,
                  "length": episode.length, "terminated": episode.terminated, **episode.info}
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
            "planning_ms_per_action": _stats([rec.get("planning_ms_per_action", 0.0) for rec in records]),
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
    return {"task": task_name, "task_spec": task.spec.to_json(), "episodes_per_row": episodes,
            "seed": seed, "rows": results, "best_row": overall}


def _pm(stats: dict[str, float | None], digits: int = 1) -> str:
    if stats["mean"] is None:
        return "-"
    if stats["stderr"] is None:
        return f"{stats['mean']:.{digits}f}"
    return f"{stats['mean']:.{digits}f} ± {stats['stderr']:.{digits}f}"


def _params(res: dict[str, Any]) -> str:
    if res["planner"] == "none":
        return "-"
    keys = ["samples", "horizon"] + (["temperature"] if res["planner"] == "smc" else ["iterations", "elite", "sigma"])
    keys += ["discount"] if res.get("discount", 1.0) != 1.0 else []
    names = {"samples": "S", "horizon": "H", "temperature": "τ", "iterations": "I", "elite": "E", "sigma": "σ",
             "discount": "γ"}
    return " ".join(f"{names[k]}={res[k]:g}" for k in keys)


def to_markdown(results: dict[str, Any], best_only: bool = False) -> str:
    """The results as a Markdown table: mean ± standard error over episodes."""
    rows = [r for r in results["rows"] if r["best_of_label"]] if best_only else results["rows"]
    gttp = any("targets_reached" in r for r in rows)
    header = ["row", "parameters", "return", "episode length"] + (["targets reached"] if gttp else []) + ["ms / action"]
    lines = [f"**{results['task']}**: mean ± standard error over {results['episodes_per_row']} episodes per row"
             + (" (best parameters per row)" if best_only else ""), "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for i, r in enumerate(results["rows"]):
        if r not in rows:
            continue
        mark = " **(best)**" if i == results["best_row"] else ""
        cells = [r["label"] + mark, _params(r), _pm(r["return"]), _pm(r["length"], 0)]
        if gttp:
            cells.append(_pm(r.get("targets_reached", {"mean": None, "stderr": None}), 2))
        cells.append(_pm(r["planning_ms_per_action"], 1))
        lines.append("| " + " | ".join(cells) + " |")
    notes = [f"- {r['label']} ({_params(r)}): {r['nonfinite_particles']} non-finite particle(s); the planner "
             f"fell back to the proposal at {r.get('planner_fallbacks', 0)} step(s)"
             for r in rows if r.get("nonfinite_particles") or r.get("planner_fallbacks")]
    if notes:
        lines += ["", "**Warning**: non-finite predictions (the model diverged); these returns are not the "
                  "planner's:"] + notes
    return "\n".join(lines) + "\n"
