"""Entry point of the `mbrl` command: assembles the stage commands into one Typer app.

Each stage lives in its own module exposing `register(app)`; library errors
(`MbrlError`) become a one-line message and exit status 2, never a traceback.
"""

from __future__ import annotations

import importlib
import sys

import typer

from mbrl_tools.core.errors import MbrlError

app = typer.Typer(
    name="mbrl",
    help="Model-based planning and planner amortization for continuous control.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_STAGES = ("tasks", "collect", "data", "poses", "train_model", "model_eval",
           "train_proposal", "plan_eval", "finetune", "plot", "video", "report", "export")

for _stage in _STAGES:
    try:
        _module = importlib.import_module(f"cli.{_stage}")
    except ModuleNotFoundError as exc:
        if exc.name != f"cli.{_stage}":
            raise
        continue
    _module.register(app)


def main(argv: list[str] | None = None) -> int:
    """Run the app; returns (and, as a console script, exits with) the status code."""
    try:
        app(args=argv, prog_name="mbrl")  # standalone: usage errors print and exit 2
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except MbrlError as exc:
        typer.echo(f"error: {exc}", err=True)
        return 2
    except KeyboardInterrupt:
        typer.echo("aborted", err=True)
        return 130
    return 0


def console_main() -> None:
    sys.exit(main())
