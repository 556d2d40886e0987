"""Shared test helper: a copy of a checkpoint whose lineage leads nowhere.

The shipped checkpoints name the training logs they came from; on the machine that trained
them those logs (and the agent runs behind them) still exist, elsewhere they do not. Tests
that need "no logs, no agent in the lineage" use a copy whose parents are absent files, so
they behave the same on every machine.
"""

from __future__ import annotations

from pathlib import Path


def without_lineage(source: str | Path, kind: str, path: Path) -> Path:
    """Write `source` to `path` with every parent renamed to an absent file; returns `path`."""
    from mbrl_tools.core.artifacts import load_checkpoint, save_checkpoint

    blob = load_checkpoint(source, kind)
    parents = blob["metadata"].get("parents") or [{"kind": "log"}]
    meta = {
        **blob["metadata"],
        "parents": [{**p, "path": f"{path}.gone-{i}.h5"} for i, p in enumerate(parents)],
    }
    save_checkpoint(path, meta, blob["state"])
    return path
