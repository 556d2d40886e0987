"""`plan`: every run of the study as a `Job` (its command, state, log), and the dry run's text.

The jobs come in row order, then seed order; a job not in this sitting's part
(--only-rows / --only-seeds) is not selected. A selected stale run is refused before any
run starts (`_refuse_stale`), unless --force makes it a restart.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.transfer_compare.arguments import _arguments
from mbrl_tools.stages.transfer_compare.config import CompareConfig, validate
from mbrl_tools.stages.transfer_compare.reuse import find_reusable
from mbrl_tools.stages.transfer_compare.rows import Row
from mbrl_tools.stages.transfer_compare.run_state import (
    MANIFEST,
    _read_json,
    _run_entries,
    run_progress,
    run_state,
)


STATE_NOTES = {
    "done": "# done: skipped",
    "resume": "# resumed",
    "fresh": "",
    "stale": "# unfinished and no agent.pt: refused without --force",
    "restart": "# started over (--force)",
    "reuse": "# copied from another comparison (--reuse-from)",
}


@dataclass
class Job:
    row: Row
    seed: int
    out: Path
    args: list[str]  # after `mbrl`
    state: str  # "done", "resume", "fresh", "stale" or "restart" (see the package docstring)
    log: Path
    selected: bool = True  # launched this sitting (else: "later")
    reached: int | None = None  # env steps of the run's last evaluation record, if any
    returncode: int | None = None
    reuse_from: Path | None = None  # state "reuse": the other comparison's finished run to copy
    not_reused: str = ""  # with --reuse-from, a scratch row's fresh run: why it is not copied

    @property
    def shell(self) -> str:
        return "mbrl " + " ".join(shlex.quote(a) for a in self.args)

    @property
    def name(self) -> str:
        return f"{self.row.name}/seed{self.seed}"


@dataclass
class CompareResult:
    jobs: list[Job]
    table: dict[str, Any] | None = None


def _selected(config: CompareConfig, row: Row, seed: int) -> bool:
    return (config.only_rows is None or row.name in config.only_rows) and (
        config.only_seeds is None or seed in config.only_seeds
    )


def plan(
    config: CompareConfig, rows: Sequence[Row] | None = None, *, force: bool = False
) -> list[Job]:
    """Every run of the study with its command and state, in row order then seed order
    (`config` with its study filled in, see `study`). `force`: this sitting's stale runs
    are started over ('restart')."""
    rows = validate(config) if rows is None else rows
    root = Path(config.out)
    manifest = root / MANIFEST
    recorded = _read_json(manifest).get("source_sha256") if manifest.is_file() else None
    sources = recorded if isinstance(recorded, dict) else None
    jobs = []
    for row in rows:
        for seed in config.seeds or ():
            out = root / "runs" / row.name / f"seed{seed}"
            state = run_state(
                out, config.steps, task=config.task, row=row, seed=seed, sources=sources
            )
            selected = _selected(config, row, seed)
            if state == "stale" and selected and force:
                _run_entries(out)  # refuses, before any work, a directory that is not only a run
                state = "restart"
            args = _arguments(config, row, seed, out) + (["--resume"] if state == "resume" else [])
            reached = run_progress(out)[0] if (out / "run.json").is_file() else None
            job = Job(
                row,
                seed,
                out,
                args,
                state,
                root / "logs" / f"{row.name}-seed{seed}.log",
                selected,
                reached,
            )
            if config.reuse_from is not None and selected and state == "fresh" and row.from_scratch:
                found, job.not_reused = find_reusable(config, row, seed, args)
                if found is not None:
                    job.state, job.reuse_from = "reuse", found
            jobs.append(job)
    return jobs


def _refuse_stale(jobs: Sequence[Job], steps: int) -> None:
    """A selected unfinished run with nothing to continue from: one line naming it and what to do."""
    stale = [j for j in jobs if j.selected and j.state == "stale"]
    if not stale:
        return
    first = stale[0]
    reached = (
        f"evaluated to env step {first.reached}" if first.reached is not None else "no evaluation"
    )
    more = (
        f" ({len(stale) - 1} more: {', '.join(j.name for j in stale[1:4])}{', ...' if len(stale) > 4 else ''})"
        if len(stale) > 1
        else ""
    )
    raise MbrlError(
        f"{first.out}: unfinished ({reached}, --steps {steps}) and no agent.pt to resume from{more}; "
        f"pass --force to start this sitting's such runs over (--only-rows {first.row.name} "
        f"--only-seeds {first.seed} for this one alone), or delete the directory"
    )


def describe(jobs: list[Job]) -> str:
    """The dry run's text: one command per run, with its state."""
    lines = []
    for job in jobs:
        note = (
            STATE_NOTES[job.state]
            if job.selected or job.state == "done"
            else "# not in this sitting"
        )
        if job.state == "reuse":
            note = f"# copied from {job.reuse_from} (--reuse-from)"
        elif job.not_reused:
            note = f"# not reused: {job.not_reused}"
        lines.append(f"{job.shell}  {note}".rstrip())
    return "\n".join(lines) + "\n"


def seed_counts(jobs: Sequence[Job]) -> list[str]:
    """One line per row of the study: its finished seeds out of those asked."""
    lines = []
    for name in dict.fromkeys(j.row.name for j in jobs):
        mine = [j for j in jobs if j.row.name == name]
        done = [j.seed for j in mine if j.state == "done"]
        missing = [j.seed for j in mine if j.state != "done"]
        lines.append(
            f"{name}: {len(done)} of {len(mine)} seeds"
            + (
                f" (missing seed{'s' if len(missing) > 1 else ''} {', '.join(map(str, missing))})"
                if missing
                else ""
            )
        )
    return lines
