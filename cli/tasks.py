"""`mbrl tasks`: the registered tasks, their observation/action specs and supported paths."""

from __future__ import annotations

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from .common import print_json
from mbrl_tools.stages.tasks import task_rows


def _groups(groups: dict) -> str:
    return ", ".join(f"{k} {v[0] if len(v) == 1 else v}" for k, v in groups.items())


_SHORT = {"plain per-group": "per-group", "structured + kinematics": "struct+kin"}


def tasks(
    json_output: bool = typer.Option(False, "--json", help="Print the full specs as JSON."),
    name: list[str] = typer.Option(None, "--task", help="Only these tasks (repeatable)."),
    groups: bool = typer.Option(
        False, "--groups", help="Also list every observation group with its size."
    ),
) -> None:
    """List the tasks: embodiment, observation sizes (proprioceptive + task), actions, timing,
    and the learned-model paths each supports.

    `model` is what `train-model` builds: structured (the paper's per-group model with the
    joint-angle equation), per-group (plain: each group integrates its own predicted rate),
    struct+kin on GTTP (structured, with the kinematics model). The embodiment and every
    group are in `--json` (`--groups` lists the groups here). `reward` is what a learned model plans with: the task reward itself,
    or a stand-in from observations (GTTP's planner reward; the Suite's, see
    `envs/suite/tasks.py`), for which learned-model `plan-eval` needs `--reward planner`.
    """
    rows, skipped = task_rows(name or None)
    if json_output:
        print_json({"tasks": rows, "unavailable": skipped})
        return
    table = Table(
        title="mbrl-tools tasks", box=box.SIMPLE_HEAD, pad_edge=False, padding=(0, 1, 0, 0)
    )
    # The names a user must type are never cut: the task column keeps its full width,
    # the others wrap instead (an 80-column terminal included).
    width = max([len("task")] + [len(info["name"]) for info in rows])
    table.add_column("task", no_wrap=True, min_width=width)
    for column in ("obs", "act", "dt", "steps", "model", "reward"):
        table.add_column(column, no_wrap=True, min_width=len(column))
    if groups:
        table.add_column("groups", overflow="fold")
    for info in rows:
        obs = f"{info['proprioceptive_size']}+{info['task_observation_size']}"
        cells = [
            info["name"],
            obs,
            str(info["action_shape"][0]),
            f"{info['control_dt']:g}",
            str(info["episode_steps"]),
            _SHORT.get(info["learned_model"], info["learned_model"]),
            info["learned_model_reward"],
        ]
        if groups:
            task_obs = _groups(info["task_groups"])
            cells.append(
                _groups(info["proprioceptive_groups"]) + (f"; task: {task_obs}" if task_obs else "")
            )
        table.add_row(*cells)
    Console().print(table)
    typer.echo(
        "obs: proprioceptive + task sizes; dt: control step (s).\n"
        "Every task supports collect, the simulator planners and mpo/mpo-bc.\n"
        "train-model, learned-model plan-eval and mpc-* use the model shown and plan\n"
        "with the reward shown (for a stand-in, learned-model plan-eval needs\n"
        "--reward planner).\n"
        "`mbrl tasks --help` explains the columns."
    )
    for task_name, reason in skipped.items():
        typer.echo(f"unavailable: {task_name}: {reason}", err=True)


def register(app: typer.Typer) -> None:
    app.command("tasks", short_help="List the tasks and their observation/action specs.")(tasks)
