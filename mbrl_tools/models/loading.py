"""Dynamics-model checkpoints: build a model from metadata, save, load with a spec check.

A checkpoint is an `artifacts.save_checkpoint` file (kind "dynamics-model") whose
metadata holds everything needed to rebuild the model without the data: the task spec,
the architecture and the normaliser statistics. Its state holds the best (lowest
validation loss) weights under "model" and, under "resume", what `--resume` needs (the
latest weights, the optimiser, the RNG states, the step counter). Format documented in
checkpoints/README.md.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.ensemble import Ensemble
from mbrl_tools.models.normalizer import Normalizer

KIND = "dynamics-model"


def build_model(spec: TaskSpec, normalizer: Normalizer, architecture: dict[str, Any]) -> torch.nn.Module:
    """A fresh StructuredDynamics or Ensemble as described by `architecture`."""
    hidden = tuple(architecture.get("hidden", (256, 256)))
    scheme = architecture.get("integration_scheme", "midpoint")
    stochastic = bool(architecture.get("stochastic", False))
    size = int(architecture.get("ensemble", 1))
    kin_hidden = architecture.get("kinematics_hidden")
    kin_hidden = None if kin_hidden is None else tuple(kin_hidden)
    if architecture.get("class", "StructuredDynamics") == "Ensemble" or size > 1:
        return Ensemble(spec, normalizer, size, hidden, stochastic, scheme, kin_hidden)
    return StructuredDynamics(spec, normalizer, hidden, stochastic, scheme, kin_hidden)


def check_spec(path: str | os.PathLike, trained: TaskSpec, trained_task: str, target: TaskSpec) -> None:
    """Refuse, naming the mismatch, a model whose spec does not fit the target task."""
    errors = target.compatibility_errors(trained)
    if errors:
        raise MbrlError(f"{path}: model trained on task {trained_task!r} does not fit task "
                        f"{target.name!r}: {'; '.join(errors)}")


def load_model(path: str | os.PathLike, spec: TaskSpec | None = None,
               device: torch.device | str = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """The best weights of a dynamics checkpoint, on `device`, in eval mode, plus its metadata."""
    blob = load_checkpoint(path, KIND)
    meta = blob["metadata"]
    try:
        trained = TaskSpec.from_json(meta["task_spec"])
        task = meta["task"]
    except (KeyError, TypeError, ValueError) as exc:
        raise MbrlError(f"{path}: damaged dynamics checkpoint, its metadata lacks {exc}") from None
    if spec is not None:
        check_spec(path, trained, task, spec)
    try:
        normalizer = Normalizer.from_json(meta["normalizer"])
        if not all(np.isfinite(v).all() for v in vars(normalizer).values()):
            raise ValueError("non-finite normaliser statistics")
        model = build_model(trained, normalizer, meta["architecture"])
        model.load_state_dict(blob["state"]["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        reason = " ".join(str(exc).split())[:200]
        raise MbrlError(f"{path}: damaged dynamics checkpoint, weights or metadata do not fit its "
                        f"architecture ({type(exc).__name__}: {reason})") from None
    return model.to(device).eval(), meta
