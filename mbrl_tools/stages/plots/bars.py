"""Plan-eval results as bars: each file's Table 1 rows with standard-error bars, one panel per file.

Each panel is titled with the task and the planner budget; the near-optimal row (the
agent's policy on the table's own episodes where plan-eval ran it there, else its last
evaluation, `plan-eval --table`) is on top when the file has one, shown as "n/a" when the
lineage holds no agent. Bars are coloured by proposal (Gaussian or
pre-trained), and a sweep's rows are labelled with their parameters in the planners' own
table symbols (SMC's τ, MPPI's λ).
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mbrl_tools.core.artifacts import parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.planners import registry
from mbrl_tools.planners.budget import describe_budget
from mbrl_tools.planners.config import parameter_field
from mbrl_tools.stages.plots.figure import (
    _legend,
    _metadata,
    _panels,
    _pyplot,
    output_paths,
    save_figure,
)
from mbrl_tools.stages.plots.inputs import _json_path, _number, _read_json


def _row_label(row: dict[str, Any], params: bool) -> str:
    """The row's label, with `params` its S, H and the temperature its planner's registry entry
    names (SMC's τ, MPPI's λ), in the planners' table symbols."""
    name = row.get("planner")
    if not params or name in registry.names(uses_model=False):  # the proposal alone
        return row["label"]
    # (a planner an older file names may no longer be registered)
    temperature = registry.entry(name).temperature if name in registry.names() else None
    keys = ("samples", "horizon") + ((temperature,) if temperature else ())
    return (
        row["label"]
        + " ("
        + " ".join(f"{parameter_field(k).metadata['symbol']}={row[k]:g}" for k in keys if k in row)
        + ")"
    )


GAUSSIAN_COLOUR, PRETRAINED_COLOUR, NEAR_OPTIMAL_COLOUR = "tab:orange", "tab:blue", "tab:green"


def near_optimal_label(agent: dict[str, Any], episode_steps: Any = None) -> str:
    """`near-optimal (RUN, eval at N env steps)` on two lines; `on these episodes` when the bar is
    the agent's policy on the table's own episodes, else the agent's episode length when it
    differs from the table's (its return is then over other episodes)."""
    name = Path(str(agent.get("run", "?"))).name
    if "return" in (agent.get("these_episodes") or {}):
        steps = agent.get("policy_env_steps", "?")
        return f"near-optimal\n({name}, policy at {steps} env steps,\non these episodes)"
    text = f"near-optimal\n({name}, eval at {agent.get('env_steps', '?')} env steps"
    if agent.get("episode_steps") and agent.get("episode_steps") != episode_steps:
        text += f",\n{agent['episode_steps']}-step episodes"
    return text + ")"


def _bars(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """A results file's bars, top to bottom: the near-optimal row(s) when the file has one
    (`plan-eval --table`; "n/a" without an agent in the lineage), then the planner rows."""
    bars: list[dict[str, Any]] = []
    near = doc.get("near_optimal")
    if isinstance(near, dict):
        for agent in near.get("agents") or []:
            bars.append(
                {
                    "label": near_optimal_label(agent, doc.get("episode_steps")),
                    "return": (agent.get("these_episodes") or {}).get("return", agent["return"]),
                    "colour": NEAR_OPTIMAL_COLOUR,
                }
            )
        if not near.get("agents"):
            bars.append(
                {
                    "label": "near-optimal",
                    "return": {"mean": None},
                    "colour": NEAR_OPTIMAL_COLOUR,
                    "missing": str(near.get("text") or "n/a"),
                }
            )
    rows = doc["rows"]
    sweep = len({r["label"] for r in rows}) < len(rows)
    for r in rows:
        gaussian = str(r.get("proposal", "")).startswith("gaussian:")
        bars.append(
            {
                "label": _row_label(r, sweep),
                "return": r["return"],
                "colour": GAUSSIAN_COLOUR if gaussian else PRETRAINED_COLOUR,
            }
        )
    return bars


def results_bars(
    results_files: Sequence[str | Path], out: str | Path, *, title: str | None = None
) -> dict[str, Any]:
    """Table 1 of each plan-eval results file as bars with standard-error bars."""
    if not results_files:
        raise MbrlError("no results files to plot")
    docs = [_read_json(p) for p in results_files]
    bars_of = [_bars(d) for d in docs]
    heights = [max(len(b), 1) for b in bars_of]
    fig, axes = _panels(len(docs), width=7.5, height=1.1 + 0.38 * max(heights))
    plt = _pyplot()
    for ax, doc, bars in zip(axes, docs, bars_of):
        means = np.array([_number(b["return"].get("mean")) for b in bars])
        errs = np.array([_number(b["return"].get("stderr")) for b in bars])
        errs = np.where(np.isfinite(errs), errs, 0.0)
        y = np.arange(len(bars))[::-1]
        ax.barh(
            y,
            np.nan_to_num(means),
            xerr=errs,
            color=[b["colour"] for b in bars],
            capsize=3,
            alpha=0.85,
        )
        for yi, m, b in zip(y, means, bars):
            if not math.isfinite(m):
                ax.text(0, yi, " " + b.get("missing", "no finite return"), va="center", fontsize=8)
        ax.set_yticks(y, [b["label"] for b in bars], fontsize=8)
        ax.axvline(0, color="black", linewidth=0.8)
        budget = (
            textwrap.wrap(f"budget {describe_budget(doc['budget'])}", 44)
            if doc.get("budget")
            else []
        )
        ax.set_title("\n".join([doc.get("task", "?"), *budget]), fontsize=10)
        ax.set_xlabel(
            f"episode return (mean ± s.e., {doc.get('episodes_per_row', '?')} episodes per row)"
        )
        ax.grid(True, axis="x", alpha=0.3)
        ax.grid(False, axis="y")
    # the legend names only what is drawn: a colour with no finite bar (a near-optimal row that is
    # "n/a", every Gaussian row NaN) gets no entry
    drawn = {
        b["colour"]
        for bars in bars_of
        for b in bars
        if math.isfinite(_number(b["return"].get("mean")))
    }
    handles = [
        plt.Rectangle((0, 0), 1, 1, color=colour, label=label)
        for colour, label in (
            (GAUSSIAN_COLOUR, "Gaussian proposal"),
            (PRETRAINED_COLOUR, "pre-trained proposal"),
            (NEAR_OPTIMAL_COLOUR, "near-optimal: the agent's policy (its bar's label says where)"),
        )
        if colour in drawn
    ]
    # under the panels
    bottom = _legend(fig, axes[0], handles, inside=False, max_columns=3) if handles else 0.0
    tasks = [d.get("task", "?") for d in docs]
    title = title or "Planner evaluation (the paper's Table 1)"
    fig.suptitle(title)
    parents = [parent_record(_json_path(p), "plan-eval results") for p in results_files]
    metadata = _metadata(
        "plan-eval",
        tasks,
        parents,
        len(docs),
        title,
        budgets=[describe_budget(d["budget"]) if d.get("budget") else None for d in docs],
        near_optimal=[d.get("near_optimal") is not None for d in docs],
    )
    files = save_figure(fig, output_paths(out), len(docs), metadata, bottom)
    return {"tasks": tasks, "panels": len(docs), "files": [str(p) for p in files]}
