"""`mbrl collect`: log episodes of a behaviour policy to an HDF5 file."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from .common import (
    ACTOR_CPUS_HELP,
    CONFIG_HELP,
    EPISODE_STEPS_HELP,
    RAY_HELP,
    WORKERS_HELP,
    at_least,
    console,
    capped_workers,
    output_file,
    print_json,
    task_config,
)
from .progress import Reporter
from mbrl_tools.stages.collect import POLICY_HELP, collect as collect_episodes
from mbrl_tools.data.logs import LogFile


def collect(
    task: str = typer.Option(..., "--task", help="Task name (see `mbrl tasks`)."),
    policy: str = typer.Option("gaussian:1.0", "--policy", help=POLICY_HELP),
    episodes: int = typer.Option(
        ..., "--episodes", help="Number of episodes in the file when done."
    ),
    out: Path = typer.Option(
        ..., "--out", help="HDF5 log file to write (refused if it exists, unless --resume)."
    ),
    seed: int = typer.Option(
        0, "--seed", help="Base seed; episode i uses a seed derived from (seed, i)."
    ),
    workers: Optional[int] = typer.Option(None, "--workers", help=WORKERS_HELP, show_default=False),
    ray: Optional[str] = typer.Option(
        None, "--ray", metavar="ADDRESS", help=RAY_HELP, show_default=False
    ),
    actor_cpus: Optional[float] = typer.Option(
        None, "--actor-cpus", help=ACTOR_CPUS_HELP, show_default=False
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue an interrupted file: keep its finished "
        "episodes and run the missing ones (same task, policy and seed).",
    ),
    episode_steps: Optional[int] = typer.Option(None, "--episode-steps", help=EPISODE_STEPS_HELP),
    config: Optional[list[str]] = typer.Option(None, "--config", help=CONFIG_HELP),
    json_output: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Run a behaviour policy on a task and log every step (observations, actions, rewards,
    discounts, physics and task state, behaviour log-probs) to an HDF5 file, one episode
    group at a time."""
    at_least("--episodes", episodes, 1)
    at_least("--seed", seed, 0)
    if workers is not None:
        at_least("--workers", workers, 1)
    workers = capped_workers(workers, ray)
    output_file(out, resume=resume, hint="pass --resume to continue it")
    config_dict = task_config(episode_steps, config)
    returns: list[float] = []
    steps = 0
    start = time.perf_counter()
    with Reporter(
        f"collect {task}",
        episodes,
        "episodes",
        start=_kept(out, episodes) if resume else 0,
        console=console,
    ) as reporter:

        def on_episode(episode) -> None:
            nonlocal steps
            steps += episode.length
            returns.append(episode.episode_return)
            rate = steps / max(time.perf_counter() - start, 1e-9)
            status = f"{rate:,.0f} steps/s  mean return {np.mean(returns):.1f}"
            reporter.update(
                reporter.start + len(returns),
                status,
                line=f"{len(returns)} episodes done: {status}",
            )

        result = collect_episodes(
            task,
            policy,
            episodes,
            out,
            seed=seed,
            workers=workers,
            resume=resume,
            task_config=config_dict,
            on_episode=on_episode,
            ray=ray,
            actor_cpus=actor_cpus,
        )
    elapsed = time.perf_counter() - start
    summary = LogFile(out).summary()
    run = {
        "ran_episodes": result["ran"],
        "kept_episodes": result["skipped"],
        "run_steps": steps,
        "seconds": round(elapsed, 2),
        "steps_per_second": round(steps / elapsed, 1) if steps else None,
    }
    if json_output:
        print_json({"run": run, "log": summary})
        return
    ret = summary["return"]
    typer.echo(
        f"{out}: {summary['episodes']} episodes, {summary['steps']} steps of {task} "
        f"(this run: {run['ran_episodes']} episodes, {steps} steps in {elapsed:.1f} s"
        + (f", {run['steps_per_second']:,.0f} steps/s" if steps else "")
        + ")"
    )
    if ret["mean"] is not None:
        typer.echo(
            f"return: mean {ret['mean']:.2f} ± {ret['stderr'] or 0:.2f} (s.e.), "
            f"min {ret['min']:.2f}, max {ret['max']:.2f}"
        )


def _kept(out: Path, episodes: int) -> int:
    """Finished episodes an existing log already has (a --resume's start; 0 if it cannot be read:
    the stage then says why)."""
    try:
        return min(len(LogFile(out)), episodes) if out.is_file() else 0
    except Exception:  # a damaged log: the stage refuses it with its own message
        return 0


def register(app: typer.Typer) -> None:
    app.command(
        "collect",
        short_help="Log episodes of a behaviour policy (noise, proposal or planner) to HDF5.",
    )(collect)
