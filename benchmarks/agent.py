"""Benchmark of the agents' learners and the MPC actor: steps per second and their split.

    OMP_NUM_THREADS=1 python benchmarks/agent.py [--quick] [--threads 1,2] [--precisions fp32,bf16]
                                                 [--compile off,on] [--rows learner,mpc_learner,mpc_actor] [--json]
    OMP_NUM_THREADS=1 python benchmarks/agent.py --rows finetune --threads 1 --precisions bf16 --compile on
                                                 [--variants mpo-bc,mpc-mpo-bc] [--warmup-steps 2000] [--env-steps 3000]

Learner rows: one `MPOLearner.step` at the paper's batch (256 sequences x T = 10, N = 20
target-policy samples per state, policy 256x3, critic 512-512-256) and at the `small()`
preset (critic 256x2) on an Ant-walking-shaped task (40 observations, 8 actions), for each
thread count, precision and compile setting ("+c": the target critic under torch.compile,
as `finetune --compile`), with the split of one step: targets (target policy and target
critic on the N samples and the executed actions), Retrace, critic (online forward and
loss), policy (forwards, E-step, M-step, BC) and backward+optimiser. Timings are medians
of timed steps after warm-up; the machine is shared, so compare ratios within one run.

MPC rows (`mpc_learner`, `mpc_actor`): one `MPCLearner.step` split into its MPO(+BC) part,
the model's multi-step update and the proposal's BC (small preset, fp32, eager), and an MPC
actor step at p_plan 1 beside its planning call (SMC S 250 H 10 over a learned model).

The `finetune` rows (benchmarks/finetune_rows.py, not in the default --rows): env steps/s of
the real finetune loop for mpo-bc and mpc-mpo-bc on ant-walk-forward at the committed walking
runs' sizes, split into actor / planner / learner / model update / replay (and weights, log,
eval, checkpoint, other); `PYTHONPATH=DIR` runs them against an earlier tree's `mbrl_tools`
(docs/benchmarks.md). --quick: 20-step episodes, 40 timed env steps, SMC S 50.

Each row kind is a function `rows_<name>(args) -> list[dict]` registered in ROWS: add
rows by adding a function.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from typing import Callable

import numpy as np
import torch

from finetune_rows import VARIANTS as FINETUNE_VARIANTS
from finetune_rows import rows_finetune

from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.learner import MPOLearner
from mbrl_tools.data.sampler import SequenceBatch
from mbrl_tools.core.spec import ObsGroup, TaskSpec

ANT_GROUPS = (
    ("joints_pos", 8),
    ("joints_vel", 8),
    ("sensors_velocimeter", 3),
    ("sensors_gyro", 3),
    ("end_effectors_pos", 12),
    ("world_zaxis", 3),
    ("target_direction", 3),
)


def ant_spec() -> TaskSpec:
    """The ant-walk spec's groups and action shape (built without compiling MuJoCo)."""
    groups = tuple(ObsGroup(n, (s,), n != "target_direction") for n, s in ANT_GROUPS)
    return TaskSpec(
        "ant-walk-forward", "ant", groups, (8,), (-1.0,) * 8, (1.0,) * 8, 0.02, 0.005, 1000, 3, 0
    )


def random_batch(spec: TaskSpec, batch: int, length: int, seed: int = 0) -> SequenceBatch:
    rng = np.random.default_rng(seed)
    f = np.float32
    return SequenceBatch(
        observations={
            g.name: rng.normal(size=(batch, length, *g.shape)).astype(f)
            for g in spec.observation_groups
        },
        actions=rng.uniform(-1, 1, (batch, length - 1, spec.action_size)).astype(f),
        rewards=rng.uniform(0, 2, (batch, length - 1)).astype(f),
        discounts=np.ones((batch, length - 1), f),
        log_probs=rng.uniform(-8, -4, (batch, length - 1)).astype(f),
    )


def cpu_isa() -> str:
    capability = torch.backends.cpu.get_cpu_capability()
    try:
        flags = open("/proc/cpuinfo").read().split("flags")[1].split("\n")[0].split()
    except (OSError, IndexError):
        flags = []
    extra = [f for f in ("avx512_bf16", "amx_bf16", "amx_tile") if f in flags]
    return " ".join([capability] + extra)


def library_dir() -> str:
    """The imported `mbrl_tools` (an earlier tree's under PYTHONPATH=DIR: docs/benchmarks.md)."""
    import mbrl_tools

    return os.path.dirname(os.path.abspath(mbrl_tools.__file__))


def time_learner(
    config: MPOConfig,
    precision: str,
    threads: int,
    batch: int,
    length: int,
    warmup: int,
    steps: int,
    compile: bool = False,
) -> dict:
    torch.set_num_threads(threads)
    spec = ant_spec()
    learner = MPOLearner(spec, config, precision=precision)
    if compile:
        learner.enable_compile()
    data = random_batch(spec, batch, length)
    for _ in range(warmup):
        learner.step(data)
    totals, parts = [], {}
    for _ in range(steps):
        learner.step(data)
        for key, value in learner.last_timings.items():
            parts.setdefault(key, []).append(value)
        totals.append(learner.last_timings["total"])
    median = statistics.median(totals)
    row = {
        "row": "learner",
        "threads": threads,
        "precision": precision + ("+c" if learner.compiled else ""),
        "batch": batch,
        "T": length,
        "N": config.num_samples,
        "critic": "x".join(map(str, config.critic_hidden)),
        "policy": "x".join(map(str, config.policy_hidden)),
        "steps_per_s": 1.0 / median,
    }
    for key in ("targets", "retrace", "critic", "policy", "optimizer"):
        row[f"{key}_ms"] = 1e3 * statistics.median(parts[key])
    return row


def rows_learner(args) -> list[dict]:
    presets = {"paper": MPOConfig(), "small": MPOConfig.small()}
    warmup, steps = (1, 3) if args.quick else (3, 10)
    rows = []
    for name, config in presets.items():
        for threads in args.threads:
            for precision in args.precisions:
                for compile in args.compile:
                    row = time_learner(
                        config, precision, threads, args.batch, args.length, warmup, steps, compile
                    )
                    row["preset"] = name
                    rows.append(row)
                    if not args.json:
                        print_row(row)
    return rows


def rows_mpc_learner(args) -> list[dict]:
    """`MPCLearner.step` (MPO(+BC) + model multi-step loss + proposal BC) split into those
    parts (`last_timings`): the model's ms beside the MPO step's is what the model update adds.
    "+c": `finetune --compile` (the target critic and the model's multi-step loss compiled)."""
    from mbrl_tools.agents.mpc.learner import MPCLearner

    warmup, steps = (
        (2, 3) if args.quick else (3, 10)
    )  # a compiled learner compiles in its first step
    rows = []
    for threads, compile in ((t, c) for t in args.threads for c in args.compile):
        torch.set_num_threads(threads)
        spec = ant_spec()
        data = random_batch(spec, args.batch, args.length)
        config = MPOConfig.small(bc_weight=0.01)
        for train_proposal in (False, True):
            learner = MPCLearner(spec, config, train_proposal=train_proposal)
            if compile:
                learner.enable_compile()
            for _ in range(warmup):
                learner.step(data)
            parts: dict[str, list[float]] = {}
            for _ in range(steps):
                learner.step(data)
                for key, value in learner.last_timings.items():
                    parts.setdefault(key, []).append(value)
            med = {k: statistics.median(v) for k, v in parts.items()}
            total = sum(med.values())
            rows.append(
                {
                    "row": "mpc-learn",
                    "preset": "small"
                    + ("+prop" if train_proposal else "")
                    + ("+c" if compile else ""),
                    "threads": threads,
                    "precision": "fp32",
                    "batch": args.batch,
                    "T": args.length,
                    "N": config.num_samples,
                    "critic": "x".join(map(str, config.critic_hidden)),
                    "steps_per_s": 1.0 / total,
                    "mpo_ms": 1e3 * med["mpo"],
                    "model_ms": 1e3 * med["model"],
                    "proposal_ms": 1e3 * med["proposal"],
                    "model_over_mpo": med["model"] / med["mpo"],
                }
            )
            if not args.json:
                print_row(rows[-1])
    return rows


def rows_mpc_actor(args) -> list[dict]:
    """MPC actor step (p_plan 1) vs its planning call: SMC S 250 H 10 over a learned model (Ant),
    without and with the value bootstrap ("+V": V(s) from the critic at every horizon step);
    "+c": `finetune --compile` (the planning step and V(s) compiled)."""
    from mbrl_tools.agents.mpc.actor import MPCActor, MPCSettings
    from mbrl_tools.agents.mpc.learner import MPCLearner
    from mbrl_tools.data.replay import Replay
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.planners.config import PlannerConfig

    steps = 10 if args.quick else 40
    rows = []
    for threads, precision, compile in (
        (t, p, c) for t in args.threads for p in args.precisions for c in args.compile
    ):
        torch.set_num_threads(threads)
        spec = make_task("ant-walk-forward", episode_steps=steps).spec
        config = MPOConfig.small()
        learner = MPCLearner(spec, config, publish_critic=True)
        replay = Replay(10_000, args.length, seed=0)
        for value in (False, True):
            settings = MPCSettings(
                p_plan=1.0,
                planner=PlannerConfig("smc", samples=250, horizon=10, temperature=0.1),
                precision=precision,
                compile=compile,
                value_bootstrap=value,
                critic_hidden=tuple(config.critic_hidden),
            )
            actor = MPCActor("ant-walk-forward", (256, 256), 0, {"episode_steps": steps}, settings)
            if not value:
                replay.add(actor.run_episode(learner.published(), 0))  # no model yet: policy steps
                learner.step(replay.sample(32))
            if compile:  # the first planning calls compile: time the second episode
                actor.run_episode(learner.published(), 1)
            info = actor.run_episode(learner.published(), 2).info
            rows.append(
                {
                    "row": "mpc-actor",
                    "preset": "S250H10" + ("+V" if value else "") + ("+c" if compile else ""),
                    "threads": threads,
                    "precision": precision,
                    "batch": 250,
                    "T": 10,
                    "N": 0,
                    "critic": "x".join(map(str, config.critic_hidden)) if value else "-",
                    "steps_per_s": 1e3 / info["actor_ms_per_step"],
                    "plan_ms": info["plan_ms"],
                    "actor_step_ms": info["actor_ms_per_step"],
                }
            )
            if not args.json:
                print_row(rows[-1])
    return rows


ROWS: dict[str, Callable[[argparse.Namespace], list[dict]]] = {
    "learner": rows_learner,
    "mpc_learner": rows_mpc_learner,
    "mpc_actor": rows_mpc_actor,
    "finetune": rows_finetune,  # minutes per row at full size: not in the default --rows
}
DEFAULT_ROWS = ("learner", "mpc_learner", "mpc_actor")


def print_row(row: dict) -> None:
    split = " ".join(f"{k[:-3]} {row[k]:7.1f}" for k in row if k.endswith("_ms"))
    print(
        f"{row['row']:8s} {row.get('preset', ''):6s} threads {row['threads']} {row['precision']:6s} "
        f"B {row['batch']} T {row['T']} N {row['N']} critic {row['critic']:11s} "
        f"{row['steps_per_s']:7.2f} steps/s | ms: {split}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="1 warm-up and 3 timed steps per row (finetune: 20-step episodes, 40 timed env steps)",
    )
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--precisions", default="fp32,bf16")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--length", type=int, default=10)
    parser.add_argument(
        "--rows",
        default=",".join(DEFAULT_ROWS),
        help=f"row kinds: {', '.join(ROWS)} (default {','.join(DEFAULT_ROWS)})",
    )
    parser.add_argument(
        "--compile",
        default="off,on",
        help="rows eager and/or as under finetune "
        "--compile (learner: target critic; MPC learner: + the model loss; MPC actor: the "
        "planning step and V(s)): off, on or off,on",
    )
    finetune = parser.add_argument_group("finetune rows")
    finetune.add_argument("--variants", default=",".join(FINETUNE_VARIANTS))
    finetune.add_argument(
        "--warmup-steps",
        type=int,
        default=2000,
        help="env steps before the timed window (learning and the MPC planner under way)",
    )
    finetune.add_argument("--env-steps", type=int, default=3000, help="timed env steps")
    finetune.add_argument(
        "--steps-per-update",
        type=int,
        default=8,
        help="env steps per learner step (the committed walking runs': 8)",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    args.variants = args.variants.split(",")
    args.threads = [int(t) for t in args.threads.split(",")]
    args.precisions = args.precisions.split(",")
    args.compile = [c == "on" for c in args.compile.split(",")]
    if not args.json:
        print(
            f"torch {torch.__version__}, CPU ISA: {cpu_isa()}, mbrl_tools from {library_dir()}",
            flush=True,
        )
    rows = []
    for name in args.rows.split(","):
        rows += ROWS[name](args)
    if args.json:
        print(
            json.dumps(
                {
                    "isa": cpu_isa(),
                    "torch": torch.__version__,
                    "mbrl_tools": library_dir(),
                    "rows": rows,
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
