"""`mbrl train-model`: train a structured dynamics model (or a PETS ensemble) from logs."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.validation import check_fits_memory
from .common import (
    at_least,
    console,
    input_files,
    output_file,
    parse_hidden,
    precision_help,
    resolve_device,
)
from .progress import Reporter, training_callback
from .tensorboard import training_sink
from .wandb_sink import training_sink as wandb_training_sink
from mbrl_tools.envs.registry import make_task
from mbrl_tools.stages.train_model import TrainConfig, check_start, train_model


def train_model_command(
    task: str = typer.Option(
        ..., "--task", help="Task the model is for (see `mbrl tasks`); logs must match its spec."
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
        5000, "--steps", help="Total gradient steps (counting steps done before a --resume)."
    ),
    seq_len: int = typer.Option(
        10,
        "--seq-len",
        help="Window length T of the open-loop multi-step loss (T observations, T-1 actions).",
    ),
    hidden: str = typer.Option(
        "256,256", "--hidden", help="Hidden layer sizes of every per-group MLP, comma-separated."
    ),
    batch_size: int = typer.Option(256, "--batch-size", help="Windows per gradient step."),
    learning_rate: float = typer.Option(1e-4, "--lr", help="Adam learning rate."),
    ensemble: int = typer.Option(
        1,
        "--ensemble",
        help="Ensemble size K (PETS ablation); each member trains on a random half of every batch.",
    ),
    stochastic: bool = typer.Option(
        False,
        "--stochastic",
        help="Gaussian outputs (mean, bounded log-variance) trained with the one-step NLL, instead of the deterministic multi-step loss.",
    ),
    validation_fraction: float = typer.Option(
        0.1,
        "--validation-fraction",
        help="Fraction of episodes (whole episodes) held out for validation.",
    ),
    eval_every: int = typer.Option(
        250,
        "--eval-every",
        help="Steps between validation evaluations (each one also writes the checkpoint).",
    ),
    patience: int = typer.Option(
        10,
        "--patience",
        help="Stop after this many evaluations without a better validation loss (0: never stop early).",
    ),
    integration: str = typer.Option(
        "midpoint",
        "--integration",
        help="Gyro integration of task observations: midpoint (mean of gyro at t and t+1) or next (gyro at t+1, as in the paper).",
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
    precision: str = typer.Option(
        "auto",
        "--precision",
        help=precision_help(
            "the checkpoint records the pick",
            "a training run",
            "network forwards under bfloat16 autocast; weights and optimiser stay fp32",
        ),
    ),
    device: str = typer.Option(
        "auto", "--device", help="cpu, cuda, cuda:N, or auto (CUDA when present)."
    ),
    activation: Optional[str] = typer.Option(
        None,
        "--activation",
        metavar="NAME",
        help="The group MLPs' activation: silu (default; on --resume: the run's own), elu (the "
        "paper's), relu, gelu or tanh; recorded in the checkpoint's architecture (checkpoints "
        "without it are elu). "
        "SiLU is the default because on the Ant walking data, at equal steps, its open-loop "
        "errors were lower than ELU's, its planner returns within their standard errors, and "
        "its steps faster (results/table1-round2/README.md).",
    ),
    init_from: Optional[Path] = typer.Option(
        None,
        "--init-from",
        metavar="MODEL",
        help="Start a new run from this dynamics checkpoint's best weights and normaliser "
        "(fresh optimiser, step counter from 0), e.g. to refit a shipped model on logs that add "
        "the planner's own states (a DAgger round). It must fit --task and have this run's "
        "architecture (--hidden, --ensemble, --stochastic, --integration; --activation not given: "
        "its own); recorded among the parents. Not with --resume.",
        show_default=False,
    ),
    compile: bool = typer.Option(
        False,
        "--compile",
        help="Run the multi-step loss (forward and backward) under "
        "torch.compile: 1.45x per step measured on CPU (Ant, 256-256, batch 256, bf16); "
        "about a minute of compiling first; eager, with a warning, where compiling "
        "fails; may change on --resume.",
    ),
) -> None:
    """Train a dynamics model offline: one MLP per proprioceptive group, task observations
    integrated in closed form, open-loop multi-step loss; keeps the weights with the best
    validation loss."""
    at_least("--seed", seed, 0)
    if force and resume:
        raise MbrlError("--force starts afresh and --resume continues: give one")
    check_start(init_from, resume)  # before output_file, which would judge --resume alone
    output_file(
        out, force=force, resume=resume, hint="pass --resume to continue it, --force to replace it,"
    )
    input_files("--data", list(data) + list(extra_data or []))
    if init_from is not None:
        input_files("--init-from", [init_from])
    device = resolve_device(device)
    if activation is None:
        recorded = out if resume else init_from
        activation = TrainConfig.activation if recorded is None else _recorded_activation(recorded)
    config = TrainConfig(
        steps=steps,
        seq_len=seq_len,
        batch_size=batch_size,
        hidden=parse_hidden(hidden),
        learning_rate=learning_rate,
        ensemble=ensemble,
        stochastic=stochastic,
        validation_fraction=validation_fraction,
        eval_every=eval_every,
        patience=patience,
        seed=seed,
        integration_scheme=integration,
        precision=precision,
        compile=compile,
        activation=activation,
    )
    spec = make_task(task).spec
    # a batch's windows, their activations and gradients: bounded before the data is read
    per_window = (
        4.0
        * seq_len
        * (
            sum(g.size for g in spec.observation_groups)
            + spec.action_size
            + 3 * ensemble * len(spec.observation_groups) * sum(config.hidden)
        )
    )
    check_fits_memory("--batch-size", batch_size, per_window, "window")
    paths = list(data) + list(extra_data or [])
    from mbrl_tools.core.precision import bf16_warning

    if warning := bf16_warning(precision, device):  # (auto never picks an emulated bf16)
        typer.echo(warning, err=True)
    # the first step's record starts the rate's clock: a --resume counts from its checkpoint's step
    with (
        Reporter(f"train-model {task}", steps, "steps", console=console) as reporter,
        training_sink() as tensorboard,
        wandb_training_sink() as wandb,
    ):  # --tensorboard DIR: cli/tensorboard.py; --wandb PROJECT: cli/wandb_sink.py
        result = train_model(
            spec,
            paths,
            out,
            config,
            resume=resume,
            force=force,
            device=device,
            init_from=init_from,
            callback=wandb(
                tensorboard(
                    training_callback(
                        reporter, "train_loss", "validation_loss", eval_every=eval_every
                    )
                )
            ),
        )
    typer.echo(
        f"{out}: step {result.step}, best validation loss {result.best_validation_loss:.4f} "
        f"at step {result.best_step}" + (" (stopped early)" if result.stopped_early else "")
    )
    from mbrl_tools.core.precision import resolve_precision

    # after the work: before it, stderr holds nothing but a possible one-line error
    typer.echo(
        f"precision: {resolve_precision(precision, device)} (requested {precision})", err=True
    )


def register(app: typer.Typer) -> None:
    app.command(
        "train-model", short_help="Train a structured dynamics (+ kinematics) model from logs."
    )(train_model_command)


def _recorded_activation(checkpoint: Path) -> str:
    """The activation of the run being resumed, or of the --init-from model (elu where its
    checkpoint predates the option)."""
    from mbrl_tools.core.artifacts import load_checkpoint

    try:
        architecture = load_checkpoint(checkpoint, "dynamics-model")["metadata"].get(
            "architecture", {}
        )
    except (MbrlError, OSError):  # not a model checkpoint: train_model refuses it in one line
        return TrainConfig.activation
    return str(architecture.get("activation", "elu"))
