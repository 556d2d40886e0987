"""`mbrl poses build`: a GTTP target-pose library, built in simulation or harvested from a log."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mbrl_tools.core.artifacts import make_metadata, parent_record
from mbrl_tools.core.outputs import OutputLock
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.logs import load_episodes
from mbrl_tools.envs.embodiments import get_embodiment
from mbrl_tools.envs.poses import (
    UPRIGHT_COS,
    PoseLibrary,
    build_pose_library,
    joint_names,
    remove_heading,
)


def harvest_pose_library(
    log_path: str | os.PathLike, count: int, seed: int = 0, metadata: dict[str, Any] | None = None
) -> PoseLibrary:
    """Poses sampled uniformly from the physics states of a log (upright, not fallen)."""
    log = load_episodes([log_path])
    embodiment = log.spec.embodiment
    body = get_embodiment(embodiment)
    layout = body.kin.layout
    if log.spec.physics_state_size != layout.size:
        raise MbrlError(
            f"{log_path}: physics states of size {log.spec.physics_state_size}, "
            f"expected {layout.size} for {embodiment}"
        )
    states = np.concatenate([ep.physics_states for ep in log.episodes], axis=0)
    qpos = layout.get(states, "qpos")
    qvel = layout.get(states, "qvel")
    kin = body.kin.compute(states, velocities=False)
    upright = kin.xmat[:, body.root_body, 2, 2] >= UPRIGHT_COS[embodiment]
    upright &= ~body.fallen(kin.xpos[:, body.root_body, 2], kin.xmat[:, body.root_body, 2, 2])
    rows = np.flatnonzero(upright)
    if len(rows) == 0:
        raise MbrlError(f"{log_path}: no upright states to harvest poses from")
    rng = np.random.default_rng(seed)
    pick = rng.choice(rows, size=min(count, len(rows)), replace=False)
    rq = body.root_qpos
    meta = dict(metadata or {})
    meta.update(source="log", log=str(log_path), seed=seed, states=int(len(states)))
    return PoseLibrary(
        embodiment,
        qpos[pick][:, body.joint_qpos],
        qpos[pick, rq + 2],
        remove_heading(qpos[pick, rq + 3 : rq + 7]),
        qvel[pick][:, body.joint_dof],
        meta,
    )


def make_pose_library(
    embodiment: str,
    count: int,
    out: str | os.PathLike,
    from_log: str | os.PathLike | None = None,
    seed: int = 0,
) -> PoseLibrary:
    """Build (or harvest from `from_log`) `count` poses of `embodiment` and save them to `out`."""
    parents = [parent_record(from_log, "log")] if from_log is not None else []
    metadata = make_metadata("poses", f"{embodiment}-gttp", {}, seeds=seed, parents=parents)
    if from_log is not None:
        library = harvest_pose_library(from_log, count, seed=seed, metadata=metadata)
        if library.embodiment != embodiment:
            raise MbrlError(
                f"{from_log}: log is of embodiment {library.embodiment!r}, not {embodiment!r}"
            )
    else:
        library = build_pose_library(embodiment, count, seed=seed, metadata=metadata)
    with OutputLock(out):
        library.save(out, joint_names(get_embodiment(embodiment)))
    return library
