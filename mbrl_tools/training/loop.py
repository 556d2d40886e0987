"""What every offline training stage shares: output/resume checks and early stopping.

`open_checkpoint_for_run` refuses an existing `--out` without `--resume`, and on resume
refuses a checkpoint of another kind, task, data or fixed option, naming the mismatch.
`EarlyStopping` keeps the best validation value and counts evaluations without
improvement.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.core.artifacts import load_checkpoint, parent_record
from mbrl_tools.core.errors import MbrlError


def open_checkpoint_for_run(out: str | os.PathLike, kind: str, resume: bool, data_paths: Sequence[str | os.PathLike],
                            config: dict[str, Any], fixed_keys: Sequence[str],
                            task: str | None = None) -> dict[str, Any] | None:
    """The checkpoint to resume from (None for a fresh run), after checking it fits."""
    out = Path(out)
    if out.exists() and not resume:
        raise MbrlError(f"{out} exists; pass --resume to continue it or choose another --out")
    if not resume:
        return None
    if not out.exists():
        raise MbrlError(f"{out}: nothing to resume (no such checkpoint)")
    blob = load_checkpoint(out, kind)
    meta = blob["metadata"]
    if task is not None and meta["task"] != task:
        raise MbrlError(f"{out}: cannot resume, it was trained on task {meta['task']!r}, not {task!r}")
    if [p["sha256"] for p in meta["parents"]] != [parent_record(p, "log")["sha256"] for p in data_paths]:
        raise MbrlError(f"{out}: cannot resume with different --data (checkpoint was trained on "
                        f"{[p['path'] for p in meta['parents']]} with other contents or order)")
    old = meta["training"]["config"]
    for key in fixed_keys:
        new = list(config[key]) if isinstance(config[key], tuple) else config[key]
        if old[key] != new:
            raise MbrlError(f"{out}: cannot resume with {key}={new!r}; the checkpoint used {old[key]!r}")
    return blob


@dataclass
class EarlyStopping:
    """Best validation value so far, and whether `patience` evaluations passed without it improving."""

    patience: int
    best: float = float("inf")
    best_step: int = 0
    bad_evals: int = 0
    stopped: bool = False

    def update(self, step: int, value: float) -> bool:
        """Record an evaluation; True when it is the best so far."""
        if value < self.best:
            self.best, self.best_step, self.bad_evals = value, step, 0
            return True
        self.bad_evals += 1
        self.stopped = bool(self.patience and self.bad_evals >= self.patience)
        return False

    def state(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> "EarlyStopping":
        return cls(**state)
