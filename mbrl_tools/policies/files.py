"""Gaussian policies from files: proposal checkpoints, agent policy checkpoints, run directories.

`load_gaussian` reads any mbrl-tools checkpoint that holds a `GaussianPolicy` (metadata
`policy` = its config, `task_spec`; state `policy` = its weights): a proposal from
`mbrl train-proposal`, or the amortized policy `policy.pt` of a finetune/transfer run
(a run directory stands for its `policy.pt`).

The behaviour-policy spec `run:PATH` (agents/policy_specs.py) acts with such a policy's mean
(`checkpoint_policy.CheckpointPolicy` with `sample=False`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.policies.gaussian import GaussianPolicy


def policy_file(path: str | Path) -> Path:
    """A run directory's policy.pt, or the path itself."""
    path = Path(path)
    if path.is_dir():
        if not (path / "policy.pt").is_file():
            raise MbrlError(f"{path}: a directory without policy.pt (not a finetune/transfer run)")
        return path / "policy.pt"
    return path


def load_gaussian(
    path: str | Path, spec: TaskSpec | None = None
) -> tuple[GaussianPolicy, dict[str, Any], Path]:
    """(policy in eval mode, checkpoint metadata, the file read); refuses one that does not fit `spec`."""
    path = policy_file(path)
    blob = load_checkpoint(path)
    meta, state = blob["metadata"], blob["state"]
    if not isinstance(meta.get("policy"), dict) or "policy" not in state or "task_spec" not in meta:
        raise MbrlError(
            f"{path}: a {meta.get('kind')!r} checkpoint without a Gaussian policy "
            "(metadata 'policy' and 'task_spec', state 'policy')"
        )
    trained = TaskSpec.from_json(meta["task_spec"])
    policy = GaussianPolicy.from_config(trained, meta["policy"])
    if spec is not None:
        proprio_only = all(trained.group(g).proprioceptive for g in policy.groups)
        errors = spec.compatibility_errors(trained, proprio_only=proprio_only)
        if errors:
            raise MbrlError(
                f"{path}: policy trained on task {meta.get('task')!r} does not fit task "
                f"{spec.name!r}: {'; '.join(errors)}"
            )
    try:
        policy.load_state_dict(state["policy"])
    except RuntimeError as exc:
        raise MbrlError(
            f"{path}: policy weights do not fit its config ({str(exc).splitlines()[0]})"
        ) from None
    return policy.eval(), meta, path
