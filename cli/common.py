"""Helpers shared by the CLI stages: task-config parsing, progress bars, output."""

from __future__ import annotations

import json
from contextlib import contextmanager
from typing import Any, Callable, Iterator, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import check_output_path, dumps_json
from mbrl_tools.core.validation import check_episode_steps, check_number

console = Console(stderr=True)

CONFIG_HELP = (
    "Task option KEY=VALUE (repeatable), e.g. --config poses=my_poses.h5; "
    "values are parsed as JSON when they can be."
)
EPISODE_STEPS_HELP = (
    "Episode length in control steps (default: the task's own, e.g. 1000 for the Ant)."
)
RAY_HELP = (
    "Run on Ray (pip install -e '.\\[ray]'). ADDRESS: local (a fresh local Ray instance for this run, "
    "shut down after), auto (the cluster this machine joined with `ray start`), HOST:PORT (a head "
    "node) or ray://HOST:PORT (Ray client). Every node needs this package installed."
)
ACTOR_CPUS_HELP = (
    "With --ray: CPUs each Ray task / actor reserves (default 1; also its torch threads)."
)


def precision_help(recorded: str, reproduces: str, bf16_covers: str, auto_note: str = "") -> str:
    """`--precision`'s help, in the same words about auto, fp32 and bf16 on every command that has
    it (mbrl_tools/core/precision.py decides); the command's own parts: where its pick is said
    (`recorded`), what fp32 reproduces bit for bit, what its bf16 covers."""
    return (
        "auto (default: bf16 where it measured faster on this CPU, or the GPU has bf16, else fp32; "
        f"`mbrl doctor` shows the measurement{auto_note}; {recorded}), fp32 (reproduces "
        f"{reproduces} bit for bit) or bf16 ({bf16_covers}). bf16 on a CPU without native bf16 is "
        "emulated, tens of times slower, and warned about; auto never picks it."
    )


WORKERS_HELP = (
    "Worker processes (default 1); with --ray, Ray tasks in flight at once (default: as many as "
    "the cluster's CPUs run). Results do not depend on it."
)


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
    if (
        "episode_steps" in config
    ):  # bounded before work: every array of an episode is held in memory
        check_episode_steps(config["episode_steps"], "--config episode_steps")
    if episode_steps is not None:
        if episode_steps < 1:
            raise MbrlError(f"--episode-steps must be at least 1, got {episode_steps}")
        check_episode_steps(episode_steps)
        if "episode_steps" in config and config["episode_steps"] != episode_steps:
            raise MbrlError("--episode-steps and --config episode_steps= disagree; give one")
        config["episode_steps"] = episode_steps
    return config


def progress(description: str = "") -> Progress:
    """A progress bar on stderr, silent when stderr is not a terminal."""
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        console=console,
        disable=not console.is_terminal,
        transient=False,
    )


@contextmanager
def training_progress(
    title: str, total: int, train_key: str, val_key: str, digits: int = 4
) -> Iterator[Callable[[str, dict], None]]:
    """A progress bar for a training run and the callback that drives it.

    On a terminal the bar shows the step and the latest losses; elsewhere (CI, logs) each
    evaluation prints one line instead.
    """
    with progress() as bar:
        handle = bar.add_task(title, total=total, status="")
        last: dict = {}  # the latest evaluation (none before the first: no number is shown for it)

        def callback(kind: str, record: dict) -> None:
            if kind == "eval":
                last.update(record)
                if not console.is_terminal:
                    console.print(
                        f"step {record['step']}: {train_key} {record[train_key]:.{digits}f}  "
                        f"{val_key} {record[val_key]:.{digits}f}",
                        highlight=False,
                    )
            shown = (
                f"{last[val_key]:.{digits}f}" if val_key in last else "(at the first evaluation)"
            )
            bar.update(
                handle,
                completed=record["step"],
                status=f"{train_key} {record[train_key]:.{digits}f}  {val_key} {shown}",
            )

        yield callback


def parse_hidden(text: str) -> tuple[int, ...]:
    """`256,256` -> (256, 256), for --hidden options."""
    try:
        sizes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise MbrlError(
            f"--hidden expects comma-separated layer sizes like 256,256, got {text!r}"
        ) from None
    if not sizes or min(sizes) < 1:
        raise MbrlError(f"--hidden needs at least one positive layer size, got {text!r}")
    return sizes


def resolve_device(device: str) -> str:
    """--device auto|cpu|cuda[:N] -> a torch device name, refusing CUDA where there is none."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cpu":
        return device
    if device == "cuda" or device.startswith("cuda:"):
        index = device.partition(":")[2]
        if index and not index.isdigit():
            raise MbrlError(f"--device {device}: expected cuda or cuda:N")
        if not torch.cuda.is_available():
            raise MbrlError(f"--device {device}: CUDA is not available on this machine")
        if index and int(index) >= torch.cuda.device_count():
            raise MbrlError(
                f"--device {device}: this machine has {torch.cuda.device_count()} CUDA device(s)"
            )
        return device
    raise MbrlError(f"--device must be auto, cpu, cuda or cuda:N, got {device!r}")


def print_json(data: Any) -> None:
    """Valid JSON on stdout: non-finite numbers are printed as null."""
    print(dumps_json(data))


# -- option checks at the boundary: before any work, one line naming the option ----------


def at_least(option: str, value: int, minimum: int) -> int:
    """An integer option of at least `minimum` (e.g. --seed 0, --workers 1)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise MbrlError(f"{option} must be at least {minimum}, got {value!r}")
    return value


def capped_workers(workers: Optional[int], ray: Optional[str] = None) -> Optional[int]:
    """--workers for the local pool, capped by the usable cores with a one-line warning: more
    processes only share the same cores, and each holds its own task and model (60 processes,
    13.6 GB for --workers 1000 before the cap). Ray's --workers (tasks in flight) is left as given."""
    import os

    if workers is None or ray is not None:
        return workers
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    if workers > cores:
        typer.echo(
            f"warning: --workers {workers} is more than this machine's {cores} usable cores; "
            f"using {cores}",
            err=True,
        )
        return cores
    return workers


def number(
    option: str,
    value: float,
    low: float = float("-inf"),
    high: float = float("inf"),
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """A finite float option within its range (NaN and inf refused)."""
    return check_number(option, value, low, high, low_open=low_open, high_open=high_open)


def output_file(
    path: Any,
    *,
    force: bool = False,
    resume: bool = False,
    option: str = "--out",
    hint: str | None = None,
) -> Any:
    """An output path checked before any work: not a directory, writable, not overwritten
    unless --resume / --force (`hint` says which the command offers)."""
    return check_output_path(path, force=force, resume=resume, option=option, hint=hint)


def input_files(option: str, paths: list[Any]) -> list[Any]:
    """Input files that exist and are files, each given once."""
    from pathlib import Path

    seen: dict[Any, Any] = {}
    for path in paths:
        p = Path(path)
        if not p.exists():
            raise MbrlError(f"{option} {p}: no such file")
        if p.is_dir():
            raise MbrlError(f"{option} {p} is a directory, not a file")
        st = p.stat()
        key = (
            st.st_dev,
            st.st_ino,
        )  # one file by any name: the same path, a symlink or a hard link
        if key in seen:
            raise MbrlError(
                f"{option} {p}: given twice (as {seen[key]} too); each file may be read once"
            )
        seen[key] = p
    return paths
