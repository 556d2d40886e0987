"""Helpers shared by the CLI stages: task-config parsing, progress bars, output."""

from __future__ import annotations

import json
from typing import Any, Optional

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from mbrl_tools.errors import MbrlError

console = Console(stderr=True)

CONFIG_HELP = ("Task option KEY=VALUE (repeatable), e.g. --config poses=my_poses.h5; "
               "values are parsed as JSON when they can be.")
EPISODE_STEPS_HELP = "Episode length in control steps (default: the task's own, e.g. 1000 for the Ant)."


def task_config(episode_steps: Optional[int], items: Optional[list[str]]) -> dict[str, Any]:
    """The task config dict from --episode-steps and --config KEY=VALUE options."""
    config: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise MbrlError(f"--config expects KEY=VALUE, got {item!r}")
        try:
            config[key] = json.loads(value)
        except json.JSONDecodeError:
            config[key] = value
    if episode_steps is not None:
        if episode_steps < 1:
            raise MbrlError(f"--episode-steps must be at least 1, got {episode_steps}")
        config["episode_steps"] = episode_steps
    return config


def progress(description: str = "") -> Progress:
    """A progress bar on stderr, silent when stderr is not a terminal."""
    return Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"), TimeElapsedColumn(),
        console=console, disable=not console.is_terminal, transient=False,
    )


def print_json(data: Any) -> None:
    print(json.dumps(data, indent=2, sort_keys=False))
