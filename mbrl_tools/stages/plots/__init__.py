"""`mbrl plot`: learning curves, plan-eval bar charts and model-eval error curves.

Three kinds of input, told apart by their contents:

* run directories (`finetune` / `transfer`: `metrics.jsonl` + `run.json`): learning
  curves, one panel per task (the paper's figure layout), env steps on x, return on y;
  the actor (with planning when the variant plans; `episode` records) as solid lines and
  the amortized policy (its mean, no planning; `eval` records) as dashed lines; runs of
  one (task, variant) are seeds: mean ± standard error bands over seeds, on the env-step
  range that every seed covers (`split_policy`: the actor and the policy in two panels
  per task; `mbrl runs-table` and `mbrl transfer-compare` draw it so).
* `plan-eval` results files (`results.json`): Table 1 as horizontal bars with standard
  error bars, one panel per file, titled with the task and the planner budget, the
  near-optimal row (the agent's last evaluation; `--table`) on top when the file has one.
* `model-eval --json` reports: open-loop normalised MSE by horizon, one panel each for
  all groups, proprioception and (when there is one) the task observation.

Matplotlib is the optional `[plot]` extra. PNG files carry the panel count and the metadata
as text chunks; every output has a sidecar `F.json` with its parents (`outputs.py`).

The package, by role: `inputs.py` (the kinds of input, `Run` and `load_run`), `figure.py`
(panels, legends, writing the files), `curves.py` (learning curves), `bars.py` (plan-eval
bars), `model_error.py` (model errors of reports and of runs); `plot` below picks one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.plots.bars import (
    GAUSSIAN_COLOUR,
    NEAR_OPTIMAL_COLOUR,
    PRETRAINED_COLOUR,
    _row_label,
    near_optimal_label,
    results_bars,
)
from mbrl_tools.stages.plots.curves import (
    ACTOR_STYLE,
    POLICY_STYLE,
    learning_curves,
    seed_band,
    smooth,
)
from mbrl_tools.stages.plots.figure import (
    FIGURE_BACKGROUND,
    LEGEND_COLUMN_WIDTH,
    LEGEND_INSIDE_MAX_VARIANTS,
    LEGEND_ROW_HEIGHT,
    MAX_COLUMNS,
    PANEL_HEIGHT,
    PANEL_WIDTH,
    output_paths,
    save_figure,
)
from mbrl_tools.stages.plots.inputs import (
    Run,
    _json_path,
    _read_json,
    input_kind,
    load_run,
    model_records,
)
from mbrl_tools.stages.plots.model_error import (
    MODEL_ERROR_HORIZONS,
    model_eval_curves,
    run_model_error_curves,
)

__all__ = [
    "ACTOR_STYLE",
    "FIGURE_BACKGROUND",
    "GAUSSIAN_COLOUR",
    "LEGEND_COLUMN_WIDTH",
    "LEGEND_INSIDE_MAX_VARIANTS",
    "LEGEND_ROW_HEIGHT",
    "MAX_COLUMNS",
    "MODEL_ERROR_HORIZONS",
    "NEAR_OPTIMAL_COLOUR",
    "PANEL_HEIGHT",
    "PANEL_WIDTH",
    "POLICY_STYLE",
    "PRETRAINED_COLOUR",
    "Run",
    "_json_path",
    "_read_json",
    "_row_label",
    "input_kind",
    "learning_curves",
    "load_run",
    "model_eval_curves",
    "model_records",
    "near_optimal_label",
    "output_paths",
    "plot",
    "results_bars",
    "run_model_error_curves",
    "save_figure",
    "seed_band",
    "smooth",
]


def plot(
    inputs: Sequence[str | Path],
    out: str | Path,
    *,
    smooth_episodes: int = 10,
    title: str | None = None,
    model_error: bool = False,
) -> dict[str, Any]:
    """The plot that the inputs call for (all inputs must be of one kind); `model_error`:
    runs' learned-model errors instead of their returns."""
    if not inputs:
        raise MbrlError("give at least one run directory, results file or model-eval report")
    kinds = {input_kind(p) for p in inputs}
    if len(kinds) > 1:
        raise MbrlError(f"cannot mix inputs of kinds {', '.join(sorted(kinds))} in one plot")
    kind = kinds.pop()
    if model_error:
        if kind != "run":
            raise MbrlError("--model-error plots run directories (MPC finetune/transfer runs)")
        summary = run_model_error_curves(inputs, out, title=title)
        summary["kind"] = "model-error"
        return summary
    if kind == "run":
        summary = learning_curves(inputs, out, smooth_episodes=smooth_episodes, title=title)
    elif kind == "plan-eval":
        summary = results_bars(inputs, out, title=title)
    else:
        summary = model_eval_curves(inputs, out, title=title)
    summary["kind"] = kind
    return summary
