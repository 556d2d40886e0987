"""Model errors: `model-eval --json` reports by prediction horizon, and MPC runs' model records over env steps.

`model_eval_curves`: the open-loop normalised MSE by horizon of each model in the reports,
one panel each for all groups, proprioception and (when there is one) the task
observation. `run_model_error_curves`: how a run's learned model did while it learned (the
"model" records of metrics.jsonl), one panel per horizon, against the next held-out actor
episode and, where the run has one, a fixed held-out set.
"""

from __future__ import annotations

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
from mbrl_tools.stages.plots.inputs import _number, _read_json, load_run, model_records


def model_eval_curves(
    report_files: Sequence[str | Path], out: str | Path, *, title: str | None = None
) -> dict[str, Any]:
    """Normalised MSE by horizon of each model in `model-eval --json` reports."""
    if not report_files:
        raise MbrlError("no model-eval reports to plot")
    reports = [_read_json(p) for p in report_files]
    keys = [("nmse", "all observation groups"), ("nmse_proprio", "proprioception")]
    if any(r.get("nmse_task") for rep in reports for r in rep["models"].values()):
        keys.append(("nmse_task", "task observation"))
    fig, axes = _panels(len(keys))
    plt = _pyplot()
    styles = ["-", "--", ":", "-."]
    names = sorted({n for rep in reports for n in rep["models"]})
    colours = {n: plt.get_cmap("tab10")(i % 10) for i, n in enumerate(names)}
    for ax, (key, label) in zip(axes, keys):
        for i, rep in enumerate(reports):
            for name, res in rep["models"].items():
                values = np.array([_number(v) for v in res.get(key) or []])
                if not len(values):
                    continue
                tag = f"{name}" + (f" [{Path(report_files[i]).stem}]" if len(reports) > 1 else "")
                ax.plot(
                    np.arange(1, len(values) + 1),
                    values,
                    styles[i % 4],
                    color=colours[name],
                    label=tag,
                )
        ax.set_yscale("log")
        ax.set_title(label)
        ax.set_xlabel("prediction horizon (control steps)")
        ax.set_ylabel("normalised MSE (1 = data mean)")
    axes[0].legend(fontsize=8, loc="best")
    tasks = [rep.get("task", "?") for rep in reports]
    title = title or f"Open-loop model error by horizon: {', '.join(sorted(set(tasks)))}"
    fig.suptitle(title)
    parents = [parent_record(p, "model-eval report") for p in report_files]
    metadata = _metadata("model-eval", tasks, parents, len(keys), title)
    files = save_figure(fig, output_paths(out), len(keys), metadata)
    return {"tasks": tasks, "panels": len(keys), "files": [str(p) for p in files]}


MODEL_ERROR_HORIZONS = (1, 5, 10)


def run_model_error_curves(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    *,
    title: str | None = None,
    max_env_steps: int | None = None,
) -> dict[str, Any]:
    """The MPC runs' learned-model open-loop errors against env steps: one panel per horizon
    (1/5/10), one colour per run; solid = the next, held-out actor episode (it follows the
    actor, so it also tracks how hard the states got), dashed = the fixed held-out set of
    --model-eval-data where the run has one (whether the model got better)."""
    runs = [load_run(p, max_env_steps) for p in run_dirs]
    records = {
        str(r.path): [
            m
            for m in model_records(r.path)
            if max_env_steps is None or _number(m.get("env_steps")) <= max_env_steps
        ]
        for r in runs
    }
    missing = [str(r.path) for r in runs if not records[str(r.path)]]
    if missing:
        raise MbrlError(f"{missing[0]}: no model records (not an MPC run, or no model yet)")
    fig, axes = _panels(len(MODEL_ERROR_HORIZONS))
    plt = _pyplot()
    labels = [f"{r.task} {r.variant} s{r.seed}" for r in runs]
    colours = {lab: plt.get_cmap("tab10")(i % 10) for i, lab in enumerate(labels)}
    fixed_any = False
    for ax, h in zip(axes, MODEL_ERROR_HORIZONS):
        for r, label in zip(runs, labels):
            rows = records[str(r.path)]
            x = np.array([_number(m["env_steps"]) for m in rows])
            for key, style in ((f"model_error_h{h}", "-"), (f"fixed_model_error_h{h}", "--")):
                y = np.array([_number(m.get(key, float("nan"))) for m in rows])
                ok = np.isfinite(y)
                if ok.any():
                    ax.plot(x[ok], y[ok], style, color=colours[label], linewidth=1.5)
                    fixed_any |= key.startswith("fixed")
        ax.set_yscale("log")
        ax.set_title(f"model error, horizon {h}")
        ax.set_xlabel("environment steps")
        ax.set_ylabel("loss-normalised squared error")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
    handles = [plt.Line2D([], [], color=colours[lab], linewidth=3, label=lab) for lab in labels]
    handles.append(
        plt.Line2D([], [], color="black", linestyle="-", label="next actor episode (held out)")
    )
    if fixed_any:
        handles.append(
            plt.Line2D(
                [],
                [],
                color="black",
                linestyle="--",
                label="fixed held-out set (--model-eval-data)",
            )
        )
    bottom = _legend(fig, axes[0], handles, inside=len(labels) <= LEGEND_INSIDE_MAX_VARIANTS)
    title = title or "Learned model's open-loop error during the runs"
    fig.suptitle(title)
    parents = []
    for r in runs:
        parents += [
            parent_record(r.path / "run.json", "run"),
            parent_record(r.path / "metrics.jsonl", "metrics"),
        ]
    tasks = sorted({r.task for r in runs})
    panels = len(MODEL_ERROR_HORIZONS)
    metadata = _metadata("model-error", tasks, parents, panels, title, fixed_held_out=fixed_any)
    files = save_figure(fig, output_paths(out), panels, metadata, bottom)
    return {
        "tasks": tasks,
        "panels": panels,
        "files": [str(p) for p in files],
        "fixed_held_out": fixed_any,
    }
