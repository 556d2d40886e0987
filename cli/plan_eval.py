"""`mbrl plan-eval`: planner results tables (the paper's Table 1 and parameter sweeps)."""

from __future__ import annotations

import functools
import inspect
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
    precision_help,
    task_config,
)
from .progress import Reporter
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock
from mbrl_tools.stages.plan_eval import (
    MODEL_PLANNERS,
    PLANNER_DEFAULTS,
    PLANNER_NAMES,
    SWEPT_PARAMETERS,
    TABLE_PLANNERS,
    plan_rows,
    rows_to_keep,
    run_plan_eval,
)
from mbrl_tools.stages.plan_eval.reuse import kept_episodes


def _list(text: str | None, kind: type, option: str) -> list | None:
    if text is None:  # not given: the budget's (or the planner's default)
        return None
    try:
        values = [kind(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError:
        raise MbrlError(
            f"{option} expects comma-separated {kind.__name__} values, got {text!r}"
        ) from None
    if not values:
        raise MbrlError(f"{option} needs at least one value")
    return values


def _output_paths(out: Path) -> tuple[Path, Path]:
    if out.suffix == ".json":
        return out, out.with_suffix(".md")
    return out / "results.json", out / "results.md"


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _with_planner_options(command):
    """`command` with one comma-list option per planner parameter of `SWEPT_PARAMETERS` (made from
    the planners' registry: `--iterations`, `--mppi-noise`, ..., `--terminated`, after
    --temperature), passed to it as `parameters` {name: text}: a planner's new parameter is on
    the command line, with its default and help, without editing this file; its config class
    validates the values."""
    signature = inspect.signature(command)
    params = [p for p in signature.parameters.values() if p.name != "parameters"]
    at = [p.name for p in params].index("temperature") + 1
    extra = [
        inspect.Parameter(
            name,
            inspect.Parameter.POSITIONAL_OR_KEYWORD,
            annotation="str",
            default=typer.Option(
                str(default),
                _option(name),
                help=f"{help}; comma list to sweep.",
                metavar="|".join(choices) if choices else None,
            ),
        )
        for name, _, default, help, choices in SWEPT_PARAMETERS
    ]

    @functools.wraps(command)
    def with_options(**options):
        parameters = {name: options.pop(name) for name, *_ in SWEPT_PARAMETERS}
        return command(**options, parameters=parameters)

    with_options.__signature__ = signature.replace(parameters=params[:at] + extra + params[at:])
    with_options.__annotations__ = {**command.__annotations__, **{p.name: "str" for p in extra}}
    return with_options


@_with_planner_options
def plan_eval(
    task: str = typer.Option(..., "--task", help="Task name (see `mbrl tasks`)."),
    planner: str = typer.Option(
        PLANNER_DEFAULTS.planner,
        "--planner",
        help=f"{', '.join(PLANNER_NAMES[:-1])} or {PLANNER_NAMES[-1]} "
        "(none: the proposal alone); comma list to sweep.",
    ),
    model: str = typer.Option(
        "ground-truth",
        "--model",
        help="ground-truth (the simulator) or a dynamics checkpoint "
        "from `mbrl train-model`; comma list to sweep.",
    ),
    proposal: str = typer.Option(
        "gaussian:1.0",
        "--proposal",
        help="gaussian:STD (zero mean) or a proposal checkpoint "
        "from `mbrl train-proposal`; comma list to sweep (gaussian:0.5,1,2 sweeps stds).",
    ),
    episodes: int = typer.Option(
        10,
        "--episodes",
        help="Episodes per row (the same seeds for every row; the paper averaged 100).",
    ),
    budget: str = typer.Option(
        "cheap",
        "--budget",
        help="Planner compute: cheap (the learning runs' S 250, H 10, the "
        "task's τ: 0.1 on Ant walking, 0.01 elsewhere; --table Gaussian std 1) or paper (Table 1: "
        "S 2000, H 30; inside --table SMC τ 0.001,0.01,0.1 and Gaussian std 0.5,1,2 swept, best "
        "per row). --samples, --horizon, --temperature, --gaussian-std override it. Recorded in "
        "the results.",
    ),
    horizon: Optional[str] = typer.Option(
        None,
        "--horizon",
        help="Planning horizon H (default: the budget's); comma list to sweep.",
        show_default=False,
    ),
    samples: Optional[str] = typer.Option(
        None,
        "--samples",
        help="Particles / candidate sequences S (default: the budget's); comma list to sweep.",
        show_default=False,
    ),
    temperature: Optional[str] = typer.Option(
        None,
        "--temperature",
        help="SMC temperature τ (default: the budget's, else the task's); comma list to sweep.",
        show_default=False,
    ),
    reward: str = typer.Option(
        "task",
        "--reward",
        help="Score particles with the task or the planner reward. Learned "
        "models predict observations only: task works where observations determine the task reward "
        "(walking); GTTP needs planner.",
    ),
    ground_truth_reward: Optional[str] = typer.Option(
        None,
        "--ground-truth-reward",
        help="task or planner: the reward "
        "of the simulator rows only (default: --reward's). On GTTP, "
        "`--reward planner --ground-truth-reward task` lets the simulator "
        "rows use the task reward while learned rows use the planner "
        "reward.",
        show_default=False,
    ),
    table: bool = typer.Option(
        False,
        "--table",
        help="Run the paper's Table 1 rows: Gaussian and pre-trained proposal, "
        "each alone and with ground truth / learned model x CEM / SMC, plus the near-optimal "
        "row (the agent run whose data trained --model / --proposal, from their lineage). Needs "
        "--model CKPT and --proposal CKPT; --gaussian-std sets the Gaussian rows.",
    ),
    agent_run: Optional[str] = typer.Option(
        None,
        "--agent-run",
        help="--table: the finetune run directory (comma list: several) of the agent whose "
        "data trained --model / --proposal, for the near-optimal row, where their recorded "
        "lineage no longer leads to it (made on another machine): its last evaluation, and "
        "its policy at that step run on these episodes.",
        show_default=False,
    ),
    table_planners: str = typer.Option(
        ",".join(TABLE_PLANNERS),
        "--table-planners",
        help=f"The planners of the --table rows: any of {', '.join(MODEL_PLANNERS)}.",
    ),
    gaussian_std: Optional[str] = typer.Option(
        None,
        "--gaussian-std",
        help="Std(s) of the Gaussian proposal in --table "
        "rows (default: the budget's, 1 or 0.5,1,2); a comma list is swept, "
        "best per row.",
        show_default=False,
    ),
    precision: str = typer.Option(
        "auto",
        "--precision",
        help="Learned-model network precision: "
        + precision_help(
            "the pick is printed after the table",
            "a results file",
            "the learned model's steps in the fused bf16 step; rows agree with fp32 within "
            "their standard errors",
        ),
    ),
    compile: bool = typer.Option(
        False,
        "--compile",
        help="torch.compile the learned-model step (seconds of warm-up per worker process).",
    ),
    device: str = typer.Option(
        "cpu",
        "--device",
        help="Where learned models and their proposals run: cpu, "
        "cuda, cuda:N or auto (the simulator always steps on the CPU).",
    ),
    workers: Optional[int] = typer.Option(
        None,
        "--workers",
        help=WORKERS_HELP + " Episodes of all rows are spread over them.",
        show_default=False,
    ),
    ray: Optional[str] = typer.Option(
        None, "--ray", metavar="ADDRESS", help=RAY_HELP, show_default=False
    ),
    actor_cpus: Optional[float] = typer.Option(
        None, "--actor-cpus", help=ACTOR_CPUS_HELP, show_default=False
    ),
    seed: int = typer.Option(
        0, "--seed", help="Base seed; episode i of every row uses a seed derived from (seed, i)."
    ),
    episode_steps: Optional[int] = typer.Option(None, "--episode-steps", help=EPISODE_STEPS_HELP),
    config: Optional[list[str]] = typer.Option(None, "--config", help=CONFIG_HELP),
    out: Path = typer.Option(
        Path("results"),
        "--out",
        help="Results directory (results.json + results.md), "
        "or a .json path (the .md goes beside it).",
    ),
    json_output: bool = typer.Option(
        False, "--json", help="Print the results JSON instead of the table."
    ),
    force: bool = typer.Option(False, "--force", help="Replace existing results files at --out."),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Keep the rows of the results at --out that this run would repeat (same task, "
        "task config, seed and planner configuration; models and proposals compared "
        "by content, not path), run only the others, and rewrite the files with this run's "
        "rows: a table built over several sittings. A larger --episodes than the file's adds "
        "the missing episodes to kept rows (fewer is refused). Kept rows say which run made them "
        "('reused'); earlier rows this run does not plan are named in a warning before any "
        "episode, and left out.",
    ),
    parameters: Optional[
        dict
    ] = None,  # the other planner parameters' options (`_with_planner_options`)
) -> None:
    """Evaluate planners (--planner) on the simulator or a learned model, warm-started
    by a Gaussian or a learned proposal; prints and saves a table of returns (mean ±
    standard error over episodes) and planning time per action, one row per configuration,
    with the budget that made it."""
    at_least("--episodes", episodes, 1)
    if workers is not None:
        at_least("--workers", workers, 1)
    workers = capped_workers(workers, ray)
    at_least("--seed", seed, 0)
    if resume and force:
        raise MbrlError("--resume and --force exclude each other: keep the rows or replace them")
    json_path, md_path = _output_paths(out)
    for path in (json_path, md_path):  # before any work: results are never lost after the episodes
        output_file(path, force=force, resume=resume)
    config_dict = task_config(episode_steps, config)
    given = (
        parameters
        if parameters is not None
        else {name: str(default) for name, _, default, *_ in SWEPT_PARAMETERS}
    )
    sweeps = {
        "samples": _list(samples, int, "--samples"),
        "horizon": _list(horizon, int, "--horizon"),
        "temperature": _list(temperature, float, "--temperature"),
        **{name: _list(given[name], kind, _option(name)) for name, kind, *_ in SWEPT_PARAMETERS},
    }
    from .common import resolve_device

    plan = plan_rows(
        task,
        table=table,
        agent_runs=_list(agent_run, str, "--agent-run") or [],
        episodes=episodes,
        budget=budget,
        model=model,
        proposal=proposal,
        planners=None if table else _list(planner, str, "--planner"),
        table_planners=_list(table_planners, str, "--table-planners"),
        gaussian_std=_list(gaussian_std, float, "--gaussian-std"),
        sweeps=sweeps,
        reward=reward,
        ground_truth_reward=ground_truth_reward,
        precision=precision,
        compile=compile,
        device=resolve_device(device),
        outputs=(json_path, md_path),
    )
    from mbrl_tools.core.precision import bf16_warning

    # (auto never resolves to bf16 where bf16 is emulated: only the explicit request warns)
    if model != "ground-truth" and (warning := bf16_warning(precision, plan.device)):
        typer.echo(warning, err=True)  # every row was built: the work goes ahead, only slowly
    with OutputLock(json_path):
        for path in (
            json_path,
            md_path,
        ):  # again under the lock: a run that finished meanwhile is not overwritten
            output_file(path, force=force, resume=resume)
        kept, dropped = (
            rows_to_keep(json_path, task, config_dict, plan.rows, episodes=episodes, seed=seed)
            if resume
            else ({}, [])
        )
        if dropped:  # before any episode: a Ctrl-C now loses nothing
            typer.echo(
                f"warning: --resume: {len(dropped)} row(s) of {json_path} are not kept by this run and "
                f"will be left out of the rewritten files: {'; '.join(dropped)}",
                err=True,
            )
        _run(
            task,
            plan,
            episodes,
            seed,
            (workers, ray, actor_cpus),
            config_dict,
            json_path,
            md_path,
            json_output,
            kept,
        )
    if (
        model != "ground-truth"
    ):  # after the work: before it, stderr holds nothing but a possible error
        from mbrl_tools.core.precision import cpu_isa, resolve_precision

        console.print(
            f"learned-model precision: {resolve_precision(precision, plan.device)} (requested "
            f"{precision}; CPU {cpu_isa()})",
            highlight=False,
        )


def _run(
    task, plan, episodes, seed, backend, config_dict, json_path, md_path, json_output, kept
) -> None:
    """The stage's episodes under a progress bar (a line per finished row in logs), then the table."""
    start = time.perf_counter()
    rows = plan.rows
    to_run = [episodes - (kept_episodes(kept[r]) if r in kept else 0) for r in range(len(rows))]
    rows_to_run = sum(1 for n in to_run if n)
    if kept:
        extended = sum(1 for r in kept if to_run[r])
        console.print(
            f"--resume: {len(kept)} of {len(rows)} rows kept from {json_path}"
            + (f" ({extended} of them extended to {episodes} episodes)" if extended else "")
            + f", {rows_to_run} to run",
            highlight=False,
        )
    with Reporter(
        f"plan-eval {task}",
        sum(to_run),
        "episodes",
        start=0,
        console=console,
    ) as reporter:
        done = [[] for _ in rows]

        agent_done = []

        def on_episode(row: int | None, episode) -> None:
            if row is None:  # the near-optimal agent's policy on the same episodes
                agent_done.append(episode.episode_return)
                reporter.update(
                    sum(map(len, done)) + len(agent_done),
                    f"near-optimal agent, last return {episode.episode_return:.1f}",
                )
                return
            done[row].append(episode.episode_return)
            status = f"{len(rows)} rows, last return {episode.episode_return:.1f}"
            if len(done[row]) < to_run[row]:
                reporter.update(sum(map(len, done)), status)
            else:  # every finished row is shown (in logs with the time left, on a terminal above the bar)
                reporter.update(
                    sum(map(len, done)),
                    status,
                    always=True,
                    line=f"row {sum(len(d) == n for d, n in zip(done, to_run) if n)}/"
                    f"{rows_to_run} done: "
                    f"{rows[row].label}: mean return {np.mean(done[row]):.2f}"
                    + (
                        f" over episodes {episodes - to_run[row]}-{episodes - 1} "
                        if row in kept
                        else " "
                    )
                    + f"({time.perf_counter() - start:.0f} s)",
                )

        workers, ray, actor_cpus = backend
        results, text, markdown = run_plan_eval(
            task,
            plan,
            episodes,
            seed=seed,
            workers=workers,
            ray=ray,
            actor_cpus=actor_cpus,
            task_config=config_dict,
            json_path=json_path,
            md_path=md_path,
            on_episode=on_episode,
            on_agent_episodes=reporter.extend,
            kept=kept,
        )
    if json_output:
        print(text)
    else:
        print(markdown)
        print(f"saved {json_path} and {md_path}")
    for r in results["rows"]:
        if r.get("nonfinite_particles") or r.get("planner_fallbacks"):
            typer.echo(
                f"warning: {r['label']} ({r['policy_spec']}): {r['nonfinite_particles']} non-finite "
                f"particle(s), planner fell back to the proposal at {r.get('planner_fallbacks', 0)} step(s)",
                err=True,
            )


def register(app: typer.Typer) -> None:
    app.command(
        "plan-eval",
        short_help="Planner results table: SMC/CEM/MPPI x simulator/learned model x proposal.",
    )(plan_eval)
