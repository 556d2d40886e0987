"""`mbrl finetune`: learn a policy with MPO or MPO+BC from its own actors' data."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any, Callable, Optional

import typer

from .common import (
    ACTOR_CPUS_HELP,
    CONFIG_HELP,
    EPISODE_STEPS_HELP,
    RAY_HELP,
    console,
    parse_hidden,
    precision_help,
    task_config,
)
from .progress import Reporter
from .tensorboard import run_sink
from .wandb_sink import run_sink as wandb_run_sink
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.validation import check_episode_steps
from mbrl_tools.stages.finetune import DEFAULT_BC_WEIGHT, FILES, FinetuneConfig, MPOConfig, finetune
from mbrl_tools.stages.plan_eval import MODEL_PLANNERS

_D = FinetuneConfig(task="")
_M = MPOConfig()
_RESUMABLE = (
    ", ".join(f"--{n.replace('_', '-')}" for n in FinetuneConfig.RESUMABLE[:-1])
    + f" and --{FinetuneConfig.RESUMABLE[-1].replace('_', '-')}"
)


def _hidden(text: Optional[str], option: str) -> Optional[tuple[int, ...]]:
    if text is None:
        return None
    try:
        return parse_hidden(text)
    except Exception as exc:  # parse_hidden names --hidden; say which option it was
        raise type(exc)(str(exc).replace("--hidden", option)) from None


def _mpo_options(items: Optional[list[str]]) -> dict:
    """--mpo KEY=VALUE items -> dict (values parsed as JSON when they can be)."""
    try:
        return task_config(None, items)
    except Exception as exc:
        raise type(exc)(str(exc).replace("--config", "--mpo")) from None


MAX_BATCH_STEPS = 1 << 20  # --batch-size x --sequence-length (the paper's 256 x 10 = 2,560)


def check_learner_sizes(o: dict) -> None:
    """Sizes bounded before any work (issue 30): an episode's length, and a learner batch's
    steps (each is evaluated with the MPO action samples through the critic at once)."""
    if o.get("episode_steps") is not None:
        check_episode_steps(o["episode_steps"])
    batch, length = o.get("batch_size"), o.get("sequence_length")
    if isinstance(batch, int) and isinstance(length, int) and batch * length > MAX_BATCH_STEPS:
        raise MbrlError(
            f"--batch-size x --sequence-length = {batch} x {length} = {batch * length:.3g} steps per "
            f"learner batch: at most {MAX_BATCH_STEPS:,} (2^20; the paper's is 256 x 10)"
        )


# How an option's value becomes its FinetuneConfig field (the field of the same name, or
# OPTION_OF's); every other option passes through unchanged. `tests/cli/test_finetune_options.py`
# checks that each option of `finetune_command` is one field and each field one option.
OPTION_OF = {"task_config": "config"}  # field -> option
COMMAND_ONLY = ("out", "resume", "force")  # options of the command, not of the run
_path = lambda value: None if value is None else str(value)  # noqa: E731
_CONVERT: dict[str, Callable[[Any], Any]] = {
    "task_config": lambda items: dict(task_config(None, items)),
    "critic_hidden": lambda text: _hidden(text, "--critic-hidden"),
    "policy_hidden": lambda text: _hidden(text, "--policy-hidden"),
    "model_hidden": lambda text: _hidden(text, "--model-hidden"),
    "mpo": lambda items: _mpo_options(items),
    "policy": _path,
    "model": _path,
    "model_eval_data": _path,
    "proposal": _path,
}


def _recorded_precision(o: dict) -> str | None:
    """The precision the run in --out (or the default run directory) recorded, or None.

    On --resume an `auto` (not given) precision is the run's own, as an unset value bootstrap
    is: `auto` picks by the machine, and a resume on another machine or --device (bf16 where
    the run used fp32) would otherwise be refused; a precision given is checked as given."""
    from types import SimpleNamespace

    from mbrl_tools.stages.finetune import default_out, run_directory

    out = o.get("out")
    if out is None:
        out = default_out(SimpleNamespace(task=o["task"], variant=o["variant"], seed=o["seed"]))
    recorded = run_directory(out).recorded_option("precision")
    return recorded if isinstance(recorded, str) else None


def config_from_options(o: dict) -> FinetuneConfig:
    """The FinetuneConfig of `finetune_command`'s options (by name; `mbrl transfer` reuses it)."""
    o = dict(o)
    check_learner_sizes(o)
    if o["device"].startswith("cuda"):
        from .common import resolve_device

        o["device"] = resolve_device(o["device"])
    if o["precision"] == "auto" and o.get("resume"):
        o["precision"] = _recorded_precision(o) or "auto"
    if (
        o["precision"] == "auto"
    ):  # decided here, by this machine's hardware; the run records the result
        from mbrl_tools.core.precision import resolve_precision

        o["precision"] = resolve_precision("auto", o["device"])
        if str(o["variant"]).startswith("mpc") and resolve_precision("auto", "cpu") == "fp32":
            o["precision"] = "fp32"  # MPC actors plan on the CPU, which would emulate bf16
    values = {}
    for f in fields(FinetuneConfig):
        option = OPTION_OF.get(f.name, f.name)
        if (
            option in o
        ):  # (`mbrl transfer` passes only what it has; the rest keep the config's defaults)
            convert = _CONVERT.get(f.name)
            values[f.name] = convert(o[option]) if convert is not None else o[option]
    return FinetuneConfig(**values)


def finetune_command(
    task: str = typer.Option(..., "--task", help="Task name (see `mbrl tasks`)."),
    variant: str = typer.Option(
        "mpo",
        "--variant",
        help="mpo (α 1, β 0, p_plan 0), mpo-bc (α 1, β --bc-weight, "
        "p_plan 0), mpc-mpo (α 1, β 0, p_plan 0.5) or mpc-mpo-bc (α 1, β, p_plan 0.5): "
        "the MPC variants learn a model and plan over it (SMC, the paper's, or --planner; paper section 5.2).",
    ),
    steps: int = typer.Option(
        _D.steps,
        "--steps",
        help="Environment steps to run to, counting those before a "
        "--resume; the episode in progress when they are reached is finished.",
    ),
    out: Optional[Path] = typer.Option(
        None,
        "--out",
        help="Run directory (" + ", ".join(FILES) + "); default "
        "runs/TASK-VARIANT-seedSEED. Refused if it exists, unless --resume or --force; one "
        "run at a time writes it (a second is refused).",
    ),
    seed: int = typer.Option(
        _D.seed,
        "--seed",
        help="Seed of everything: network init, learner and replay "
        "sampling, episode i's start and action noise (derived from (seed, i)).",
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue the run in --out from its last checkpoint (an "
        "episode boundary), bit-for-bit for one actor: what was written after it is "
        "dropped and runs again. Same task, variant and options; only "
        f"{_RESUMABLE} may change.",
    ),
    force: bool = typer.Option(
        False,
        "--force",
        help="Start over: delete the run in --out (only a run's own "
        "files; anything else there is refused) and run it fresh. Not with --resume.",
    ),
    epsilon: float = typer.Option(
        _M.epsilon, "--epsilon", help="MPO E-step KL bound ε (paper sweeps 0.1, 0.5)."
    ),
    epsilon_mean: float = typer.Option(
        _M.epsilon_mean,
        "--epsilon-mean",
        help="Per-dimension KL bound ε_μ on the policy mean (paper sweeps 5e-4..1e-2).",
    ),
    epsilon_std: float = typer.Option(
        _M.epsilon_std,
        "--epsilon-std",
        help="Per-dimension KL bound ε_Σ on the policy std (paper: 1e-5).",
    ),
    bc_weight: Optional[float] = typer.Option(
        None,
        "--bc-weight",
        help=f"β, weight of the BC loss on executed "
        f"actions (mpo-bc and mpc-mpo-bc; default {DEFAULT_BC_WEIGHT}; the paper "
        f"tuned it per task over 0.001, 0.01, 0.1, 1).",
        show_default=False,
    ),
    batch_size: int = typer.Option(
        _D.batch_size, "--batch-size", help="Sequences per learner step (paper: 256)."
    ),
    sequence_length: int = typer.Option(
        _D.sequence_length,
        "--sequence-length",
        help="Observations per sampled sequence, T (T-1 actions; paper: 10).",
    ),
    steps_per_update: Optional[int] = typer.Option(
        None,
        "--steps-per-update",
        help="Rate limit: actor steps per "
        "learner step (default: the paper's 16 on GTTP tasks, 8 "
        "otherwise).",
        show_default=False,
    ),
    replay_size: int = typer.Option(
        _D.replay_size,
        "--replay-size",
        help="Replay capacity in transitions (whole episodes, oldest dropped first).",
    ),
    min_replay: int = typer.Option(
        _D.min_replay,
        "--min-replay",
        help="Transitions collected before learning "
        "starts; then learner steps catch up to env steps / --steps-per-update.",
    ),
    eval_every: int = typer.Option(
        _D.eval_every,
        "--eval-every",
        help="Environment steps between evaluations "
        "of the policy mean (also at the start and the end; each rewrites policy.pt).",
    ),
    eval_episodes: int = typer.Option(
        _D.eval_episodes, "--eval-episodes", help="Fresh episodes per evaluation."
    ),
    snapshot_every: int = typer.Option(
        _D.snapshot_every,
        "--snapshot-every",
        help="Environment steps between "
        "snapshots: at those evaluations policy.pt (mpc-*: also model.pt, "
        "proposal.pt) is copied to snapshots/NAME-ENVSTEPS.pt, small files to "
        "commit and to log later with `collect --policy checkpoint:FILE`. A "
        "multiple of --eval-every; 0: none.",
    ),
    checkpoint_every: float = typer.Option(
        _D.checkpoint_every,
        "--checkpoint-every",
        metavar="SECONDS",
        help="Write agent.pt (atomically) at the first episode boundary this "
        "many seconds after the last write, and always at each evaluation and "
        "at the end; 0: after every episode. A kill loses at most this much "
        "work: --resume runs it again (the same bits with one actor). May "
        "change on --resume.",
    ),
    episode_steps: Optional[int] = typer.Option(None, "--episode-steps", help=EPISODE_STEPS_HELP),
    config: Optional[list[str]] = typer.Option(None, "--config", help=CONFIG_HELP),
    precision: str = typer.Option(
        "auto",
        "--precision",
        help=precision_help(
            "run.json records the pick; a --resume without --precision keeps the run's",
            "a run",
            "critic forwards under bfloat16 autocast, and the MPC actor's model rollouts in the "
            "fused bf16 step; losses, optimisers and integration stay fp32",
            auto_note="; MPC variants fp32 where the CPU's bf16 is not faster",
        ),
    ),
    critic_hidden: str = typer.Option(
        ",".join(map(str, _M.critic_hidden)),
        "--critic-hidden",
        help="Critic MLP layer sizes, comma-separated (paper: 512,512,256).",
    ),
    policy_hidden: Optional[str] = typer.Option(
        None,
        "--policy-hidden",
        help="Policy MLP layer sizes (default "
        f"{','.join(map(str, _M.policy_hidden))}, or the --policy "
        "checkpoint's).",
        show_default=False,
    ),
    actors: int = typer.Option(
        _D.actors,
        "--actors",
        help="Actor processes. 1: in-process and reproducible. "
        "N >= 2: N processes (Ray actors with --ray) fed the latest weights; which weights "
        "an episode uses depends on timing, so such runs are NOT reproducible.",
    ),
    ray: Optional[str] = typer.Option(
        None,
        "--ray",
        metavar="ADDRESS",
        help=RAY_HELP + " The actors become Ray "
        "actors (restarted by Ray if their process dies); the learner stays in this "
        "process.",
        show_default=False,
    ),
    actor_cpus: Optional[float] = typer.Option(
        None, "--actor-cpus", help=ACTOR_CPUS_HELP, show_default=False
    ),
    policy: Optional[Path] = typer.Option(
        None,
        "--policy",
        help="Start the policy from this checkpoint (a "
        "policy.pt of another run, or any proposal checkpoint over all of the "
        "task's observation groups).",
        show_default=False,
    ),
    metrics_every: int = typer.Option(
        _D.metrics_every,
        "--metrics-every",
        help="Learner steps per 'learner' line of metrics.jsonl (means over those steps).",
    ),
    device: str = typer.Option(
        _D.device,
        "--device",
        "--learner-device",
        help="Learner device: cpu, cuda, "
        "cuda:N (the learner runs in this process; actors act on the CPU).",
    ),
    compile: bool = typer.Option(
        False,
        "--compile",
        help="Evaluate the learner's target critic, the model's "
        "multi-step loss, and the MPC actor's learned-model planning step and value "
        "bootstrap V(s) under torch.compile (1.3-1.45x per learner step measured on "
        "CPU, about 3x per GTTP model step, 1.2x per plan with V(s); a minute or "
        "two of compiling at the start; may change on --resume).",
    ),
    p_plan: Optional[float] = typer.Option(
        None,
        "--p-plan",
        help="MPC variants: probability of acting with "
        "the planner at a step, in [0, 1] (default 0.5).",
        show_default=False,
    ),
    planner: str = typer.Option(
        _D.planner,
        "--planner",
        help="MPC variants: the actor's planner, one of "
        f"{', '.join(MODEL_PLANNERS)} ({_D.planner}: the paper's; the others with their plan-eval "
        "defaults; CEM's and MPPI's planner steps store a log-prob that cuts the Retrace "
        "trace).",
    ),
    planner_samples: int = typer.Option(
        _D.planner_samples, "--planner-samples", help="Planner particles / sequences S (paper 250)."
    ),
    planner_horizon: int = typer.Option(
        _D.planner_horizon, "--planner-horizon", help="Planner horizon H (paper 10)."
    ),
    planner_temperature: Optional[float] = typer.Option(
        None,
        "--planner-temperature",
        help="SMC τ (default: 0.1 on Ant walking tasks, 0.01 otherwise) or MPPI λ (default 0.1).",
        show_default=False,
    ),
    value_bootstrap: Optional[bool] = typer.Option(
        None,
        "--value-bootstrap/--no-value-bootstrap",
        help="SMC scores "
        "advantages with V(s) = mean of the critic's Q over 10 policy "
        "actions (default: the paper's, on for the Ant/OP3 walking tasks, "
        "off for GTTP and the Control Suite; on --resume, the run's).",
        show_default=False,
    ),
    model: Optional[Path] = typer.Option(
        None,
        "--model",
        help="Start the model from this dynamics checkpoint "
        "(finetuned unless --freeze-model); default: learned from scratch.",
        show_default=False,
    ),
    freeze_model: bool = typer.Option(
        False, "--freeze-model", help="Never update the --model checkpoint's weights."
    ),
    model_hidden: str = typer.Option(
        ",".join(map(str, _D.model_hidden)),
        "--model-hidden",
        help="Hidden sizes of a from-scratch model's per-group MLPs.",
    ),
    model_lr: float = typer.Option(
        _D.model_lr, "--model-lr", help="Adam learning rate of the model (paper 1e-4)."
    ),
    model_eval_every: int = typer.Option(
        _D.model_eval_every,
        "--model-eval-every",
        help="Learner steps between "
        "the model's open-loop errors (h 1/5/10) on the next, held-out episode.",
    ),
    model_eval_data: Optional[Path] = typer.Option(
        None,
        "--model-eval-data",
        help="An HDF5 log of this task "
        "(e.g. another seed's episodes.h5): the same errors on up to "
        "10 of its episodes, a fixed held-out set (metrics "
        "fixed_model_error_h*); default: none.",
        show_default=False,
    ),
    train_proposal: bool = typer.Option(
        False,
        "--train-proposal",
        help="Also train the task-agnostic proposal "
        "(proprioception only) by BC on executed actions; written as proposal.pt.",
    ),
    proposal: Optional[Path] = typer.Option(
        None,
        "--proposal",
        help="A pre-trained task-agnostic proposal mixed "
        "into the actor's proposal (weight --proposal-weight).",
        show_default=False,
    ),
    proposal_weight: Optional[str] = typer.Option(
        None,
        "--proposal-weight",
        help="Its mixture weight: W, or "
        "linear:START,END,STEPS over learner steps (default 0.5 with "
        "--proposal).",
        show_default=False,
    ),
    mpo: Optional[list[str]] = typer.Option(
        None,
        "--mpo",
        help="Any other MPO learner setting KEY=VALUE "
        "(repeatable), e.g. --mpo dual_lr=1e-4 (the paper's) --mpo discount=0.995; keys: "
        "the fields of agents/mpo/config.py MPOConfig (defaults: the paper's, "
        "Acme's where it is silent, and Acme's dual_lr 1e-2).",
        show_default=False,
    ),
) -> None:
    """Learn a policy with MPO (or MPO+BC) on its own actors' data (paper Alg. 1); the
    mpc-* variants also learn a model and plan over it (SMC or --planner, p_plan), rate-limited
    so results do not depend on machine speed. Writes a run directory: run.json, agent.pt
    (resume state), episodes.h5 (every actor episode, the `collect` log schema),
    metrics.jsonl (episodes, evaluations of the policy mean, learner statistics, model
    errors) and policy.pt (for plan-eval --proposal / collect --policy checkpoint:); with
    --train-proposal also proposal.pt (the task-agnostic proposal); mpc-* variants also
    model.pt (the learned model: plan-eval --model, model-eval, transfer --model)."""
    cfg = config_from_options(dict(locals()))

    report(
        run_with_progress(
            f"finetune {task}",
            cfg.steps,
            lambda callback: finetune(cfg, out, resume=resume, callback=callback, force=force),
        )
    )


def episode_line(record: dict) -> str:
    """An actor episode's figures: env steps, return, learner steps, env/s, learn/s (and the planner's)."""
    return (
        f"env {record['env_steps']:>8,}  return {record['return']:8.2f}  "
        f"learner {record['learner_steps']:>7,}  {record['env_steps_per_second']:6.0f} env/s  "
        f"{record['learner_steps_per_second']:5.1f} learn/s"
        + (
            f"  plan {record['planner_share']:.0%} {record['plan_ms']:.0f} ms"
            if record.get("planner_steps")
            else ""
        )
    )


def make_callback(reporter: Reporter) -> Callable[[str, dict], None]:
    """The finetune stage's callback driving `reporter` (env steps toward --steps): episodes
    move the bar (plain lines: the episode's figures and the time left, now and then);
    evaluations, model errors, actor faults and warnings are always shown."""

    def callback(kind: str, record: dict) -> None:
        if kind == "episode":
            # the bar shows env steps/s itself; the stage's rate counts from this process's start
            # (after a --resume, from its resume point)
            status = (
                f"return {record['return']:.2f}  learner {record['learner_steps']:,}  "
                f"{record['learner_steps_per_second']:.1f} learn/s"
                + (
                    f"  plan {record['planner_share']:.0%} {record['plan_ms']:.0f} ms"
                    if record.get("planner_steps")
                    else ""
                )
            )
            reporter.update(
                record["env_steps"],
                status,
                rate=record["env_steps_per_second"],
                line=episode_line(record),
            )
        elif kind == "eval":
            reporter.note(
                f"eval at env {record['env_steps']:,}: policy mean return {record['return_mean']:.2f}"
                + (
                    f" ± {record['return_stderr']:.2f}"
                    if record["return_stderr"] is not None
                    else ""
                )
            )
        elif kind == "warning":
            typer.echo(record["message"], err=True)
        elif kind == "fault":
            reporter.note(
                f"actor {record['actor']} died at env {record['env_steps']:,} (restart "
                f"{record['restarts']}): Ray restarts it and runs episode {record['episode']} again"
            )
        elif kind == "model":
            reporter.note(
                f"model open-loop error at env {record['env_steps']:,}: h1 {record['model_error_h1']:.3g}"
                f"  h5 {record['model_error_h5']:.3g}  h10 {record['model_error_h10']:.3g}"
            )

    return callback


def run_with_progress(
    title: str, steps: int, run: Callable[[Callable[[str, dict], None]], Any]
) -> Any:
    """`run(callback)` (a finetune or transfer stage call) under a progress reporter of `steps` env steps."""
    with (
        Reporter(title, steps, "env steps", console=console) as reporter,
        run_sink() as tensorboard,
        wandb_run_sink() as wandb,
    ):  # --tensorboard DIR: cli/tensorboard.py; --wandb PROJECT: cli/wandb_sink.py
        return run(wandb(tensorboard(make_callback(reporter))))


def report(result) -> None:
    """The closing line of a run."""
    last = result.last_eval or {}
    typer.echo(
        f"{result.out}: {result.env_steps} env steps, {result.learner_steps} learner steps, "
        f"{result.episodes} episodes ({result.seconds:.1f} s this run); last eval return "
        f"{last.get('return_mean', float('nan')):.2f} at env step {last.get('env_steps')}"
    )


def register(app: typer.Typer) -> None:
    app.command(
        "finetune", short_help="Learn a policy with MPO / MPO+BC from actor data (a run directory)."
    )(finetune_command)
