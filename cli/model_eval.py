"""`mbrl model-eval`: open-loop prediction error of a dynamics model next to two baselines."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from rich.console import Console

from cli.common import print_json, progress
from cli.common import parse_hidden, resolve_device
from mbrl_tools.data.logs import LogFile
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.models.baselines import NoChange
from mbrl_tools.models.loading import load_model
from mbrl_tools.models.evaluation import (evaluate_models, load_eval_episodes, train_plain_mlp,
                                          training_episodes_of)


def _at(values: list[float], step: int) -> float:
    return values[min(step, len(values)) - 1]


def _print_table(report: dict) -> None:
    console = Console()  # stdout: the table is the command's result
    h = report["horizon"]
    steps = sorted({s for s in (1, 5, 10, h) if s <= h})
    table = Table(title=f"open-loop normalised MSE (1 = predicting the data mean); "
                        f"{report['windows']} windows of {report['episodes']} episodes")
    table.add_column("model")
    for s in steps:
        table.add_column(f"h={s}", justify="right")
    table.add_column(f"proprio h={min(10, h)}", justify="right")
    table.add_column(f"task h={min(10, h)}", justify="right")
    for name, r in report["models"].items():
        task = r["nmse_task"]
        table.add_row(name, *[f"{_at(r['nmse'], s):.4f}" for s in steps],
                      f"{_at(r['nmse_proprio'], 10):.4f}", f"{_at(task, 10):.4f}" if task else "-")
    console.print(table)
    groups = Table(title=f"RMSE by observation group at h={min(10, h)} (group units)")
    groups.add_column("group")
    for name in report["models"]:
        groups.add_column(name, justify="right")
    for g, kind in report["groups"].items():
        groups.add_row(f"{g} ({kind[:4]})", *[f"{_at(r['rmse'][g], 10):.4f}" for r in report["models"].values()])
    console.print(groups)
    for name, r in report["models"].items():
        if "kinematics" in r:
            k = r["kinematics"]
            console.print(f"{name} kinematics model: body position RMSE {k['position_rmse']:.4f} m, "
                          f"mean rotation error {k['rotation_error_deg']:.2f} deg", highlight=False)


def _plot(report: dict, path: Path) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise MbrlError("--plot needs matplotlib (pip install matplotlib)") from None
    fig, ax = plt.subplots(figsize=(6, 4))
    steps = list(range(1, report["horizon"] + 1))
    for name, r in report["models"].items():
        ax.plot(steps, r["nmse"], label=name)
    ax.set_xlabel("horizon step")
    ax.set_ylabel("normalised MSE")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def model_eval(
    model: Path = typer.Option(..., "--model", help="Dynamics checkpoint from `mbrl train-model`."),
    data: list[Path] = typer.Option(..., "--data", help="Log file(s) to evaluate on (use episodes the model did not train on)."),
    horizon: int = typer.Option(30, "--horizon", help="Open-loop prediction horizon H in control steps."),
    windows: int = typer.Option(2000, "--windows", help="At most this many evaluation windows (sampled with --seed when there are more)."),
    train_data: Optional[list[Path]] = typer.Option(None, "--train-data", help="Logs to train the plain-MLP baseline on (default: the checkpoint's own training episodes, validation episodes excluded)."),
    baseline_steps: Optional[int] = typer.Option(None, "--baseline-steps", help="Gradient steps of the plain-MLP baseline (default: as many as the checkpoint was trained for); 0 skips it."),
    baseline_hidden: str = typer.Option("256,256", "--baseline-hidden", help="Hidden sizes of the plain-MLP baseline."),
    seed: int = typer.Option(0, "--seed", help="Seed of window sampling and baseline training."),
    json_output: bool = typer.Option(False, "--json", help="Print the full report (every step, every group) as JSON."),
    plot: Optional[Path] = typer.Option(None, "--plot", help="Write a PNG of error vs horizon (needs matplotlib)."),
    device: str = typer.Option("auto", "--device", help="cpu, cuda, cuda:N, or auto."),
) -> None:
    """Open-loop prediction error by horizon step and observation group (task observations
    included) of a dynamics model, next to 'no change' and a plain MLP predicting the whole
    next observation, on the same windows."""
    if horizon < 1:
        raise MbrlError("--horizon must be at least 1")
    dev = resolve_device(device)
    net, meta = load_model(model, device=dev)
    spec = TaskSpec.from_json(meta["task_spec"])
    episodes = load_eval_episodes(spec, meta["task"], data)
    models = {"structured": net, "no-change": NoChange(spec)}
    steps = int(meta["training"]["step"]) if baseline_steps is None else baseline_steps
    baseline_info = None
    if steps > 0:
        if train_data:
            train_eps = load_eval_episodes(spec, meta["task"], train_data)
            source = [str(p) for p in train_data]
        else:
            train_eps = training_episodes_of(meta)
            source = "checkpoint training episodes"
        cfg = meta["training"]["config"]
        start = time.perf_counter()
        with progress() as bar:
            handle = bar.add_task("train plain-MLP baseline", total=steps, status="")
            plain = train_plain_mlp(spec, train_eps, steps, parse_hidden(baseline_hidden), cfg["seq_len"],
                                    cfg["batch_size"], cfg["learning_rate"], seed, dev,
                                    callback=lambda s, l: bar.update(handle, completed=s, status=f"loss {l:.4f}"))
        models["plain-mlp"] = plain
        baseline_info = {"steps": steps, "hidden": list(parse_hidden(baseline_hidden)), "data": source,
                         "episodes": len(train_eps), "seconds": round(time.perf_counter() - start, 1)}
    report = evaluate_models(models, spec, episodes, horizon, windows, seed, dev)
    report.update({"model": str(model), "data": [str(p) for p in data], "task": meta["task"],
                   "model_step": meta["training"]["step"], "plain_mlp_baseline": baseline_info})
    if plot:
        _plot(report, plot)
    if json_output:
        print_json(report)
        return
    _print_table(report)
    if baseline_info:
        typer.echo(f"plain-MLP baseline: {baseline_info['steps']} steps on {baseline_info['episodes']} episodes "
                   f"({baseline_info['data']}), {baseline_info['seconds']} s")


def register(app: typer.Typer) -> None:
    app.command("model-eval", short_help="Open-loop error of a dynamics model by horizon and group, vs baselines.")(model_eval)
