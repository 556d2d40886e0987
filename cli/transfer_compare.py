"""`mbrl transfer-compare`: the paper's transfer comparison (8 rows x seeds), one table and one plot."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Optional

import typer

from .common import console, task_config
from .progress import Reporter
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.runs_table import FINAL_EPISODES, markdown
from mbrl_tools.stages.transfer_compare import (
    ROW_NAMES,
    CompareConfig,
    compare,
    describe,
    seed_counts,
)


def _seeds(text: str | None, option: str = "--seeds") -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise MbrlError(
            f"{option} expects comma-separated integers, e.g. 0,1, got {text!r}"
        ) from None


def _names(text: str | None) -> tuple[str, ...] | None:
    return None if text is None else tuple(r.strip() for r in text.split(",") if r.strip())


def _config_items(extra: list[str]) -> list[str]:
    """The --config KEY=VALUE items among the finetune options after `--` (the target task's options)."""
    items = []
    for i, arg in enumerate(extra):
        if arg == "--config" and i + 1 < len(extra):
            items.append(extra[i + 1])
        elif arg.startswith("--config="):
            items.append(arg.split("=", 1)[1])
    return items


def last_env_steps(run_dir: Path, tail: int = 16384) -> Optional[int]:
    """The env steps of the last record of `run_dir`'s metrics.jsonl that has them (None: no such
    record yet); reads only the file's last `tail` bytes, so polling a long run stays cheap."""
    path = run_dir / "metrics.jsonl"
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - tail))
            lines = f.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            record = json.loads(line)
        except ValueError:  # a line cut by the tail, or one being written
            continue
        if isinstance(record, dict) and isinstance(record.get("env_steps"), int):
            return record["env_steps"]
    return None


class StudyProgress:
    """This sitting's progress in env steps over the runs it launches (each toward --steps), with
    the time left: the runs' metrics.jsonl are read every `poll` seconds by a thread while they
    run. The runs' own lines go to their logs; these lines (and the start / finish of each run)
    to stderr, as a bar on a terminal and throttled plain lines elsewhere (cli/progress.py)."""

    def __init__(self, config: CompareConfig, steps: int, poll: float = 5.0):
        self.config, self.steps, self.poll = config, steps, poll
        self.lock = threading.Lock()
        self.reporter: Optional[Reporter] = None
        self.pending: dict[
            Path, int
        ] = {}  # run dir -> env steps now (its baseline until it starts)
        self.running: set[Path] = set()
        self.finished = 0
        self.stop = threading.Event()
        self.thread: Optional[threading.Thread] = None
        self.tried = False  # whether the first start planned the sitting's runs

    def _open(self) -> None:
        """At the first run started (the study is planned by then, under --out's lock): the
        runs this sitting launches and where each starts (a resumed run from its env steps)."""
        from mbrl_tools.stages.transfer_compare import plan, study

        jobs = plan(study(self.config))
        for job in jobs:
            if job.selected and job.state != "done":
                self.pending[job.out] = (
                    min(last_env_steps(job.out) or 0, self.steps) if job.state == "resume" else 0
                )
        start = sum(self.pending.values())
        self.reporter = Reporter(
            f"transfer-compare {self.config.task}",
            self.steps * max(len(self.pending), 1),
            "env steps",
            start=start,
            console=console,
            interval=None,
        )
        self.reporter.__enter__()
        self.thread = threading.Thread(
            target=self._watch, name="transfer-compare-progress", daemon=True
        )
        self.thread.start()

    def _status(self) -> str:
        return f"{self.finished}/{len(self.pending)} runs finished, {len(self.running)} running"

    def _update(self) -> None:
        if self.reporter is not None:
            self.reporter.update(sum(self.pending.values()), self._status())

    def _watch(self) -> None:
        while not self.stop.wait(self.poll):
            with self.lock:
                for out in list(self.running):
                    reached = last_env_steps(out)
                    if reached is not None:
                        self.pending[out] = max(self.pending.get(out, 0), min(reached, self.steps))
                self._update()

    def event(self, event: str, job, text: str) -> None:
        """A run's event (compare's callback) and its line, shown in both modes."""
        with self.lock:
            if event == "start" and self.reporter is None and not self.tried:
                self.tried = True
                try:
                    self._open()
                except Exception:  # progress is a display: a study it cannot read still runs
                    self.reporter = None
            if self.reporter is None:
                console.print(text, highlight=False, markup=False, soft_wrap=True)
                return
            self.reporter.note(text)
            if event == "start":
                self.running.add(job.out)
            elif event in ("done", "failed"):
                self.running.discard(job.out)
                if event == "done":
                    self.finished += 1
                    self.pending[job.out] = self.steps
                self._update()

    def close(self) -> None:
        """Stop the watcher and close the bar (the closing line of a plain log)."""
        self.stop.set()
        if self.thread is not None:
            self.thread.join()
        with self.lock:
            if self.reporter is not None:
                self.reporter.__exit__(None, None, None)
                self.reporter = None


def transfer_compare_command(
    ctx: typer.Context,
    task: str = typer.Option(..., "--task", help="Target task (see `mbrl tasks`)."),
    out: Path = typer.Option(
        ...,
        "--out",
        help="Comparison directory: runs/ROW/seedS, logs/, compare.json, "
        "table.json, table.md, curves.png.",
    ),
    steps: int = typer.Option(..., "--steps", help="Environment steps of every run."),
    source: Optional[Path] = typer.Option(
        None,
        "--source",
        help="Source run directory (an mpc-* finetune run, "
        "with proposal.pt for the proposal rows: --train-proposal).",
        show_default=False,
    ),
    model: Optional[Path] = typer.Option(
        None,
        "--model",
        help="Source dynamics-model checkpoint (instead of --source).",
        show_default=False,
    ),
    proposal: Optional[Path] = typer.Option(
        None,
        "--proposal",
        help="Source task-agnostic proposal checkpoint (default with --source: its proposal.pt).",
        show_default=False,
    ),
    seeds: Optional[str] = typer.Option(
        None,
        "--seeds",
        help="The study: seeds of every row, comma-separated "
        "(default: those recorded in --out, else 0,1; a later sitting may add "
        "seeds, not drop any).",
        show_default=False,
    ),
    anneal_steps: Optional[int] = typer.Option(
        None,
        "--anneal-steps",
        help="Proposal rows: the mixture weight "
        "goes 1 -> 0 over M learner steps (transfer's default if not "
        "given).",
        show_default=False,
    ),
    rows: Optional[str] = typer.Option(
        None,
        "--rows",
        help="The study: its rows, comma-separated, from "
        f"{', '.join(ROW_NAMES)} (default: those recorded in --out, else all).",
        show_default=False,
    ),
    only_rows: Optional[str] = typer.Option(
        None,
        "--only-rows",
        help="This sitting launches only these rows' "
        "unfinished runs (the table still covers the whole study).",
        show_default=False,
    ),
    only_seeds: Optional[str] = typer.Option(
        None,
        "--only-seeds",
        help="This sitting launches only these seeds' unfinished runs.",
        show_default=False,
    ),
    reuse_from: Optional[Path] = typer.Option(
        None,
        "--reuse-from",
        help="Another comparison on the same target task (its directory): its finished "
        "scratch runs (mpo-bc, mpc-mpo-bc: they take nothing from the source) are copied in "
        "instead of run again, each only where its recorded command equals the one this "
        "comparison would launch (--out aside); the sitting records where each came from.",
        show_default=False,
    ),
    jobs: int = typer.Option(
        1,
        "--jobs",
        help="Runs at once (child processes; each gets OMP_NUM_THREADS=1 unless it is set).",
    ),
    final_episodes: int = typer.Option(
        FINAL_EPISODES,
        "--final-episodes",
        help="Table: the actor's final return is the mean over this many last episodes.",
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue a comparison in --out (a later sitting): "
        "finished runs are skipped, unfinished ones with agent.pt resumed (bit-for-bit), "
        "missing ones started.",
    ),
    force: bool = typer.Option(
        False,
        "--force",
        help="Start over this sitting's unfinished runs that have no "
        "agent.pt to resume from (their directories are deleted: only a run's own files). "
        "Finished runs are never rerun.",
    ),
    table_only: bool = typer.Option(
        False,
        "--table-only",
        help="Rebuild table.json, table.md and curves.png from "
        "the finished runs in --out; launch nothing (no source needed).",
    ),
    dry_run: bool = typer.Option(
        False, "--dry-run", help="Print the commands (and each run's state); run nothing."
    ),
) -> None:
    """Run the paper's transfer comparison for one source -> target pair with the same seeds:
    MPO+BC and MPC+MPO+BC from scratch, +Finetune and +Frozen model transfer, each with and
    without proposal transfer (`--rows` for a subset), as `mbrl finetune` / `mbrl transfer`
    child processes; then one table (final and area-under-curve returns of the actor and the
    amortized policy, mean ± standard error over seeds) and one plot. Finetune options for
    every row go after `--`, e.g. `-- --episode-steps 200 --bc-weight 0.1`.

    A study accumulates over sittings: each sitting (`--resume`, the same task, sources and
    options after `--`) runs only the runs not yet finished (`--only-rows` / `--only-seeds`: a
    part of them) and rebuilds the table from every finished run under --out. A run is
    finished when runs/ROW/seedS has its run.json and a metrics.jsonl whose last evaluation is
    at env steps >= --steps (and >= the steps the run was last started for): the files to
    commit; agent.pt and the replay are only needed to continue an unfinished run. Each row
    shows its seeds as "n of N"; a row with fewer finished seeds than asked is marked
    incomplete, its statistics over the seeds it has. An unfinished run without agent.pt is
    refused unless --force."""
    config = CompareConfig(
        task=task,
        seeds=_seeds(seeds),
        steps=steps,
        out=str(out),
        only_rows=_names(only_rows),
        only_seeds=_seeds(only_seeds, "--only-seeds"),
        source_run=str(source) if source is not None else None,
        model=str(model) if model is not None else None,
        proposal=str(proposal) if proposal is not None else None,
        anneal_steps=anneal_steps,
        rows=_names(rows),
        extra=tuple(ctx.args),
        task_config=task_config(None, _config_items(list(ctx.args))),
        jobs=jobs,
        final_episodes=final_episodes,
        reuse_from=str(reuse_from) if reuse_from is not None else None,
    )

    progress = StudyProgress(config, steps)

    def callback(event: str, job) -> None:
        text = {
            "skip": "done, skipped",
            "start": "started"
            + {"resume": " (resumed)", "restart": " over (--force)"}.get(job.state, ""),
            "done": "finished",
            "failed": f"FAILED (exit {job.returncode}; log {job.log})",
            "later": "not in this sitting",
            "reused": f"finished run copied from {job.reuse_from}",
            "not-reused": f"not reused: {job.not_reused}",
            "missing": "not finished",
        }[event]
        progress.event(event, job, f"{job.row.name} seed {job.seed}: {text}")

    try:
        result = compare(
            config,
            resume=resume,
            dry_run=dry_run,
            force=force,
            table_only=table_only,
            callback=callback,
        )
    finally:
        progress.close()
    if dry_run:
        typer.echo(describe(result.jobs), nl=False)
        return
    typer.echo(markdown(result.table, result.table["title"]), nl=False)
    for line in seed_counts(result.jobs):
        console.print(line, highlight=False)
    for path in result.table["files"]:
        typer.echo(f"saved {path}")


def register(app: typer.Typer) -> None:
    app.command(
        "transfer-compare",
        short_help="The paper's transfer comparison: 8 rows x seeds, one table, one plot.",
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
    )(transfer_compare_command)
