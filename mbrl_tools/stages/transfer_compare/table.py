"""The comparison's table: OUT/table.json, table.md and curves.png of the study's finished runs.

Written by `runs_table.write_table`, each row's seeds counted against the seeds asked: a
row with fewer is marked incomplete, and rows with none finished are named under the
table. `--table-only` (`table_only_compare`) rebuilds it from what is there, with no
source and without launching anything.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock
from mbrl_tools.runners.episode import cached_task
from mbrl_tools.stages.runs_table import write_table
from mbrl_tools.stages.transfer_compare.config import CompareConfig, _validate_options
from mbrl_tools.stages.transfer_compare.manifest import MANIFEST, study
from mbrl_tools.stages.transfer_compare.plan import CompareResult, Job, plan
from mbrl_tools.stages.transfer_compare.rows import Row
from mbrl_tools.stages.transfer_compare.run_state import _read_json


def table_only_compare(
    config: CompareConfig, callback: Callable[[str, Job], None] | None = None
) -> CompareResult:
    """--table-only: the table of the study's finished runs in --out; no source is needed, nothing runs."""
    callback = callback or (lambda event, job: None)
    config = study(config)
    rows = _validate_options(config)
    cached_task(config.task, dict(config.task_config))  # unknown task / bad --config: refused here
    root = Path(config.out)
    if not (root / "runs").is_dir():
        raise MbrlError(f"{root}: no runs/ to make a table of (is it a transfer-compare --out?)")
    with OutputLock(root):
        old = _read_json(root / MANIFEST) if (root / MANIFEST).is_file() else {}
        if old.get("task", config.task) != config.task:
            raise MbrlError(
                f"{root}: is a comparison on task {old.get('task')!r}, not {config.task!r}"
            )
        if isinstance(old.get("steps"), int) and config.steps < old["steps"]:
            raise MbrlError(
                f"{root}: is a comparison of {old['steps']}-step runs; a table at --steps "
                f"{config.steps} would show them at {old['steps']}"
            )
        jobs = plan(config, rows)
        for job in jobs:
            callback("skip" if job.state == "done" else "missing", job)
        if not any(j.state == "done" for j in jobs):
            raise MbrlError(
                f"{root}: no finished run of the comparison yet (--steps {config.steps}); nothing to "
                f"tabulate"
            )
        source = old.get("source") or {
            "run": config.source_run,
            "model": config.model,
            "proposal": config.proposal,
        }
        return CompareResult(jobs, _write_table(config, rows, jobs, source))


def _write_table(
    config: CompareConfig, rows: Sequence[Row], jobs: Sequence[Job], source: dict[str, Any]
) -> dict[str, Any]:
    """table.json / table.md / curves.png of the study's finished runs, each row's seeds counted against
    the seeds asked; rows with none finished are named under the table."""
    root = Path(config.out)
    done = [j for j in jobs if j.state == "done"]
    missing = {
        row.name: [j.seed for j in jobs if j.row is row and j.state != "done"] for row in rows
    }
    notes = []
    empty = [name for name, seeds in missing.items() if len(seeds) == len(config.seeds or ())]
    if empty:
        notes.append(f"Not run yet (0 of {len(config.seeds or ())} seeds): {', '.join(empty)}.")
    partial = [
        f"{name} (missing seed{'s' if len(s) > 1 else ''} {', '.join(map(str, s))})"
        for name, s in missing.items()
        if s and name not in empty
    ]
    if partial:
        notes.append(
            f"Incomplete rows, their statistics over the seeds they have: {'; '.join(partial)}."
        )
    extra = {
        "comparison": str(root / MANIFEST),
        "source": source,
        "rows": [r.name for r in rows],
        "steps": config.steps,
        "row_seeds": {row.name: [j.seed for j in done if j.row is row] for row in rows},
    }
    return write_table(
        [j.out for j in done],
        root,
        final_episodes=config.final_episodes,
        force=True,
        title=f"{config.task}: transfer comparison",
        extra_metadata=extra,
        seeds_asked=list(config.seeds or ()),
        notes=notes,
    )
