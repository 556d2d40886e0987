"""`mbrl plan-eval`: planner results tables (the paper's Table 1 and parameter sweeps)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from cli.common import (ACTOR_CPUS_HELP, CONFIG_HELP, EPISODE_STEPS_HELP, RAY_HELP, WORKERS_HELP, at_least, console,
                        number, output_file, progress, task_config)
from mbrl_tools.core.artifacts import make_metadata, parent_record
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import OutputLock, atomic_write_text, dumps_json
from mbrl_tools.stages.plan_eval import evaluate, sweep_rows, table_rows, to_markdown
from mbrl_tools.agents.builder import PlannerSpec
from mbrl_tools.planners.config import PlannerConfig

_D = PlannerConfig()  # the one default of every planner parameter


def _list(text: str, kind: type, option: str) -> list:
    try:
        values = [kind(v.strip()) for v in text.split(",") if v.strip()]
    except ValueError:
        raise MbrlError(f"{option} expects comma-separated {kind.__name__} values, got {text!r}") from None
    if not values:
        raise MbrlError(f"{option} needs at least one value")
    return values


def _proposals(text: str) -> list[str]:
    """Comma-separated proposals; `gaussian:0.5,1,2` is shorthand for three Gaussian stds."""
    out: list[str] = []
    for item in [v.strip() for v in text.split(",") if v.strip()]:
        if out and out[-1].startswith("gaussian:") and item.replace(".", "", 1).isdigit():
            out.append(f"gaussian:{item}")
        else:
            out.append(item)
    return out


def _output_paths(out: Path) -> tuple[Path, Path]:
    if out.suffix == ".json":
        return out, out.with_suffix(".md")
    return out / "results.json", out / "results.md"


def plan_eval(
    task: str = typer.Option(..., "--task", help="Task name (see `mbrl tasks`)."),
    planner: str = typer.Option("smc", "--planner", help="smc, cem or none (proposal alone); comma list to sweep."),
    model: str = typer.Option("ground-truth", "--model", help="ground-truth (the simulator) or a dynamics checkpoint "
                              "from `mbrl train-model`; comma list to sweep."),
    proposal: str = typer.Option("gaussian:1.0", "--proposal", help="gaussian:STD (zero mean) or a proposal checkpoint "
                                 "from `mbrl train-proposal`; comma list to sweep (gaussian:0.5,1,2 sweeps stds)."),
    episodes: int = typer.Option(10, "--episodes", help="Episodes per row (the same seeds for every row)."),
    horizon: str = typer.Option(str(_D.horizon), "--horizon", help="Planning horizon H; comma list to sweep."),
    samples: str = typer.Option(str(_D.samples), "--samples", help="Particles / candidate sequences S; comma list to sweep."),
    temperature: str = typer.Option(str(_D.temperature), "--temperature", help="SMC temperature τ; comma list to sweep."),
    iterations: str = typer.Option(str(_D.iterations), "--iterations", help="CEM iterations I; comma list to sweep."),
    elite: str = typer.Option(str(_D.elite), "--elite", help="CEM elite fraction E; comma list to sweep."),
    sigma: str = typer.Option(str(_D.sigma), "--sigma", help="CEM initial std σ_init; comma list to sweep."),
    discount: str = typer.Option(str(_D.discount), "--discount", help="Discount γ of CEM's return (SMC: with a value function only); comma list to sweep."),
    reward: str = typer.Option("task", "--reward", help="Score particles with the task or the planner reward. Learned "
                               "models predict observations only: task works where observations determine the task reward "
                               "(walking); GTTP needs planner."),
    table: bool = typer.Option(False, "--table", help="Run the paper's Table 1 rows: Gaussian and pre-trained proposal, "
                               "each alone and with ground truth / learned model x CEM / SMC. Needs --model CKPT and "
                               "--proposal CKPT; --gaussian-std sets the Gaussian rows."),
    gaussian_std: float = typer.Option(1.0, "--gaussian-std", help="Std of the Gaussian proposal in --table rows."),
    precision: str = typer.Option("fp32", "--precision", help="Learned-model network precision: fp32 (default; "
                                  "reproduces earlier results), bf16, or auto (bf16 where the CPU has AMX-BF16)."),
    compile: bool = typer.Option(False, "--compile", help="torch.compile the learned-model step (seconds of "
                                 "warm-up per worker process)."),
    device: str = typer.Option("cpu", "--device", help="Where learned models and their proposals run: cpu, "
                               "cuda, cuda:N or auto (the simulator always steps on the CPU)."),
    workers: Optional[int] = typer.Option(None, "--workers", help=WORKERS_HELP + " Episodes of all rows are "
                                          "spread over them.", show_default=False),
    ray: Optional[str] = typer.Option(None, "--ray", metavar="ADDRESS", help=RAY_HELP, show_default=False),
    actor_cpus: Optional[float] = typer.Option(None, "--actor-cpus", help=ACTOR_CPUS_HELP, show_default=False),
    seed: int = typer.Option(0, "--seed", help="Base seed; episode i of every row uses a seed derived from (seed, i)."),
    episode_steps: Optional[int] = typer.Option(None, "--episode-steps", help=EPISODE_STEPS_HELP),
    config: Optional[list[str]] = typer.Option(None, "--config", help=CONFIG_HELP),
    out: Path = typer.Option(Path("results"), "--out", help="Results directory (results.json + results.md), "
                             "or a .json path (the .md goes beside it)."),
    json_output: bool = typer.Option(False, "--json", help="Print the results JSON instead of the table."),
    force: bool = typer.Option(False, "--force", help="Replace existing results files at --out."),
) -> None:
    """Evaluate planners (SMC, CEM) on the simulator or a learned model, warm-started by a
    Gaussian or a learned proposal; prints and saves a table of returns (mean ± standard
    error over episodes) and planning time per action, one row per configuration."""
    at_least("--episodes", episodes, 1)
    if workers is not None:
        at_least("--workers", workers, 1)
    at_least("--seed", seed, 0)

    number("--gaussian-std", gaussian_std, 0.0, low_open=True)
    json_path, md_path = _output_paths(out)
    for path in (json_path, md_path):  # before any work: results are never lost after the episodes
        output_file(path, force=force)
    config_dict = task_config(episode_steps, config)
    sweeps = {"samples": _list(samples, int, "--samples"), "horizon": _list(horizon, int, "--horizon"),
              "temperature": _list(temperature, float, "--temperature"),
              "iterations": _list(iterations, int, "--iterations"), "elite": _list(elite, float, "--elite"),
              "sigma": _list(sigma, float, "--sigma"), "discount": _list(discount, float, "--discount")}
    from cli.common import resolve_device

    base = PlannerSpec(reward=reward, precision=precision, compile=int(compile), device=resolve_device(device))
    if table:
        rows = table_rows(base, model, proposal, f"gaussian:{gaussian_std}", sweeps)
    else:
        sweeps.update(planner=_list(planner, str, "--planner"), model=_list(model, str, "--model"),
                      proposal=_proposals(proposal))
        rows = sweep_rows(base, sweeps)
    with OutputLock(json_path):
        for path in (json_path, md_path):  # again under the lock: a run that finished meanwhile is not overwritten
            output_file(path, force=force)
        _run(task, rows, episodes, seed, (workers, ray, actor_cpus), config_dict, json_path, md_path, json_output)
    if model != "ground-truth":  # after the work: before it, stderr holds nothing but a possible error
        from mbrl_tools.core.precision import cpu_isa, resolve_precision

        console.print(f"learned-model precision: {resolve_precision(precision, base.device)} (requested {precision}; "
                      f"CPU {cpu_isa()})", highlight=False)


def _parents(rows) -> list[dict]:
    """Lineage of a results file: every model and proposal checkpoint its rows used."""
    from pathlib import Path as _P

    parents, seen = [], set()
    for row in rows:
        for kind, text in (("dynamics-model", row.spec.model), ("proposal", row.spec.proposal)):
            if text not in seen and text != "ground-truth" and not text.startswith("gaussian:") and _P(text).is_file():
                seen.add(text)
                parents.append(parent_record(text, kind))
    return parents


def _run(task, rows, episodes, seed, backend, config_dict, json_path, md_path, json_output) -> None:
    start = time.perf_counter()
    returns: list[float] = []
    with progress() as bar:
        handle = bar.add_task(f"plan-eval {task}", total=len(rows) * episodes, status=f"{len(rows)} rows")

        done = [[] for _ in rows]

        def on_episode(row: int, episode) -> None:
            returns.append(episode.episode_return)
            done[row].append(episode.episode_return)
            bar.update(handle, advance=1, status=f"{len(rows)} rows, last return {episode.episode_return:.1f}")
            if len(done[row]) == episodes and not console.is_terminal:  # logs get a line per row
                console.print(f"row {sum(len(d) == episodes for d in done)}/{len(rows)} done: {rows[row].label}: "
                              f"mean return {np.mean(done[row]):.2f} ({time.perf_counter() - start:.0f} s)",
                              highlight=False)

        workers, ray, actor_cpus = backend
        results = evaluate(task, rows, episodes, seed=seed, workers=workers, ray=ray, actor_cpus=actor_cpus,
                           task_config=config_dict, on_episode=on_episode)
    results["metadata"] = make_metadata("plan-eval results", task, results["task_spec"], parents=_parents(rows),
                                        seeds={"base_seed": seed}, seconds=round(time.perf_counter() - start, 1))
    text = dumps_json(results)
    atomic_write_text(json_path, text)
    markdown = to_markdown(results)
    if len({r["label"] for r in results["rows"]}) < len(results["rows"]):
        markdown += "\n" + to_markdown(results, best_only=True)
    atomic_write_text(md_path, markdown)
    if json_output:
        print(text)
    else:
        print(markdown)
        print(f"saved {json_path} and {md_path}")
    for r in results["rows"]:
        if r.get("nonfinite_particles") or r.get("planner_fallbacks"):
            typer.echo(f"warning: {r['label']} ({r['policy_spec']}): {r['nonfinite_particles']} non-finite "
                       f"particle(s), planner fell back to the proposal at {r.get('planner_fallbacks', 0)} step(s)",
                       err=True)


def register(app: typer.Typer) -> None:
    app.command("plan-eval", short_help="Planner results table: SMC/CEM x simulator/learned model x proposal.")(plan_eval)
