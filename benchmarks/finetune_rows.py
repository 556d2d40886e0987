"""End-to-end `finetune` rows of benchmarks/agent.py (issue 25 item 4): env steps/s and their split.

The real loop (`FinetuneRun`, stages/finetune/loop.py, one in-process actor as `mbrl
finetune` runs it) on ant-walk-forward at the committed walking runs' sizes
(results/ant-walk-agents/: --batch-size 64 --steps-per-update 8 --critic-hidden 256,256
--policy-hidden 256,256 --eval-every 10000 --eval-episodes 3 --epsilon-std 1e-4, bf16 and
--compile there; the MPC variant adds its defaults, SMC S 250 H 10 at p_plan 0.5 with the
value bootstrap), for mpo-bc and mpc-mpo-bc, each precision, compile setting and thread
count. The run directory is a temporary one, removed after the row.

The timed window starts when the first episode that reaches --warmup-steps env steps has
entered the replay (so learning has started, and the MPC actor has planned and compiled)
and ends when the loop has run --env-steps more (whole episodes) and their learner steps,
before the run's closing evaluation and checkpoint. Its wall time is split into:

    actor       the actor's episodes minus their planning calls: policy forward, env step,
                recording (`Actor.run_episode`)
    planner     the MPC actor's planning calls (the `plan_ms` x `planner_steps` its episodes
                report)
    learner     the MPO(+BC) learner step (`MPOLearner.step`; for MPC, `MPCLearner.step`
                minus its model part, from its `last_timings`)
    model       the MPC learner's model multi-step update and proposal BC (`last_timings`)
    replay      `Replay.add` and `Replay.sample`
    weights     publishing the learner's weights and loading them into the actor
    log         episodes.h5 and metrics.jsonl writes
    eval        the loop's evaluations (the policy mean every --eval-every env steps) and
                the MPC model's error records
    checkpoint  agent.pt writes (every 60 s of wall time and at evaluations)
    other       the rest of the wall time (the loop's own Python, metric sums)

The split is measured from outside the library: each part is the exclusive time (a call
inside another timed call counts once, in the inner part) of a wrapper put around the
run's own objects' methods after construction, reusing the timings the learners
(`last_timings`) and the MPC actor (`plan_ms`) already report. Nothing the run computes
changes, and the same code times an earlier tree: `PYTHONPATH=DIR` puts its `mbrl_tools`
first (see docs/benchmarks.md, "before and after issue 25"); each row names the
`mbrl_tools` it ran (`code`).
"""

from __future__ import annotations

import sys
import tempfile
import time
from dataclasses import fields
from pathlib import Path
from typing import Any, Callable

import torch

VARIANTS = ("mpo-bc", "mpc-mpo-bc")
TASK = "ant-walk-forward"
# results/ant-walk-agents/README.md: the committed walkers' options (precision and compile per row)
COMMITTED = {
    "batch_size": 64,
    "steps_per_update": 8,
    "critic_hidden": (256, 256),
    "policy_hidden": (256, 256),
    "eval_every": 10_000,
    "eval_episodes": 3,
    "epsilon_std": 1e-4,
}
# --quick: tiny episodes and a smaller planner, so that both variants' rows finish in seconds
QUICK = {"episode_steps": 20, "min_replay": 20, "eval_episodes": 1, "planner_samples": 50}
PARTS = (
    "actor",
    "planner",
    "learner",
    "model",
    "replay",
    "weights",
    "log",
    "eval",
    "checkpoint",
)


class Split:
    """Exclusive seconds per part of wrapped calls that end inside the window (`start` .. `end`;
    the loop makes no wrapped call across either: the window opens between episodes and closes
    before run()'s closing evaluation and checkpoint)."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(PARTS, 0.0)
        self._stack: list[list[float]] = []  # per open call: seconds spent in timed calls inside
        self.started: float | None = None
        self.ended: float | None = None

    def start(self) -> None:
        self.seconds = dict.fromkeys(PARTS, 0.0)
        self.started, self.ended = time.perf_counter(), None

    def end(self) -> None:
        if self.started is not None and self.ended is None:
            self.ended = time.perf_counter()

    def wrap(
        self,
        owner: Any,
        name: str,
        part: str,
        moved: Callable[[Any], dict[str, float]] | None = None,
    ) -> None:
        """Time `owner.name(...)` as `part`; `moved(result)`: seconds of it that belong to other parts."""
        call = getattr(owner, name)
        clock = time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            inner = [0.0]
            self._stack.append(inner)
            start = clock()
            try:
                result = call(*args, **kwargs)
            finally:
                elapsed = clock() - start
                self._stack.pop()
                if self._stack:
                    self._stack[-1][0] += elapsed
            if self.started is not None and self.ended is None:  # in the window only
                own = elapsed - inner[0]
                for other, seconds in (moved(result) if moved else {}).items():
                    seconds = min(max(seconds, 0.0), own)
                    self.seconds[other] += seconds
                    own -= seconds
                self.seconds[part] += own
            return result

        setattr(owner, name, timed)


def _planning(episode: Any) -> dict[str, float]:
    """The planning calls' seconds of an MPC episode (its info's mean plan_ms x planner_steps)."""
    info = getattr(episode, "info", None) or {}
    plans = int(info.get("planner_steps", 0) or 0)
    return {"planner": plans * float(info["plan_ms"]) / 1e3} if plans else {}


def _model_part(learner: Any) -> Callable[[Any], dict[str, float]]:
    """The MPC learner's model + proposal seconds of its last step (`last_timings`); none for MPO."""

    def moved(_: Any) -> dict[str, float]:
        timings = getattr(learner, "last_timings", {}) or {}
        if "model" not in timings:
            return {}
        return {"model": timings["model"] + timings.get("proposal", 0.0)}

    return moved


def instrument(run: Any, split: Split) -> Callable[[], None]:
    """Wrap the pieces of `run`'s in-process loop (stages/finetune/loop.py) in `split`'s timers;
    returns the undo of the one module-level wrapper (the rest live on the run's objects)."""
    split.wrap(run.actor, "run_episode", "actor", _planning)
    split.wrap(run.actor, "load_weights", "weights")
    split.wrap(run, "weights", "weights")
    split.wrap(run.learner, "step", "learner", _model_part(run.learner))
    split.wrap(run.replay, "add", "replay")
    split.wrap(run.replay, "sample", "replay")
    split.wrap(run.writer, "write", "log")
    split.wrap(run.metrics, "write", "log")
    split.wrap(run, "_checkpoint", "checkpoint")
    split.wrap(run, "_maybe_eval", "eval")
    evaluate = run._maybe_eval

    def maybe_eval(force: bool = False) -> bool:
        if force:  # run()'s closing evaluation: the loop is over
            split.end()
        return evaluate(force=force)

    run._maybe_eval = maybe_eval
    try:  # the MPC model's open-loop error records (in _finish_episode)
        from mbrl_tools.agents.mpc import builder as mpc_builder
    except ImportError:  # an earlier tree: agents/mpc/parts.py
        from mbrl_tools.agents.mpc import parts as mpc_builder
    original = mpc_builder.model_record
    split.wrap(mpc_builder, "model_record", "eval")
    return lambda: setattr(mpc_builder, "model_record", original)


def _config(variant: str, precision: str, compile: bool, steps: int, quick: bool, spu: int):
    """The FinetuneConfig of one row (only the fields this tree's config has)."""
    from mbrl_tools.stages.finetune import FinetuneConfig

    known = {f.name for f in fields(FinetuneConfig)}
    values: dict[str, Any] = {
        **COMMITTED,
        "steps_per_update": spu,
        **(QUICK if quick else {}),
        "task": TASK,
        "variant": variant,
        "steps": steps,
        "precision": precision,
        "compile": compile,
    }
    return FinetuneConfig(**{k: v for k, v in values.items() if k in known})


def _precision(name: str) -> str:
    if name != "auto":
        return name
    from mbrl_tools.core.precision import resolve_precision

    return resolve_precision("auto", "cpu")  # the learner and the MPC actors run on the CPU


def time_finetune(
    variant: str,
    precision: str,
    compile: bool,
    threads: int,
    warmup: int,
    steps: int,
    quick: bool = False,
    spu: int = COMMITTED["steps_per_update"],
) -> dict[str, Any]:
    """One row: `steps` env steps of the finetune loop after `warmup` ones, and their split."""
    import mbrl_tools
    from mbrl_tools.stages.finetune import FinetuneRun

    torch.set_num_threads(threads)
    asked, precision = precision, _precision(precision)
    config = _config(variant, precision, compile, warmup + steps, quick, spu)
    split = Split()
    counts: dict[str, int] = {}
    holder: list[Any] = []

    def callback(kind: str, record: dict[str, Any]) -> None:
        if kind == "warning":
            print(record.get("message", record), file=sys.stderr, flush=True)
        elif kind == "episode" and split.started is None and record["env_steps"] >= warmup:
            split.start()
            counts.update(env=record["env_steps"], learner=holder[0].learner.steps)

    with tempfile.TemporaryDirectory(prefix="mbrl-bench-finetune-") as tmp:
        run = FinetuneRun(config, Path(tmp) / "run", callback=callback)
        holder.append(run)
        undo = instrument(run, split)
        try:
            result = run.run()
        finally:
            undo()
    split.end()
    if split.started is None or split.ended is None:
        raise RuntimeError(
            f"{variant}: the run ended before its timed window ({result.env_steps} steps)"
        )
    wall = split.ended - split.started
    env_steps = run.env_steps - counts["env"]
    learner_steps = run.learner.steps - counts["learner"]
    parts = dict(split.seconds)
    parts["other"] = wall - sum(parts.values())
    return {
        "row": "finetune",
        "variant": variant,
        "task": TASK,
        "threads": threads,
        "precision": precision + ("+c" if compile else ""),
        "asked": asked,  # the --precisions entry (auto: this tree's pick on this machine)
        "batch": config.batch_size,
        "steps_per_update": spu,
        "episode_steps": run.spec.episode_steps,
        "warmup_steps": counts["env"],
        "env_steps": env_steps,
        "learner_steps": learner_steps,
        "wall_s": wall,
        "env_steps_per_s": env_steps / wall,
        "learner_steps_per_s": learner_steps / wall,
        "split_s": parts,
        "code": str(Path(mbrl_tools.__file__).resolve().parent),
    }


def print_row(row: dict[str, Any]) -> None:
    """One line: env steps/s, then each part as ms per env step and its share of the wall time."""
    per_step = 1e3 / max(row["env_steps"], 1)
    split = " ".join(
        f"{k} {v * per_step:.2f} ({100 * v / row['wall_s']:.0f}%)"
        for k, v in row["split_s"].items()
    )
    print(
        f"finetune {row['variant']:10s} threads {row['threads']} "
        f"{('auto->' if row['asked'] == 'auto' else '') + row['precision']:6s} "
        f"B {row['batch']} spu {row['steps_per_update']} {row['env_steps']} env steps "
        f"({row['learner_steps']} learner) in {row['wall_s']:.1f} s: "
        f"{row['env_steps_per_s']:.1f} env steps/s | ms per env step: {split}",
        flush=True,
    )


def rows_finetune(args: Any) -> list[dict[str, Any]]:
    """The `finetune` row kind of benchmarks/agent.py: each variant x threads x precision x compile."""
    if args.quick:
        warmup, steps = 40, 40
    else:
        warmup, steps = args.warmup_steps, args.env_steps
    rows = []
    for variant in args.variants:
        for threads in args.threads:
            for precision in args.precisions:
                for compile in args.compile:
                    row = time_finetune(
                        variant,
                        precision,
                        compile,
                        threads,
                        warmup,
                        steps,
                        args.quick,
                        args.steps_per_update,
                    )
                    rows.append(row)
                    if not args.json:
                        print_row(row)
    return rows
