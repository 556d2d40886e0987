"""`mbrl checkpoints`: the built-in checkpoints a `builtin:` name selects, and what each is.

The names and files come from `core.builtin` (a checkout's `checkpoints/`, a wheel's
package data); kind, task and the one-line description are read from each checkpoint's
own metadata, so the list cannot drift from the files that are shipped.
"""

from __future__ import annotations

from typing import Any

from mbrl_tools.core import builtin
from mbrl_tools.core.artifacts import load_checkpoint


def _describe(meta: dict[str, Any]) -> str:
    """One line on what a checkpoint is, from its metadata (architecture, data, best score and when)."""
    training = meta.get("training") or {}
    when = (
        f" at step {training['best_step']}/{training['step']}"
        if training.get("best_step") is not None and training.get("step") is not None
        else ""
    )
    if meta.get("kind") == "dynamics-model":
        arch = meta.get("architecture") or {}
        hidden = "x".join(str(h) for h in arch.get("hidden", []))
        best = training.get("best_validation_loss")
        score = f", validation loss {best:.2f}{when}" if isinstance(best, (int, float)) else ""
        return f"{arch.get('class', 'dynamics model')}, MLPs {hidden}{score}"
    if meta.get("kind") == "proposal":
        hidden = "x".join(str(h) for h in (meta.get("policy") or {}).get("hidden", []))
        best = training.get("best_validation_nll")
        score = f", NLL {best:.2f}{when}" if isinstance(best, (int, float)) else ""
        return f"proposal {hidden} from {meta.get('task')} data{score}"
    return str(meta.get("kind"))


def checkpoint_rows() -> list[dict[str, Any]]:
    """Every built-in checkpoint: name, kind, task, file, size (bytes) and description."""
    rows = []
    for entry in builtin.available():
        meta = load_checkpoint(entry.path)["metadata"]
        rows.append(
            {
                "name": entry.name,
                "kind": meta.get("kind"),
                "task": meta.get("task"),
                "path": str(entry.path),
                "size": entry.size,
                "description": _describe(meta),
            }
        )
    return rows
