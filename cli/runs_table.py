"""`mbrl runs-table`: final and area-under-curve returns of run directories, grouped over seeds."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mbrl_tools.stages.runs_table import FINAL_EPISODES, runs_table


def runs_table_command(
    runs: list[Path] = typer.Argument(
        ...,
        help="Run directories (finetune / transfer: run.json + metrics.jsonl); "
        "runs of one task and variant are the seeds of one row.",
    ),
    out: Path = typer.Option(
        ..., "--out", help="Directory for table.json, table.md and curves.png (+ sidecar)."
    ),
    final_episodes: int = typer.Option(
        FINAL_EPISODES,
        "--final-episodes",
        help="The actor's final return: mean over this many last behaviour episodes of each run.",
    ),
    smooth: int = typer.Option(
        10,
        "--smooth",
        help="Plot: moving average of the actor's returns over this many episodes (1: none).",
    ),
    title: Optional[str] = typer.Option(None, "--title", help="Table and figure title."),
    max_env_steps: Optional[int] = typer.Option(
        None,
        "--max-env-steps",
        help="Cut every run at this many env "
        "steps (compare runs of different lengths at equal env steps).",
        show_default=False,
    ),
    force: bool = typer.Option(
        False, "--force", help="Overwrite existing table and plot files in --out."
    ),
) -> None:
    """A table of runs grouped by task and variant: the actor's and the amortized policy's final
    and area-under-curve returns, mean ± standard error over seeds (table.json, table.md),
    and their learning curves (curves.png). Needs the \\[plot] extra (matplotlib)."""
    from mbrl_tools.core.errors import MbrlError

    if smooth < 1:
        raise MbrlError(f"--smooth must be at least 1, got {smooth}")
    doc = runs_table(
        runs,
        out,
        final_episodes=final_episodes,
        title=title,
        force=force,
        smooth_episodes=smooth,
        max_env_steps=max_env_steps,
    )
    from mbrl_tools.stages.runs_table import markdown

    typer.echo(markdown(doc, doc["title"]), nl=False)
    for path in doc["files"]:
        typer.echo(f"saved {path}")


def register(app: typer.Typer) -> None:
    app.command(
        "runs-table",
        short_help="Final / AUC returns of runs, mean ± s.e. over seeds, and their curves.",
    )(runs_table_command)
