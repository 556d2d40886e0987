"""`mbrl doctor`: this machine's CPU, matmul rates, auto precision, threads, GL and extras."""

from __future__ import annotations

import typer

from .common import print_json


def doctor(
    json_output: bool = typer.Option(False, "--json", help="Print the report as JSON."),
    remeasure: bool = typer.Option(
        False,
        "--remeasure",
        help="Measure again what --precision auto picks on "
        "this machine (and rewrite its cached decision).",
    ),
) -> None:
    """What a user needs to know about this machine: CPU and vector ISA, cores and affinity, measured
    fp32/bf16 matmul rates, the precision `auto` picks and why, threads, the video GL backend, extras."""
    from mbrl_tools.stages.doctor import doctor_report, format_report

    report = doctor_report(remeasure=remeasure)
    if json_output:
        print_json(report)
    else:
        typer.echo(format_report(report))


def register(app: typer.Typer) -> None:
    app.command(
        "doctor", short_help="This machine: CPU, bf16 speed, auto precision, threads, GL, extras."
    )(doctor)
