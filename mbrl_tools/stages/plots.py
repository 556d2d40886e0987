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

Matplotlib is the optional `[plot]` extra. The figure background is a light grey and
each panel white, so panels stand apart for the eye (and for tests counting them).
PNG files carry the panel count and the metadata as text chunks; every output has a
sidecar `F.json` with its parents (`outputs.py`).
"""

from __future__ import annotations

import json
import math
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from mbrl_tools.core.artifacts import make_metadata, parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import default_value_bootstrap
from mbrl_tools.core.outputs import atomic_output, require, write_sidecar
from mbrl_tools.planners import registry
from mbrl_tools.planners.budget import describe_budget
from mbrl_tools.planners.config import parameter_field
from mbrl_tools.runs.metrics import read_metrics

FIGURE_BACKGROUND = "#ececec"
PANEL_WIDTH, PANEL_HEIGHT = 5.0, 3.6
MAX_COLUMNS = 3
ACTOR_STYLE, POLICY_STYLE = "-", "--"


# -- inputs ------------------------------------------------------------------------------


@dataclass
class Run:
    """One finetune/transfer run directory: its run.json and its metrics.jsonl curves."""

    path: Path
    meta: dict[str, Any]
    actor: np.ndarray  # [n, 2] env_steps, episode return (behaviour episodes)
    policy: np.ndarray  # [m, 2] env_steps, evaluated return of the policy mean
    nonfinite: int = 0  # records whose return was null/NaN (left out, counted)
    spread: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 3))
    )  # [k, 3] env_steps, std mean, std min
    targets: np.ndarray = field(
        default_factory=lambda: np.zeros((0, 2))
    )  # [n, 2] env_steps, GTTP targets reached

    @property
    def task(self) -> str:
        return str(self.meta.get("task", "?"))

    @property
    def variant(self) -> str:
        """The run's variant; a transfer run's also names its mode and proposal transfer (one colour each)."""
        variant = str(self.meta.get("variant", "?"))
        config = self.meta.get("config")
        if (
            isinstance(config, dict)
            and variant.startswith("mpc")
            and isinstance(config.get("value_bootstrap"), bool)
        ):
            if config["value_bootstrap"] != default_value_bootstrap(str(self.meta.get("task", ""))):
                # the planner's value bootstrap differs from the task's default (--[no-]value-bootstrap)
                variant += " +value" if config["value_bootstrap"] else " no-value"
        transfer = self.meta.get("transfer")
        if isinstance(transfer, dict):
            variant = str(transfer.get("variant") or variant)
            if transfer.get("mode"):
                variant += f" +{transfer['mode']}"
            if transfer.get("proposal"):
                variant += " +proposal"
        return variant

    @property
    def seed(self) -> Any:
        return self.meta.get("seed")


def _number(value: Any) -> float:
    return float("nan") if value is None else float(value)


def load_run(path: str | Path, max_env_steps: int | None = None) -> Run:
    """Read a run directory; refuse one without run.json / metrics.jsonl, or a bad line.
    `max_env_steps`: keep only the records at or before that many env steps (to compare
    runs of different lengths at equal env steps)."""
    path = Path(path)
    run_json, metrics = path / "run.json", path / "metrics.jsonl"
    for p in (run_json, metrics):
        if not p.is_file():
            raise MbrlError(f"{path}: not a run directory (no {p.name})")
    try:
        meta = json.loads(run_json.read_text())
    except json.JSONDecodeError as exc:
        raise MbrlError(f"{run_json}: not valid JSON ({exc.msg})") from None
    actor, policy, spread, reached, nonfinite = [], [], [], [], 0
    for record in read_metrics(metrics):  # a run still writing may leave half a last line: skipped
        kind = record.get("kind")
        try:
            if kind == "episode":
                point = (_number(record["env_steps"]), _number(record["return"]))
                target = actor
                if record.get("targets_reached") is not None and (
                    max_env_steps is None or point[0] <= max_env_steps
                ):
                    reached.append((point[0], _number(record["targets_reached"])))
            elif kind == "eval":
                point = (_number(record["env_steps"]), _number(record["return_mean"]))
                target = policy
                if record.get("policy_std_mean") is not None and (
                    max_env_steps is None or point[0] <= max_env_steps
                ):
                    spread.append(
                        (
                            point[0],
                            _number(record["policy_std_mean"]),
                            _number(record.get("policy_std_min")),
                        )
                    )
            else:
                continue
        except (KeyError, TypeError, ValueError) as exc:
            raise MbrlError(
                f"{metrics}: {kind} record at env step {record.get('env_steps')} without a numeric "
                f"{exc}"
            ) from None
        if max_env_steps is not None and point[0] > max_env_steps:
            continue
        if all(math.isfinite(v) for v in point):
            target.append(point)
        else:
            nonfinite += 1
    as_array = lambda pts: np.asarray(sorted(pts), dtype=np.float64).reshape(-1, 2)  # noqa: E731
    spread_array = np.asarray(sorted(spread), dtype=np.float64).reshape(-1, 3)
    return Run(
        path, meta, as_array(actor), as_array(policy), nonfinite, spread_array, as_array(reached)
    )


def input_kind(path: str | Path) -> str:
    """'run', 'plan-eval' or 'model-eval' for one `mbrl plot` input."""
    path = Path(path)
    if path.is_dir():
        if (path / "metrics.jsonl").is_file():
            return "run"
        if (path / "results.json").is_file():
            return "plan-eval"
        raise MbrlError(
            f"{path}: neither a run directory (metrics.jsonl) nor a plan-eval directory (results.json)"
        )
    doc = _read_json(path)
    if isinstance(doc, dict) and "rows" in doc and "best_row" in doc:
        return "plan-eval"
    if isinstance(doc, dict) and "models" in doc and "horizon" in doc:
        return "model-eval"
    raise MbrlError(f"{path}: not a plan-eval results file nor a model-eval --json report")


def _read_json(path: str | Path) -> Any:
    path = Path(path)
    if path.is_dir() and (path / "results.json").is_file():
        path = path / "results.json"
    if not path.is_file():
        raise MbrlError(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise MbrlError(f"{path}: not a JSON file") from None


def _json_path(path: str | Path) -> Path:
    path = Path(path)
    return path / "results.json" if path.is_dir() else path


# -- figure helpers ----------------------------------------------------------------------


def _pyplot():
    matplotlib = require("matplotlib", "plot", "mbrl plot")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _panels(n: int, width: float = PANEL_WIDTH, height: float = PANEL_HEIGHT):
    plt = _pyplot()
    cols = min(n, MAX_COLUMNS)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(width * cols, height * rows + 0.6),
        squeeze=False,
        facecolor=FIGURE_BACKGROUND,
    )
    flat = list(axes.ravel())
    for ax in flat[n:]:
        fig.delaxes(ax)
    for ax in flat[:n]:
        ax.set_facecolor("white")
        ax.grid(True, alpha=0.3)
    return fig, flat[:n]


def output_paths(out: str | Path) -> list[Path]:
    """F.png or F.svg as given; a path without one of these suffixes gets both."""
    out = Path(out)
    if out.suffix.lower() in (".png", ".svg"):
        return [out]
    if out.suffix:
        raise MbrlError(
            f"--out {out}: plots are written as .png or .svg (or give no suffix for both)"
        )
    return [out.with_suffix(".png"), out.with_suffix(".svg")]


def save_figure(
    fig: Any, paths: Sequence[Path], panels: int, metadata: dict[str, Any], bottom: float = 0.0
) -> list[Path]:
    """Write the figure to each path (PNG 120 dpi / SVG) with its sidecar; returns the paths.
    `bottom`: the figure fraction kept free below the panels (a legend under them)."""
    plt = _pyplot()
    fig.tight_layout(rect=(0.0, bottom, 1.0, 1.0))
    text = json.dumps(metadata, allow_nan=False)
    for path in paths:
        with atomic_output(path) as tmp:  # whole or not at all; a full disk: one line
            if path.suffix.lower() == ".png":
                info = {
                    "Title": metadata.get("title", ""),
                    "Software": "mbrl-tools",
                    "mbrl:panels": str(panels),
                    "mbrl:metadata": text,
                }
                fig.savefig(
                    tmp, format="png", dpi=120, metadata=info, facecolor=fig.get_facecolor()
                )
            else:
                fig.savefig(
                    tmp,
                    format="svg",
                    metadata={"Title": metadata.get("title", ""), "Description": text},
                    facecolor=fig.get_facecolor(),
                )
        write_sidecar(path, dict(metadata, file=str(path)))
    plt.close(fig)
    return list(paths)


def _metadata(
    plot: str,
    tasks: Sequence[str],
    parents: list[dict[str, Any]],
    panels: int,
    title: str,
    **extra: Any,
) -> dict[str, Any]:
    return make_metadata(
        "plot",
        ",".join(sorted(set(tasks))),
        {},
        parents=parents,
        plot=plot,
        panels=panels,
        title=title,
        **extra,
    )


# -- learning curves ---------------------------------------------------------------------

# More variants than this: the legend goes under the panels, in columns, instead of
# covering the curves of the first panel (transfer-compare's 8 rows).
LEGEND_INSIDE_MAX_VARIANTS = 2
LEGEND_COLUMN_WIDTH = 4.0  # inches per legend column under the panels
LEGEND_ROW_HEIGHT = 0.2  # inches per legend line at font size 8


def _legend(fig: Any, ax: Any, handles: list[Any], inside: bool, max_columns: int = 4) -> float:
    """The legend in panel `ax` (`inside`), or under the panels in as many columns as the
    figure is wide for; returns the figure fraction it needs at the bottom."""
    if inside:
        ax.legend(handles=handles, fontsize=8, loc="best", framealpha=0.85)
        return 0.0
    width, height = fig.get_size_inches()
    columns = max(2, min(max_columns, len(handles), int(width // LEGEND_COLUMN_WIDTH)))
    lines = math.ceil(len(handles) / columns)
    needed = LEGEND_ROW_HEIGHT * lines + 0.25
    fig.set_size_inches(width, height + needed)
    fig.legend(
        handles=handles,
        fontsize=8,
        loc="lower center",
        ncol=columns,
        frameon=False,
        bbox_to_anchor=(0.5, 0.0),
    )
    return needed / (height + needed)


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
    ax.set_title(f"{task}: policy std (solid: mean, dotted: min)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("std at the last learner batch")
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


# -- plan-eval bar chart -----------------------------------------------------------------


def _row_label(row: dict[str, Any], params: bool) -> str:
    """The row's label, with `params` its S, H and the temperature its planner's registry entry
    names (SMC's τ, MPPI's λ), in the planners' table symbols."""
    name = row.get("planner")
    if not params or name in registry.names(uses_model=False):  # the proposal alone
        return row["label"]
    temperature = (
        registry.entry(name).temperature if name in registry.names() else None
    )  # (older files' planners)
    keys = ("samples", "horizon") + ((temperature,) if temperature else ())
    return (
        row["label"]
        + " ("
        + " ".join(f"{parameter_field(k).metadata['symbol']}={row[k]:g}" for k in keys if k in row)
        + ")"
    )


GAUSSIAN_COLOUR, PRETRAINED_COLOUR, NEAR_OPTIMAL_COLOUR = "tab:orange", "tab:blue", "tab:green"


def near_optimal_label(agent: dict[str, Any], episode_steps: Any = None) -> str:
    """`near-optimal (RUN, eval at N env steps)` on two lines, plus the agent's episode length when it
    differs from the table's (its return is then over other episodes)."""
    text = f"near-optimal\n({Path(str(agent.get('run', '?'))).name}, eval at {agent.get('env_steps', '?')} env steps"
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
                    "return": agent["return"],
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
            (NEAR_OPTIMAL_COLOUR, "near-optimal: the agent's policy, last evaluation"),
        )
        if colour in drawn
    ]
    bottom = (
        _legend(fig, axes[0], handles, inside=False, max_columns=3) if handles else 0.0
    )  # under the panels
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


# -- model-eval error curves -------------------------------------------------------------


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


def model_records(path: Path) -> list[dict[str, Any]]:
    """The "model" records of a run's metrics.jsonl (a half-written last line is skipped)."""
    return list(read_metrics(path / "metrics.jsonl", kind="model"))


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
