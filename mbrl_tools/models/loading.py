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


def build_model(
    spec: TaskSpec, normalizer: Normalizer, architecture: dict[str, Any]
) -> torch.nn.Module:
    """A fresh StructuredDynamics or Ensemble as described by `architecture`."""
    hidden = tuple(architecture.get("hidden", (256, 256)))
    scheme = architecture.get("integration_scheme", "midpoint")
    stochastic = bool(architecture.get("stochastic", False))
    size = int(architecture.get("ensemble", 1))
    kin_hidden = architecture.get("kinematics_hidden")
    kin_hidden = None if kin_hidden is None else tuple(kin_hidden)
    activation = architecture.get(
        "activation", "elu"
    )  # checkpoints before issue 25 have no key: ELU
    if architecture.get("class", "StructuredDynamics") == "Ensemble" or size > 1:
        return Ensemble(spec, normalizer, size, hidden, stochastic, scheme, kin_hidden, activation)
    return StructuredDynamics(spec, normalizer, hidden, stochastic, scheme, kin_hidden, activation)


def check_spec(
    path: str | os.PathLike, trained: TaskSpec, trained_task: str, target: TaskSpec
) -> None:
    """Refuse, naming the mismatch, a model whose spec does not fit the target task."""
    errors = target.compatibility_errors(trained)
    if errors:
        raise MbrlError(
            f"{path}: model trained on task {trained_task!r} does not fit task "
            f"{target.name!r}: {'; '.join(errors)}"
        )


def load_model(
    path: str | os.PathLike, spec: TaskSpec | None = None, device: torch.device | str = "cpu"
) -> tuple[torch.nn.Module, dict[str, Any]]:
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
    except (
        KeyError,
        TypeError,
        ValueError,
        RuntimeError,
        MbrlError,
    ) as exc:  # MbrlError: e.g. its activation
        reason = " ".join(str(exc).split())[:200]
        raise MbrlError(
            f"{path}: damaged dynamics checkpoint, weights or metadata do not fit its "
            f"architecture ({type(exc).__name__}: {reason})"
        ) from None
    return model.to(device).eval(), meta


ARCHITECTURE_KEYS = ("hidden", "stochastic", "ensemble", "integration_scheme", "activation")


def load_initial_model(
    path: str | os.PathLike, spec: TaskSpec, architecture: dict[str, Any]
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """A checkpoint's best weights to start a new training run from (`train-model --init-from`).

    The checkpoint must fit `spec` and have the run's architecture (`TrainConfig.architecture`);
    either mismatch is refused in one line naming it. Its normaliser comes with it: the weights
    were fitted in its coordinates.
    """
    model, meta = load_model(path, spec)
    trained = {"activation": "elu", **meta.get("architecture", {})}  # no key: before issue 25
    differs = [
        f"{key} {trained.get(key)!r} (this run: {architecture[key]!r})"
        for key in ARCHITECTURE_KEYS
        if _plain(trained.get(key)) != _plain(architecture[key])
    ]
    if differs:
        raise MbrlError(
            f"--init-from {path}: its architecture differs from this run's: {'; '.join(differs)}"
        )
    return model, meta


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, (list, tuple)) else value


def transfer_model(
    model: torch.nn.Module, target: TaskSpec
) -> tuple[torch.nn.Module, bool, list[str]]:
    """`model` (one deterministic StructuredDynamics) rebuilt for another task of its embodiment.

    The proprioceptive networks and their normaliser statistics carry over unchanged; the
    target's task observations are integrated by the target's own closed-form integrators
    (`integration.task_integrators`), so only the task part of the loss scale (placeholder
    ones) and, for a GTTP target, the kinematics model are task-specific. A GTTP source's
    kinematics model carries over to a GTTP target; otherwise the target gets a fresh one,
    which the MPC learner trains from the target's exact poses (also under --freeze-model).
    The loss scale of a task group the source also has (same name and size) carries over;
    the others are placeholder ones, listed in the returned `refit` for the MPC learner to
    fit on its first target batch (as a from-scratch model's are: the data's std).
    Returns (model, kinematics_carried, refit).
    """
    if not isinstance(model, StructuredDynamics) or model.stochastic:
        raise MbrlError(
            "transfer needs a single deterministic structured model (not an ensemble or a "
            "stochastic model)"
        )
    errors = target.compatibility_errors(model.spec, proprio_only=True)
    if errors:
        raise MbrlError(
            f"model of task {model.spec.name!r} does not fit task {target.name!r}: {'; '.join(errors)}"
        )
    from mbrl_tools.models.structure import ObsLayout

    src, dst = model.layout, ObsLayout.from_spec(target)
    loss_std = np.ones(dst.size, np.float32)
    old = model.loss_std.detach().cpu().numpy()
    for g in src.proprio_groups:
        loss_std[dst.slices[g.name]] = old[src.slices[g.name]]
    source_task = {g.name: g.size for g in src.task_groups}
    refit = []
    for g in dst.task_groups:
        if source_task.get(g.name) == g.size:
            loss_std[dst.slices[g.name]] = old[src.slices[g.name]]
        else:
            refit.append(g.name)
    normalizer = Normalizer(
        *(
            getattr(model, k).detach().cpu().numpy()
            for k in ("input_mean", "input_std", "output_mean", "output_std")
        ),
        loss_std=loss_std,
    )
    if [g.name for g in src.proprio_groups] != [g.name for g in dst.proprio_groups]:
        raise MbrlError(
            f"model of task {model.spec.name!r} does not fit task {target.name!r}: proprioceptive "
            f"groups in another order"
        )
    with torch.random.fork_rng(
        devices=[]
    ):  # a fresh kinematics model is a function of nothing else
        torch.manual_seed(0)
        new = build_model(target, normalizer, model.architecture())
    state = {k: v for k, v in model.state_dict().items() if k != "loss_std"}
    carried = model.kinematics is not None and new.kinematics is not None
    if not carried:
        state = {k: v for k, v in state.items() if not k.startswith("kinematics.")}
    missing, unexpected = new.load_state_dict(state, strict=False)
    bad = [k for k in missing if k != "loss_std" and not k.startswith("kinematics.")]
    if bad or unexpected:
        raise MbrlError(
            f"model of task {model.spec.name!r} does not fit task {target.name!r}: "
            f"weights differ ({(bad + list(unexpected))[:3]})"
        )
    return new.eval(), carried, refit
