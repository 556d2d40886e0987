"""A --policy checkpoint to start a run's policy from, refused unless it fits the task."""

from __future__ import annotations

import os
from typing import Any

from mbrl_tools.core.artifacts import load_checkpoint, parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.stages.finetune.layout import POLICY_KIND


def load_start_policy(
    path: str | os.PathLike, spec: TaskSpec, hidden: tuple[int, ...] | None
) -> tuple[dict[str, Any], tuple[int, ...], dict[str, Any]]:
    """(weights, hidden sizes, parent record) of a --policy checkpoint that fits `spec`."""
    blob = load_checkpoint(path, POLICY_KIND)
    meta = blob["metadata"]
    trained = TaskSpec.from_json(meta["task_spec"])
    errors = spec.compatibility_errors(trained)
    if errors:
        raise MbrlError(
            f"{path}: policy of task {meta['task']!r} does not fit task {spec.name!r}: "
            f"{'; '.join(errors)}"
        )
    groups = [g.name for g in spec.observation_groups]
    if list(meta["policy"]["groups"]) != groups:
        raise MbrlError(
            f"{path}: is a policy over {meta['policy']['groups']}; finetune needs one over all "
            f"observation groups of {spec.name} {groups} (a task-agnostic proposal does not fit)"
        )
    trained_hidden = tuple(int(h) for h in meta["policy"]["hidden"])
    if hidden is not None and tuple(hidden) != trained_hidden:
        raise MbrlError(
            f"--policy-hidden {list(hidden)} differs from the --policy checkpoint's {list(trained_hidden)}"
        )
    return blob["state"]["policy"], trained_hidden, parent_record(path, POLICY_KIND)
