"""`mbrl train-model`: train (or resume training of) a dynamics model from logs.

The stage: refuse an existing checkpoint without `resume` (and, on resume, one of another
task, data or fixed option), then run the dynamics learner
(`models.dynamics_learner.Trainer`) in the one training loop. Options are validated by
`TrainConfig` itself.
"""

from __future__ import annotations

import os
from dataclasses import asdict
from typing import Callable, Sequence

import torch

from mbrl_tools.core.outputs import OutputLock, check_not_inputs
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.dynamics_learner import TrainConfig, Trainer, TrainResult
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.models.loading import KIND, load_initial_model
from mbrl_tools.training.loop import open_checkpoint_for_run

__all__ = [
    "check_start",
    "TrainConfig",
    "TrainResult",
    "train_model",
]  # the stage's config comes with it, for cli/


def check_start(init_from: str | os.PathLike | None, resume: bool) -> None:
    """Refuse `init_from` (a new run from a checkpoint's weights) together with `resume`."""
    if init_from is not None and resume:
        raise MbrlError(
            "--init-from starts a new run from a checkpoint's weights and --resume continues "
            "--out: give one"
        )


def train_model(
    spec: TaskSpec,
    data_paths: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    config: TrainConfig,
    resume: bool = False,
    force: bool = False,
    device: torch.device | str = "cpu",
    callback: Callable[[str, dict[str, float]], None] | None = None,
    init_from: str | os.PathLike | None = None,
) -> TrainResult:
    """Train (or resume training of) a dynamics model; the checkpoint lands at `out` (never one
    of the logs it reads: refused by path, symlink or hard link before any work).

    `init_from`: a dynamics checkpoint whose best weights and normaliser start a new run (a
    fresh optimiser and step counter), e.g. a DAgger round that refits a shipped model on
    data that adds the planner's own states; it is recorded among the parents.
    """
    check_start(init_from, resume)
    check_not_inputs({"--out": out}, {"--data": list(data_paths), "--init-from": init_from})
    initial = (
        None
        if init_from is None
        else (str(init_from), *load_initial_model(init_from, spec, config.architecture()))
    )
    with OutputLock(out):  # one writer per checkpoint; the checks run under the lock
        resume_from = open_checkpoint_for_run(
            out,
            KIND,
            resume,
            data_paths,
            asdict(config),
            force=force,
            task=spec.name,
            # the learning rates too: the optimiser's saved state would silently keep the old one
            fixed_keys=(
                "seq_len",
                "batch_size",
                "hidden",
                "ensemble",
                "stochastic",
                "seed",
                "validation_fraction",
                "integration_scheme",
                "learning_rate",
                "kinematics_learning_rate",
                "activation",
            ),
            added_later={"activation": "elu"},
        )
        trainer = Trainer(spec, data_paths, config, device, resume_from, initial)
        return trainer.train(out, callback)  # a finished or stopped run returns as it is
