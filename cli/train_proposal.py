"""`mbrl train-proposal`: a task-agnostic proposal by behavioural cloning of logged actions."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.validation import check_fits_memory
from .common import (
    at_least,
    input_files,
    output_file,
    parse_hidden,
    resolve_device,
    training_progress,
)
from mbrl_tools.envs.registry import make_task
from mbrl_tools.stages.train_proposal import ProposalConfig, train_proposal


def train_proposal_command(
    task: str = typer.Option(
        ...,
        "--task",
        help="A task of the embodiment (see `mbrl tasks`); logs of any task "
        "with the same proprioception and actions are accepted.",
    ),
    data: list[Path] = typer.Option(
        ..., "--data", help="Log file(s) from `mbrl collect`; repeat --data or list several files."
    ),
    extra_data: Optional[list[Path]] = typer.Argument(
        None, help="More log files (same as --data).", show_default=False
    ),
    out: Path = typer.Option(
        ..., "--out", help="Checkpoint to write (atomically, at every evaluation)."
    ),
    steps: int = typer.Option(
        20000, "--steps", help="Total gradient steps (counting steps done before a --resume)."
    ),
    hidden: str = typer.Option(
        "256,256", "--hidden", help="Hidden layer sizes of the proposal MLP, comma-separated."
    ),
    batch_size: int = typer.Option(
        256, "--batch-size", help="(observation, action) pairs per gradient step."
    ),
    learning_rate: float = typer.Option(1e-4, "--lr", help="Adam learning rate (paper: 1e-4)."),
    weight_decay: float = typer.Option(
        0.0,
        "--weight-decay",
        help="Decoupled weight decay (AdamW) per step, e.g. 1e-2, against overfitting a few episodes; 0 (default): plain Adam, as the paper. Fixed on --resume.",
    ),
    validation_fraction: float = typer.Option(
        0.1, "--validation-fraction", help="Fraction of whole episodes held out for validation."
    ),
    eval_every: int = typer.Option(
        500,
        "--eval-every",
        help="Steps between validation evaluations (each also writes the checkpoint).",
    ),
    patience: int = typer.Option(
        10,
        "--patience",
        help="Stop after this many evaluations without a better validation NLL (0: never stop early).",
    ),
    seed: int = typer.Option(
        0, "--seed", help="Seed of initialisation, validation split and batch sampling."
    ),
    force: bool = typer.Option(
        False, "--force", help="Replace an existing --out checkpoint (a fresh run)."
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue the run in --out from its last checkpoint (same step counter, data and options).",
    ),
    device: str = typer.Option(
        "auto", "--device", help="cpu, cuda, cuda:N, or auto (CUDA when present)."
    ),
) -> None:
    """Train the task-agnostic proposal (a Gaussian over proprioceptive observations only)
    by maximum likelihood of the logged actions; keeps the weights with the best
    validation negative log-likelihood."""
    at_least("--seed", seed, 0)
    if force and resume:
        raise MbrlError("--force starts afresh and --resume continues: give one")
    output_file(
        out, force=force, resume=resume, hint="pass --resume to continue it, --force to replace it,"
    )
    input_files("--data", list(data) + list(extra_data or []))
    device = resolve_device(device)
    config = ProposalConfig(
        steps=steps,
        batch_size=batch_size,
        hidden=parse_hidden(hidden),
        learning_rate=learning_rate,
        weight_decay=weight_decay,
        validation_fraction=validation_fraction,
        eval_every=eval_every,
        patience=patience,
        seed=seed,
    )
    spec = make_task(task).spec
    # a batch's pairs, their activations and gradients: bounded before the data is read
    per_pair = 4.0 * (
        sum(g.size for g in spec.observation_groups) + spec.action_size + 3 * sum(config.hidden)
    )
    check_fits_memory("--batch-size", batch_size, per_pair, "(observation, action) pair")
    paths = list(data) + list(extra_data or [])
    with training_progress(
        f"train-proposal {task}", steps, "train_nll", "validation_nll", digits=3
    ) as callback:
        result = train_proposal(
            spec, paths, out, config, resume=resume, force=force, device=device, callback=callback
        )
    typer.echo(
        f"{out}: step {result.step}, best validation NLL {result.best_validation_nll:.3f} "
        f"at step {result.best_step}" + (" (stopped early)" if result.stopped_early else "")
    )


def register(app: typer.Typer) -> None:
    app.command(
        "train-proposal", short_help="Train a task-agnostic proposal by behavioural cloning."
    )(train_proposal_command)
