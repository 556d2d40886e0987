"""`mbrl plot`: learning curves, plan-eval bar charts, model-eval error curves (PNG / SVG)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mbrl_tools.core.outputs import check_not_inputs, check_out
from mbrl_tools.stages.plots import output_paths, plot as make_plot


def plot(
    inputs: list[Path] = typer.Argument(
        ...,
        help="Run directories (finetune/transfer: metrics.jsonl + run.json), "
        "plan-eval results files or directories, or model-eval --json reports; "
        "all of one kind.",
    ),
    out: Path = typer.Option(
        ...,
        "--out",
        help="F.png or F.svg; a path without suffix writes both. "
        "A sidecar F.png.json records the inputs (with sha256) and the command.",
    ),
    smooth: int = typer.Option(
        10,
        "--smooth",
        help="Learning curves: moving average of the actor's returns "
        "over this many episodes (1: none).",
    ),
    title: Optional[str] = typer.Option(
        None, "--title", help="Figure title (default: says what is shown)."
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite existing output files."),
    model_error: bool = typer.Option(
        False,
        "--model-error",
        help="Runs: the learned model's open-loop error "
        "(horizons 1/5/10) against env steps instead of the returns; MPC runs only.",
    ),
) -> None:
    """Learning curves of runs (one panel per task, the actor solid and the amortized policy
    dashed, mean ± standard error over seeds), a bar chart of plan-eval results (Table 1), or
    model-eval error by horizon. Needs the \\[plot] extra (matplotlib)."""
    if smooth < 1:
        from mbrl_tools.core.errors import MbrlError

        raise MbrlError(f"--smooth must be at least 1, got {smooth}")
    for path in output_paths(out):
        check_out(path, force)
    check_not_inputs({"--out": output_paths(out)}, {"input": list(inputs)})
    summary = make_plot(inputs, out, smooth_episodes=smooth, title=title, model_error=model_error)
    for path in summary["files"]:
        typer.echo(f"saved {path} ({summary['kind']}, {summary['panels']} panel(s))")


def register(app: typer.Typer) -> None:
    app.command(
        "plot", short_help="Plots: learning curves, plan-eval bars, model-eval error by horizon."
    )(plot)
