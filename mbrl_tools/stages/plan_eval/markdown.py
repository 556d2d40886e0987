"""`to_markdown`: a results document as results.md's table, mean ± standard error over episodes.

One line per row (or per label, `best_only`: the best parameters of a sweep), with the
parameters that matter in the symbols their planner declares, the near-optimal row on top
when the results have one, and a warning under the table for rows whose model diverged
(their returns are the proposal's fallback, not the planner's). Where the rows plan with more than
one learned model, each learned row names its model (the file's name, or its path where two
files share a name), since rows of one label are then a sweep over models.
"""

from __future__ import annotations

from pathlib import PurePath
from typing import Any

from mbrl_tools.planners import registry
from mbrl_tools.planners.budget import describe_budget
from mbrl_tools.planners.config import PARAMETERS, PlannerConfig, table_parameters
from mbrl_tools.stages.plan_eval.near_optimal import NO_AGENT


def _pm(stats: dict[str, Any], digits: int = 1) -> str:
    if stats.get("nonfinite"):
        return f"not finite ({stats['nonfinite']} episodes)"
    if stats["mean"] is None:
        return "-"
    if stats["stderr"] is None:
        return f"{stats['mean']:.{digits}f}"
    return f"{stats['mean']:.{digits}f} ± {stats['stderr']:.{digits}f}"


def _learned_model(res: dict[str, Any]) -> str | None:
    """The learned model file a row plans with (None: the simulator, or no model)."""
    model = res.get("model")
    if model in (None, "ground-truth") or not registry.entry(res["planner"]).uses_model:
        return None
    return str(model)


def model_names(rows: list[dict[str, Any]]) -> dict[str, str]:
    """Each learned model's name in the table where rows plan with more than one ({}: one or
    none, the table then needs no name): the file's name, or its path where names repeat."""
    models = sorted({m for m in map(_learned_model, rows) if m is not None})
    if len(models) < 2:
        return {}
    names = [PurePath(m).name for m in models]
    unique = len(set(names)) == len(names)
    return {m: (n if unique else m) for m, n in zip(models, names)}


def _params(res: dict[str, Any], models: dict[str, str] | None = None) -> str:
    """The row's parameters that matter (`PlannerConfig.keys`, shown with the symbols their
    planner declares: `planners.config.table_parameters`), the Gaussian proposal's std, and
    the learned model's name where `models` (`model_names`) names it."""
    config = PlannerConfig(**{k: res[k] for k in PARAMETERS if k in res})
    parts = table_parameters(config)
    model = _learned_model(res)
    if models and model in models:
        parts.insert(0, f"model={models[model]}")
    if res.get("proposal", "").startswith("gaussian:"):
        parts.append(f"std={float(res['proposal'].partition(':')[2]):g}")
    simulator = registry.entry(res["planner"]).uses_model and res.get("model") == "ground-truth"
    if simulator and res.get("reward", "task") != "task":
        parts.append(f"{res['reward']} reward")
    return " ".join(parts) or "-"


def _near_optimal_lines(near: dict[str, Any], cells: int, gttp: bool) -> list[str]:
    """The agent's policy on the table's episodes where it was run there (its numbers are then on
    the rows' scale), else its own last evaluation (over its own episode length)."""
    blanks = ["-"] * (cells - 3)
    if not near["agents"]:
        return ["| near-optimal | " + " | ".join([near["text"] or NO_AGENT, "-"] + blanks) + " |"]
    lines = []
    for agent in near["agents"]:
        own = f"last evaluation at {agent['env_steps']} env steps"
        here = agent.get("these_episodes") or {}
        if "return" in here:
            where = (
                f"agent {agent['run']}, its policy at {agent.get('policy_env_steps', '?')} env steps "
                f"on these episodes ({own}: {_pm(agent['return'])} over "
                f"{agent.get('episode_steps') or '?'}-step episodes)"
            )
            row = [where, _pm(here["return"]), _pm(here["length"], 0)]
            if gttp:
                row.append(_pm(here.get("targets_reached", {"mean": None, "stderr": None}), 2))
            lines.append("| near-optimal | " + " | ".join(row + ["-"]) + " |")
            continue
        where = f"agent {agent['run']}, {own}"
        if "error" in here:
            where += f" (its policy could not run these episodes: {here['error']})"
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
    models = model_names(results["rows"])
    lines = [title, "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    if results.get("near_optimal") is not None:
        lines += _near_optimal_lines(results["near_optimal"], len(header), gttp)
    for i, r in enumerate(results["rows"]):
        if r not in rows:
            continue
        mark = " **(best)**" if i == results["best_row"] else ""
        cells = [r["label"] + mark, _params(r, models), _pm(r["return"]), _pm(r["length"], 0)]
        if gttp:
            cells.append(_pm(r.get("targets_reached", {"mean": None, "stderr": None}), 2))
        cells.append(_pm(r["planning_ms_per_action"], 1))
        lines.append("| " + " | ".join(cells) + " |")
    notes = [
        f"- {r['label']} ({_params(r, models)}): {r['nonfinite_particles']} non-finite particle(s); the planner "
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
    nonfinite = [
        f"- {r['label']} ({_params(r, models)}): {r['return']['nonfinite']} of {r['episodes']} episode "
        "returns"
        for r in rows
        if r["return"].get("nonfinite")
    ]
    if nonfinite:
        lines += [
            "",
            "**Warning**: returns that are not finite (NaN or inf); these rows have no mean and "
            "rank last:",
        ] + nonfinite
    runs: dict[tuple, int] = {}
    for r in rows:
        if r.get("reused"):
            extended = r["reused"].get("episodes")
            made = (r["reused"].get("created"), r["reused"].get("code_version"), extended)
            runs[made] = runs.get(made, 0) + 1
    if runs:
        made = "; ".join(
            f"{n} made {when} (code {code})"
            + (f", their first {first} episodes (the rest run later)" if first else "")
            for (when, code, first), n in runs.items()
        )
        lines += ["", f"Rows kept from earlier runs (`--resume`): {made}."]
    return "\n".join(lines) + "\n"


def results_markdown(results: dict[str, Any]) -> str:
    """results.md: the table, and where several rows share a label (a sweep), the table of each
    label's best row after it."""
    text = to_markdown(results)
    if len({r["label"] for r in results["rows"]}) < len(results["rows"]):
        text += "\n" + to_markdown(results, best_only=True)
    return text
