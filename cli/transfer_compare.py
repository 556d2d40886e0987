"""`mbrl transfer-compare`: the paper's transfer comparison (8 rows x seeds), one table and one plot."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from cli.common import console, task_config
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.runs_table import FINAL_EPISODES, markdown
from mbrl_tools.stages.transfer_compare import ROW_NAMES, CompareConfig, compare, describe


def _seeds(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise MbrlError(f"--seeds expects comma-separated integers, e.g. 0,1, got {text!r}") from None


def _config_items(extra: list[str]) -> list[str]:
    """The --config KEY=VALUE items among the finetune options after `--` (the target task's options)."""
    items = []
    for i, arg in enumerate(extra):
        if arg == "--config" and i + 1 < len(extra):
            items.append(extra[i + 1])
        elif arg.startswith("--config="):
            items.append(arg.split("=", 1)[1])
    return items


def transfer_compare_command(
    ctx: typer.Context,
    task: str = typer.Option(..., "--task", help="Target task (see `mbrl tasks`)."),
    out: Path = typer.Option(..., "--out", help="Comparison directory: runs/ROW/seedS, logs/, compare.json, "
                             "table.json, table.md, curves.png."),
    steps: int = typer.Option(..., "--steps", help="Environment steps of every run."),
    source: Optional[Path] = typer.Option(None, "--source", help="Source run directory (an mpc-* finetune run, "
                                          "with proposal.pt for the proposal rows: --train-proposal).",
                                          show_default=False),
    model: Optional[Path] = typer.Option(None, "--model", help="Source dynamics-model checkpoint (instead of "
                                         "--source).", show_default=False),
    proposal: Optional[Path] = typer.Option(None, "--proposal", help="Source task-agnostic proposal checkpoint "
                                            "(default with --source: its proposal.pt).", show_default=False),
    seeds: str = typer.Option("0,1", "--seeds", help="Seeds of every row, comma-separated."),
    anneal_steps: Optional[int] = typer.Option(None, "--anneal-steps", help="Proposal rows: the mixture weight "
                                               "goes 1 -> 0 over M learner steps (transfer's default if not "
                                               "given).", show_default=False),
    rows: str = typer.Option(",".join(ROW_NAMES), "--rows", help="The rows to run, comma-separated."),
    jobs: int = typer.Option(1, "--jobs", help="Runs at once (child processes; each gets OMP_NUM_THREADS=1 "
                             "unless it is set)."),
    final_episodes: int = typer.Option(FINAL_EPISODES, "--final-episodes", help="Table: the actor's final return "
                                       "is the mean over this many last episodes."),
    resume: bool = typer.Option(False, "--resume", help="Continue a comparison in --out: finished runs are "
                                "skipped, unfinished ones resumed (bit-for-bit), missing ones started."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the commands (and each run's state); run nothing."),
) -> None:
    """Run the paper's transfer comparison for one source -> target pair with the same seeds:
    MPO+BC and MPC+MPO+BC from scratch, +Finetune and +Frozen model transfer, each with and
    without proposal transfer (`--rows` for a subset), as `mbrl finetune` / `mbrl transfer`
    child processes; then one table (final and area-under-curve returns of the actor and the
    amortized policy, mean ± standard error over seeds) and one plot. Finetune options for
    every row go after `--`, e.g. `-- --episode-steps 200 --bc-weight 0.1`."""
    config = CompareConfig(task=task, seeds=_seeds(seeds), steps=steps, out=str(out),
                           source_run=str(source) if source is not None else None,
                           model=str(model) if model is not None else None,
                           proposal=str(proposal) if proposal is not None else None, anneal_steps=anneal_steps,
                           rows=tuple(r.strip() for r in rows.split(",") if r.strip()), extra=tuple(ctx.args),
                           task_config=task_config(None, _config_items(list(ctx.args))),
                           jobs=jobs, final_episodes=final_episodes)

    def callback(event: str, job) -> None:
        text = {"skip": "done, skipped", "start": "started" + (" (resumed)" if job.state == "resume" else ""),
                "done": "finished", "failed": f"FAILED (exit {job.returncode}; log {job.log})"}[event]
        console.print(f"{job.row.name} seed {job.seed}: {text}", highlight=False)

    result = compare(config, resume=resume, dry_run=dry_run, callback=callback)
    if dry_run:
        typer.echo(describe(result.jobs), nl=False)
        return
    typer.echo(markdown(result.table, result.table["title"]), nl=False)
    for path in result.table["files"]:
        typer.echo(f"saved {path}")


def register(app: typer.Typer) -> None:
    app.command("transfer-compare", short_help="The paper's transfer comparison: 8 rows x seeds, one table, one plot.",
                context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(
        transfer_compare_command)
