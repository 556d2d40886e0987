"""Helpers shared by the CLI stages: task-config parsing, progress bars, output."""

from __future__ import annotations

import json
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Optional

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from mbrl_tools.core.errors import MbrlError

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


@contextmanager
def training_progress(title: str, total: int, train_key: str, val_key: str,
                      digits: int = 4) -> Iterator[Callable[[str, dict], None]]:
    """A progress bar for a training run and the callback that drives it.

    On a terminal the bar shows the step and the latest losses; elsewhere (CI, logs) each
    evaluation prints one line instead.
    """
    with progress() as bar:
        handle = bar.add_task(title, total=total, status="")
        last = {val_key: float("nan")}

        def callback(kind: str, record: dict) -> None:
            if kind == "eval":
                last.update(record)
                if not console.is_terminal:
                    console.print(f"step {record['step']}: {train_key} {record[train_key]:.{digits}f}  "
                                  f"{val_key} {record[val_key]:.{digits}f}", highlight=False)
            bar.update(handle, completed=record["step"],
                       status=f"{train_key} {record[train_key]:.{digits}f}  {val_key} {last[val_key]:.{digits}f}")

        yield callback


def parse_hidden(text: str) -> tuple[int, ...]:
    """`256,256` -> (256, 256), for --hidden options."""
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise MbrlError(f"--hidden expects comma-separated layer sizes like 256,256, got {text!r}") from None
    if not sizes or min(sizes) < 1:
        raise MbrlError(f"--hidden needs at least one positive layer size, got {text!r}")
    return sizes


def resolve_device(device: str) -> str:
    """--device auto|cpu|cuda[:N] -> a torch device name, refusing CUDA where there is none."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise MbrlError(f"--device {device}: CUDA is not available on this machine")
    return device


def print_json(data: Any) -> None:
    print(json.dumps(data, indent=2, sort_keys=False))
