"""`mbrl train-proposal`: train (or resume) a task-agnostic proposal by behavioural cloning.

The stage: the same checkpoint/resume refusals as train-model, then the BC learner
(`policies.bc_learner.ProposalTrainer`) in the one training loop. Options are validated
by `ProposalConfig` itself.
"""

from __future__ import annotations

import os
from dataclasses import asdict
from typing import Callable, Sequence

import torch

from mbrl_tools.core.outputs import OutputLock, check_not_inputs
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.policies.bc_learner import KIND, ProposalConfig, ProposalResult, ProposalTrainer
from mbrl_tools.training.loop import open_checkpoint_for_run

__all__ = [
    "ProposalConfig",
    "ProposalResult",
    "train_proposal",
]  # the stage's config comes with it, for cli/


def train_proposal(
    spec: TaskSpec,
    data_paths: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    config: ProposalConfig,
    resume: bool = False,
    force: bool = False,
    device: torch.device | str = "cpu",
    callback: Callable[[str, dict[str, float]], None] | None = None,
) -> ProposalResult:
    """Train (or resume) a task-agnostic proposal; the checkpoint lands at `out` (never one of
    the logs it reads: refused by path, symlink or hard link before any work)."""
    check_not_inputs({"--out": out}, {"--data": list(data_paths)})
    with OutputLock(out):  # one writer per checkpoint; the checks run under the lock
        resume_from = open_checkpoint_for_run(
            out,
            KIND,
            resume,
            data_paths,
            asdict(config),
            force=force,
            fixed_keys=(
                "batch_size",
                "hidden",
                "seed",
                "validation_fraction",
                "weight_decay",
                "learning_rate",
            ),  # Adam's saved state keeps its lr
            added_later={"weight_decay": 0.0},
        )
        trainer = ProposalTrainer(spec, data_paths, config, device, resume_from)
        return trainer.train(out, callback)  # a finished or stopped run returns as it is
