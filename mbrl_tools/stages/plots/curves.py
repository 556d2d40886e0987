"""Learning curves of run directories: one panel per task, one colour per variant, seeds as bands.

Env steps on x, return on y; the actor (with planning when the variant plans; `episode`
records) as solid lines, the amortized policy (its mean, no planning; `eval` records) as
dashed lines. Runs of one (task, variant) are seeds: mean ± standard error bands over the
env-step range every seed covers, and a seed that ran further drawn on, thin, past it.
`split_policy` draws the actor and the policy in two panels per task (`runs-table` and
`transfer-compare` draw it so); the policy's std gets its own panel where it is recorded.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mbrl_tools.core.artifacts import parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.plots.figure import (
    LEGEND_INSIDE_MAX_VARIANTS,
    _legend,
    _metadata,
    _panels,
    _pyplot,
    output_paths,
    save_figure,
)
from mbrl_tools.stages.plots.inputs import Run, load_run

ACTOR_STYLE, POLICY_STYLE = "-", "--"


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over `window` points (shorter at the start)."""
    if window <= 1 or len(y) == 0:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def seed_band(
    curves: Sequence[np.ndarray], points: int = 100
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Mean and standard error over seeds of [n, 2] curves, on the common env-step range.

    Each curve is linearly interpolated onto `points` env steps spanning the range that
    every seed covers; one seed gives its own curve and a zero band. None when the seeds
    share no range.
    """
    curves = [c for c in curves if len(c)]
    if not curves:
        return None
    if len(curves) == 1:
        c = curves[0]
        return c[:, 0], c[:, 1], np.zeros(len(c))
    lo = max(c[0, 0] for c in curves)
    hi = min(c[-1, 0] for c in curves)
    if hi < lo:
        return None
    grid = np.linspace(lo, hi, points) if hi > lo else np.array([lo])
    values = np.stack([np.interp(grid, c[:, 0], c[:, 1]) for c in curves])
    return grid, values.mean(0), values.std(0, ddof=1) / math.sqrt(len(curves))


def _std_panel(
    ax: Any, task: str, runs: Sequence[Run], variants: Sequence[str], colours: dict[str, Any]
) -> None:
    """The policy's std over env steps (mean over seeds of the batch mean; dotted: of the batch minimum)."""
    for variant in variants:
        group = [r for r in runs if r.variant == variant and len(r.spread) > 0]
        for column, style in ((1, ACTOR_STYLE), (2, ":")):
            band = seed_band([r.spread[:, [0, column]] for r in group])
            if band is not None:
                x, mean, _ = band
                ax.plot(
                    x, mean, style, color=colours[variant], linewidth=1.8 if column == 1 else 1.2
                )
    ax.set_title(f"{task}: policy std")  # (a longer title ran past a two-panel figure's edge)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("std at the last learner batch\n(solid: mean, dotted: min)")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))


def learning_curves(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    *,
    smooth_episodes: int = 10,
    title: str | None = None,
    split_policy: bool = False,
    max_env_steps: int | None = None,
    labels: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Plot runs grouped by task (panels) and variant (colours); returns a summary.

    `split_policy`: two panels per task, the actor's curves and the amortized policy's
    (for many variants, where one panel of both would be hard to read). `labels`: a variant's
    legend text (default: the variant), e.g. with its seed count.
    """
    if not run_dirs:
        raise MbrlError("no run directories to plot")
    runs = [load_run(p, max_env_steps) for p in run_dirs]
    tasks = sorted({r.task for r in runs})
    variants = sorted({r.variant for r in runs})
    curves_of = ("actor", "policy") if split_policy else (None,)
    panels = [(task, which) for task in tasks for which in curves_of]
    # the policy's std beside the returns, where the runs' evaluations record it
    panels += [
        (task, "std") for task in tasks if any(len(r.spread) for r in runs if r.task == task)
    ]
    fig, axes = _panels(len(panels))
    plt = _pyplot()
    colours = {v: plt.get_cmap("tab10")(i % 10) for i, v in enumerate(variants)}
    summary: dict[str, Any] = {
        "tasks": tasks,
        "variants": variants,
        "groups": [],
        "nonfinite_records": sum(r.nonfinite for r in runs),
    }
    tails = False
    for ax, (task, which) in zip(axes, panels):
        if which == "std":
            _std_panel(ax, task, [r for r in runs if r.task == task], variants, colours)
            continue
        for variant in variants:
            group = [r for r in runs if r.task == task and r.variant == variant]
            if not group:
                continue
            actor = [
                np.column_stack([r.actor[:, 0], smooth(r.actor[:, 1], smooth_episodes)])
                for r in group
            ]
            for name, curves, style in (
                ("actor", actor, ACTOR_STYLE),
                ("policy", [r.policy for r in group], POLICY_STYLE),
            ):
                if which is not None and name != which:
                    continue
                band = seed_band(curves)
                if band is None:
                    continue
                x, mean, err = band
                ax.plot(x, mean, style, color=colours[variant], linewidth=1.8)
                if len(group) > 1:
                    ax.fill_between(
                        x, mean - err, mean + err, color=colours[variant], alpha=0.2, linewidth=0
                    )
                    for c in curves:  # a seed that ran past the common range: its own curve, thin
                        tail = c[c[:, 0] >= x[-1]] if len(c) else c
                        if len(tail) > 1:
                            ax.plot(
                                tail[:, 0],
                                tail[:, 1],
                                style,
                                color=colours[variant],
                                linewidth=0.8,
                                alpha=0.6,
                            )
                            tails = True
            if which != "policy":
                ends = [float(r.actor[-1, 0]) for r in group if len(r.actor)]
                summary["groups"].append(
                    {
                        "task": task,
                        "variant": variant,
                        "seeds": [r.seed for r in group],
                        "runs": [str(r.path) for r in group],
                        "mean_to_env_steps": min(ends) if ends else None,
                        "longest_env_steps": max(ends) if ends else None,
                    }
                )
        ax.set_title(
            {None: task, "actor": f"{task}: actor", "policy": f"{task}: amortized policy"}[which]
        )
        ax.set_xlabel("environment steps")
        ax.set_ylabel("episode return")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    seeds = {len(g["seeds"]) for g in summary["groups"]}
    handles = [
        plt.Line2D([], [], color=colours[v], linewidth=3, label=(labels or {}).get(v, v))
        for v in variants
    ]
    handles += [
        plt.Line2D(
            [], [], color="black", linestyle=ACTOR_STYLE, label="actor (behaviour episodes)"
        ),
        plt.Line2D(
            [],
            [],
            color="black",
            linestyle=POLICY_STYLE,
            label="amortized policy (mean, no planning)",
        ),
    ]
    if tails:
        handles.append(
            plt.Line2D(
                [],
                [],
                color="black",
                linewidth=0.8,
                alpha=0.6,
                label="thin: one seed beyond the range all seeds reached",
            )
        )
    bottom = _legend(fig, axes[0], handles, inside=len(variants) <= LEGEND_INSIDE_MAX_VARIANTS)
    n_text = f"{min(seeds)}–{max(seeds)}" if len(seeds) > 1 else str(seeds.pop())
    title = title or f"Learning curves: mean ± standard error over {n_text} seed(s)"
    fig.suptitle(title)
    parents = []
    for r in runs:
        parents += [
            parent_record(r.path / "run.json", "run"),
            parent_record(r.path / "metrics.jsonl", "metrics"),
        ]
    metadata = _metadata(
        "learning-curves",
        tasks,
        parents,
        len(panels),
        title,
        smooth_episodes=smooth_episodes,
        groups=summary["groups"],
        nonfinite_records=summary["nonfinite_records"],
        split_policy=split_policy,
    )
    summary["files"] = [
        str(p) for p in save_figure(fig, output_paths(out), len(panels), metadata, bottom)
    ]
    summary["panels"] = len(panels)
    return summary
