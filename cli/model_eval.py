"""`mbrl model-eval`: open-loop prediction error of a dynamics model next to two baselines."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from rich.console import Console

from .common import (
    at_least,
    input_files,
    output_file,
    parse_hidden,
    print_json,
    progress,
    resolve_device,
)
from mbrl_tools.core.outputs import check_not_inputs
from mbrl_tools.stages.model_eval import model_eval as run_model_eval


def _at(values: list[float], step: int) -> float:
    return values[min(step, len(values)) - 1]


def _fmt(value: float | None) -> str:
    """A table cell: 4 decimals, or `non-finite` (never a bare nan)."""
    import math

    return "non-finite" if value is None or not math.isfinite(value) else f"{value:.4f}"


def _print_table(report: dict) -> None:
    console = Console()  # stdout: the table is the command's result
    h = report["horizon"]
    steps = sorted({s for s in (1, 5, 10, h) if s <= h})
    table = Table(
        title=f"open-loop normalised MSE (1 = predicting the data mean); "
        f"{report['windows']} windows of {report['episodes']} episodes"
    )
    table.add_column("model")
    for s in steps:
        table.add_column(f"h={s}", justify="right")
    table.add_column(f"proprio h={min(10, h)}", justify="right")
    table.add_column(f"task h={min(10, h)}", justify="right")
    for name, r in report["models"].items():
        task = r["nmse_task"]
        table.add_row(
            name,
            *[_fmt(_at(r["nmse"], s)) for s in steps],
            _fmt(_at(r["nmse_proprio"], 10)),
            _fmt(_at(task, 10)) if task else "-",
        )
    console.print(table)
    groups = Table(title=f"RMSE by observation group at h={min(10, h)} (group units)")
    groups.add_column("group")
    for name in report["models"]:
        groups.add_column(name, justify="right")
    for g, kind in report["groups"].items():
        groups.add_row(
            f"{g} ({kind[:4]})", *[_fmt(_at(r["rmse"][g], 10)) for r in report["models"].values()]
        )
    console.print(groups)
    diverged = [
        name
        for name, r in report["models"].items()
        if any(v is None or v != v or v in (float("inf"), float("-inf")) for v in r["nmse"])
    ]
    if diverged:
        typer.echo(
            f"warning: non-finite predictions from {', '.join(diverged)} (the model diverged on "
            "these windows); its errors are not meaningful",
            err=True,
        )
    for name, r in report["models"].items():
        if "kinematics" in r:
            k = r["kinematics"]
            console.print(
                f"{name} kinematics model: body position RMSE {k['position_rmse']:.4f} m, "
                f"mean rotation error {k['rotation_error_deg']:.2f} deg",
                highlight=False,
            )


def model_eval(
    model: Path = typer.Option(..., "--model", help="Dynamics checkpoint from `mbrl train-model`."),
    data: list[Path] = typer.Option(
        ..., "--data", help="Log file(s) to evaluate on (use episodes the model did not train on)."
    ),
    horizon: int = typer.Option(
        30, "--horizon", help="Open-loop prediction horizon H in control steps."
    ),
    windows: int = typer.Option(
        2000,
        "--windows",
        help="At most this many evaluation windows (sampled with --seed when there are more).",
    ),
    train_data: Optional[list[Path]] = typer.Option(
        None,
        "--train-data",
        help="Logs to train the plain-MLP baseline on (default: the checkpoint's own training episodes, validation episodes excluded).",
    ),
    baseline_steps: Optional[int] = typer.Option(
        None,
        "--baseline-steps",
        help="Gradient steps of the plain-MLP baseline (default: as many as a train-model checkpoint was trained for; a finetune run's model.pt: skipped unless given, with --train-data); 0 skips it.",
    ),
    baseline_hidden: str = typer.Option(
        "256,256", "--baseline-hidden", help="Hidden sizes of the plain-MLP baseline."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of window sampling and baseline training."),
    json_output: bool = typer.Option(
        False, "--json", help="Print the full report (every step, every group) as JSON."
    ),
    plot: Optional[Path] = typer.Option(
        None, "--plot", help="Write a PNG of error vs horizon (needs matplotlib)."
    ),
    device: str = typer.Option("auto", "--device", help="cpu, cuda, cuda:N, or auto."),
) -> None:
    """Open-loop prediction error by horizon step and observation group (task observations
    included) of a dynamics model, next to 'no change' and a plain MLP predicting the whole
    next observation, on the same windows."""
    at_least("--horizon", horizon, 1)
    at_least("--windows", windows, 1)
    at_least("--seed", seed, 0)
    if baseline_steps is not None:
        at_least("--baseline-steps", baseline_steps, 0)
    input_files("--model", [model])
    input_files("--data", list(data))
    if train_data:
        input_files("--train-data", list(train_data))
    hidden = parse_hidden(baseline_hidden)
    device = resolve_device(device)
    if plot is not None:
        output_file(plot, option="--plot")
        check_not_inputs(
            {"--plot": plot}, {"--model": model, "--data": list(data), "--train-data": train_data}
        )
    with progress() as bar:
        handle = None

        def baseline_progress(step: int, total: int, loss: float) -> None:
            nonlocal handle
            if handle is None:
                handle = bar.add_task("train plain-MLP baseline", total=total, status="")
            bar.update(handle, completed=step, status=f"loss {loss:.4f}")

        report = run_model_eval(
            model,
            data,
            horizon,
            windows,
            train_data,
            baseline_steps,
            hidden,
            seed,
            device,
            plot,
            callback=baseline_progress,
        )
    baseline_info = report["plain_mlp_baseline"]
    if json_output:
        print_json(report)
        return
    _print_table(report)
    if report.get("plain_mlp_baseline_skipped"):
        typer.echo(f"plain-MLP baseline skipped: {report['plain_mlp_baseline_skipped']}", err=True)
    if baseline_info:
        typer.echo(
            f"plain-MLP baseline: {baseline_info['steps']} steps on {baseline_info['episodes']} episodes "
            f"({baseline_info['data']}), {baseline_info['seconds']} s"
        )


def register(app: typer.Typer) -> None:
    app.command(
        "model-eval",
        short_help="Open-loop error of a dynamics model by horizon and group, vs baselines.",
    )(model_eval)
