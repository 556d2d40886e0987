"""`mbrl tasks`: the registered tasks and their observation/action specs."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

from cli.common import print_json
from mbrl_tools.envs.registry import TASKS, make_task, task_names
from mbrl_tools.core.errors import MbrlError


def tasks(
    json_output: bool = typer.Option(False, "--json", help="Print the full specs as JSON."),
    name: list[str] = typer.Option(None, "--task", help="Only these tasks (repeatable)."),
) -> None:
    """List the tasks: embodiment, observation groups (proprioceptive vs task), actions, timing."""
    names = name or task_names()
    rows, skipped = [], {}
    for task_name in names:
        try:
            spec = make_task(task_name).spec
        except MbrlError as exc:
            if name:
                raise
            skipped[task_name] = str(exc)  # e.g. the OP3 model is not installed
            continue
        info = spec.to_json()
        info["proprioceptive_groups"] = {g.name: list(g.shape) for g in spec.proprio_groups}
        info["task_groups"] = {g.name: list(g.shape) for g in spec.task_groups}
        info["proprioceptive_size"] = spec.proprio_size
        info["task_observation_size"] = sum(g.size for g in spec.task_groups)
        info["description"] = TASKS[task_name].description
        rows.append(info)
    if json_output:
        print_json({"tasks": rows, "unavailable": skipped})
        return
    table = Table(title="mbrl-tools tasks")
    # The names a user must type are never cut: the task column keeps its full width,
    # the descriptive columns wrap instead (an 80-column terminal included).
    width = max([len("task")] + [len(info["name"]) for info in rows])
    table.add_column("task", no_wrap=True, min_width=width)
    table.add_column("embodiment", no_wrap=True, min_width=len("embodiment"))
    for column in ("proprio", "task obs", "action", "control dt", "steps"):
        table.add_column(column, overflow="fold")
    for info in rows:
        proprio = ", ".join(f"{k} {v[0] if len(v) == 1 else v}" for k, v in info["proprioceptive_groups"].items())
        task_obs = ", ".join(f"{k} {v[0] if len(v) == 1 else v}" for k, v in info["task_groups"].items())
        table.add_row(info["name"], info["embodiment"], f"{info['proprioceptive_size']}: {proprio}",
                      f"{info['task_observation_size']}: {task_obs}" if task_obs else "-",
                      f"{info['action_shape'][0]} in [{min(info['action_minimum']):g}, {max(info['action_maximum']):g}]",
                      f"{info['control_dt']:g} s", str(info["episode_steps"]))
    Console().print(table)
    for task_name, reason in skipped.items():
        typer.echo(f"unavailable: {task_name}: {reason}", err=True)


def register(app: typer.Typer) -> None:
    app.command("tasks", short_help="List the tasks and their observation/action specs.")(tasks)
