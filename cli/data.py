"""`mbrl data info`: what a log file holds."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import print_json
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.logs import LogFile

data_app = typer.Typer(help="Inspect HDF5 logs.", no_args_is_help=True)


@data_app.command("info")
def info(
    file: Path = typer.Argument(..., help="An HDF5 log written by `mbrl collect`."),
    json_output: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Episodes, steps, return statistics and the observation/action spec of a log, and
    every integrity problem (missing dataset, lengths, NaN/inf) per episode: exit status 2
    when there is one."""
    log = LogFile(file)
    summary = log.summary()
    summary["problems"] = problems = log.integrity()
    failure = (
        (
            f"{file}: {len(problems)} of {summary['episodes']} episodes are damaged (see above); "
            "they are refused by every reader"
        )
        if problems
        else None
    )
    if json_output:
        print_json(summary)
        if failure:
            raise MbrlError(failure)
        return
    ret = summary["return"]
    typer.echo(f"{summary['path']}: task {summary['task']}, policy {summary['policy']}")
    typer.echo(
        f"  episodes {summary['episodes']} ({summary['terminated_episodes']} terminated), "
        f"steps {summary['steps']} (lengths {summary['episode_lengths']['min']}"
        f"..{summary['episode_lengths']['max']})"
    )
    if ret["mean"] is not None:
        typer.echo(
            f"  return mean {ret['mean']:.2f} ± {ret['stderr'] or 0:.2f} (s.e.), "
            f"std {ret['std']:.2f}, min {ret['min']:.2f}, max {ret['max']:.2f}"
        )
    for key, total in summary["info_totals"].items():
        typer.echo(
            f"  {key}: {total:g} in total, {summary['info_means'][key]:g} per episode on average"
        )
    spec = summary["spec"]
    groups = ", ".join(
        f"{g['name']}{tuple(g['shape'])}{'' if g['proprioceptive'] else ' [task]'}"
        for g in spec["observation_groups"]
    )
    typer.echo(f"  observations: {groups}")
    typer.echo(
        f"  actions: {tuple(spec['action_shape'])} in [{min(spec['action_minimum']):g}, "
        f"{max(spec['action_maximum']):g}]; physics state {summary['physics_state_size']} floats; "
        f"fields: {', '.join(summary['fields'])}"
    )
    for parent in summary["parents"]:
        typer.echo(f"  parent: {parent.get('kind')} {parent.get('path')}")
    transfer = summary["transfer"]
    if transfer:
        typer.echo(
            f"  transfer: {transfer.get('variant')} from task {transfer.get('source_task')}, model "
            f"{ {'frozen': 'frozen', 'finetune': 'finetuned'}.get(transfer.get('mode'), 'not transferred') }, "
            f"proposal annealed over "
            f"{transfer.get('anneal_steps') or '-'} learner steps"
        )
        for part in ("model", "proposal"):
            source = transfer.get(part)
            if source:
                typer.echo(
                    f"    {part}: {source.get('path')} ({source.get('kind')}, sha256 {source.get('sha256', '')[:12]}...)"
                )
    for problem in problems:
        typer.echo(f"  DAMAGED episode {problem['episode']}: {problem['problem']}")
    if failure:
        raise MbrlError(failure)


def register(app: typer.Typer) -> None:
    app.add_typer(data_app, name="data")
