"""`mbrl join-ensemble`: K single dynamics models, each trained as its own run, as one ensemble.

A K = 5 stochastic ensemble trained as one `train-model --ensemble 5` run does five members'
work per step (3.2-3.4 steps/s on the Ant Table 1 data, one thread of an AMD EPYC), too long
for one sitting on a small machine; its members can be trained apart, each a `train-model
--stochastic --seed k` run. This stage checks that the members fit
together (one task, one architecture, single models, no file twice; `load_checkpoint` refuses
non-finite weights), writes
the `Ensemble` checkpoint (`models.ensemble.ensemble_state`), after building that ensemble
from it. Its parents are the member checkpoints; `members` records each one's training
(seed, steps, best validation loss). It has no training record of its own, so `model-eval`
treats it like any model not made by `train-model` (give `--train-data` for the plain-MLP
baseline).
"""

from __future__ import annotations

import hashlib
import os
from typing import Any, Sequence

import torch

from mbrl_tools.core.artifacts import load_checkpoint, make_metadata, parent_record, save_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, check_not_inputs, check_output_path
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.ensemble import ensemble_state, single_model_state
from mbrl_tools.models.loading import KIND, build_model
from mbrl_tools.models.normalizer import Normalizer

# what members must share to be one ensemble (`kinematics_hidden`: GTTP models, refused anyway)
SHARED_ARCHITECTURE = ("hidden", "stochastic", "integration_scheme", "activation")


def _member_record(path: str, meta: dict[str, Any]) -> dict[str, Any]:
    """What the ensemble's metadata keeps of one member's training run."""
    training = meta.get("training") or {}
    return {
        "path": path,
        "seed": (training.get("config") or {}).get("seed"),
        "step": training.get("step"),
        "best_step": training.get("best_step"),
        "best_validation_loss": training.get("best_validation_loss"),
        "stopped_early": training.get("stopped_early"),
    }


def check_members(
    members: Sequence[str | os.PathLike],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Each member's checkpoint blob and parent record (path, kind, sha256), after refusing,
    in one line, members that cannot be joined."""
    paths = [str(p) for p in members]
    if len(paths) < 2:
        raise MbrlError(f"join-ensemble needs at least 2 member checkpoints, got {len(paths)}")
    blobs = [load_checkpoint(p, KIND) for p in paths]
    first, first_meta = paths[0], blobs[0]["metadata"]
    seen: dict[str, str] = {}
    records = []
    for path, blob in zip(paths, blobs):
        meta, arch = blob["metadata"], blob["metadata"].get("architecture") or {}
        # a single model: a StructuredDynamics, or an Ensemble of one (how stochastic ones are kept)
        if (arch.get("ensemble") or 1) != 1:
            raise MbrlError(
                f"{path} is already an ensemble of {arch.get('ensemble')}; join single models"
            )
        if "kinematics_hidden" in arch:
            raise MbrlError(
                f"{path} has a kinematics model (task {meta['task']!r}): an ensemble shares one, "
                "so GTTP members cannot be joined; train them together with train-model --ensemble K"
            )
        if meta["task_spec"] != first_meta["task_spec"]:
            raise MbrlError(
                f"{path} was trained for task {meta['task']!r} with another spec than {first} "
                f"({first_meta['task']!r})"
            )
        # (a checkpoint without an activation is from before issue 25: ELU, as loading reads it)
        first_arch = {"activation": "elu", **(first_meta.get("architecture") or {})}
        arch = {"activation": "elu", **arch}
        for key in SHARED_ARCHITECTURE:
            if arch.get(key) != first_arch.get(key):
                raise MbrlError(
                    f"{path} has {key} {arch.get(key)!r} where {first} has {first_arch.get(key)!r}; "
                    "members must share one architecture"
                )
        records.append(parent_record(path, KIND))
        digest = records[-1]["sha256"]
        if digest in seen:
            raise MbrlError(f"the same checkpoint twice: {seen[digest]} and {path}")
        seen[digest] = path
    weights: dict[str, str] = {}
    for path, blob in zip(paths, blobs):  # two files of one training (same seed and data)
        digest = _weights_digest(single_model_state(blob["state"]["model"]))
        if digest in weights:
            raise MbrlError(
                f"{weights[digest]} and {path} hold the same weights (one training twice? "
                "members need other --seed values): an ensemble of copies has no spread"
            )
        weights[digest] = path
    return blobs, records


def _weights_digest(state: dict[str, torch.Tensor]) -> str:
    """A hash of a model's parameters and buffers (names, shapes and values)."""
    h = hashlib.sha256()
    for name in sorted(state):
        tensor = state[name].detach().cpu()
        h.update(f"{name}:{tuple(tensor.shape)}:{tensor.dtype}".encode())
        h.update(tensor.contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def join_ensemble(
    members: Sequence[str | os.PathLike], out: str | os.PathLike, force: bool = False
) -> dict[str, Any]:
    """Write the ensemble of `members` to `out` (never over an existing file without `force`);
    returns its metadata."""
    check_output_path(out, force=force, hint="pass --force to replace it")
    check_not_inputs({"--out": out}, {"members": list(members)})
    blobs, parents = check_members(members)
    paths = [str(p) for p in members]
    metas = [b["metadata"] for b in blobs]
    architecture = {**metas[0]["architecture"], "class": "Ensemble", "ensemble": len(paths)}
    metadata = make_metadata(
        KIND,
        metas[0]["task"],
        metas[0]["task_spec"],
        seeds={"members": [(m.get("seeds") or {}).get("train") for m in metas]},
        parents=parents,
        architecture=architecture,
        observation_layout=metas[0]["observation_layout"],
        # member 0's: the ensemble is built with it, then every member's own buffers load over it
        normalizer=metas[0]["normalizer"],
        members=[_member_record(p, m) for p, m in zip(paths, metas)],
    )
    state = {"model": ensemble_state([single_model_state(b["state"]["model"]) for b in blobs])}
    # the ensemble the planners will build from this file takes these weights as they are
    spec = TaskSpec.from_json(metas[0]["task_spec"])
    build_model(spec, Normalizer.from_json(metas[0]["normalizer"]), architecture).load_state_dict(
        state["model"]
    )
    with OutputLock(out):
        save_checkpoint(out, metadata, state)
    return metadata
