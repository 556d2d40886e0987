"""`mbrl checkpoints`: list the built-in checkpoints (`--model builtin:NAME`, `--proposal builtin:NAME`)."""

from __future__ import annotations

import typer

from .common import print_json
from mbrl_tools.stages.checkpoints import checkpoint_rows


def checkpoints(
    json_output: bool = typer.Option(
        False, "--json", help="Print the list as JSON (with each file's path)."
    ),
) -> None:
    """List the checkpoints shipped with mbrl-tools, by the name any checkpoint option takes.

    `builtin:SET` is the set's dynamics model, `builtin:SET/FILE` any file of the set (e.g.
    `--model builtin:ant-walk --proposal builtin:ant-walk/proposal-forward`); names also work
    inside specs (`planner:smc,model=builtin:ant-walk`, `checkpoint:builtin:ant-walk/proposal-forward`).
    They resolve in a checkout (`checkpoints/`) and in a wheel install (package data) alike.
    """
    rows = checkpoint_rows()
    if json_output:
        print_json({"checkpoints": rows})
        return
    if not rows:
        typer.echo("this install ships no built-in checkpoints")
        return
    width = max(len(row["name"]) for row in rows)
    for (
        row
    ) in rows:  # two lines each: what to type and its facts, then what it is (fits 80 columns)
        typer.echo(
            f"{row['name']:<{width}}  {row['kind']:<14}  {row['task']:<18}  {row['size'] / 1e6:.1f} MB"
        )
        typer.echo(f"    {row['description']}")
    typer.echo(
        "A name goes wherever a checkpoint path does, e.g.\n"
        "  --model builtin:ant-walk --proposal builtin:ant-walk/proposal-forward"
    )


def register(app: typer.Typer) -> None:
    app.command("checkpoints", short_help="List the built-in checkpoints (builtin:NAME).")(
        checkpoints
    )
