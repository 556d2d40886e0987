"""Planner overhead: ms per planning call of SMC and CEM next to the bare work.

    .venv/bin/python benchmarks/planners.py [--quick] [--repeats N] [--threads T] [--model CKPT]
                                            [--proposal CKPT] [--precision fp32,bf16] [--compile]
                                            [--skip-simulator | --skip-learned] [--clock wall|cpu]

On `ant-walk-forward` (`--task T` for the simulator rows, e.g. ant-gttp; the learned rows
need a walking task's groups), for (S, H) = (250, 10) and the paper's Table 1 budget (2000, 30):

* ground-truth simulator model: planner call vs `mujoco.rollout` of the same number of
  physics steps alone (same start state, warm start, random controls held over the
  substeps), with the model's own split into MuJoCo time and task-function time;
* a stand-in learned model of the paper's size (one 256x256 MLP per proprioceptive
  group over proprioception + action) with the learned (256x256) proposal: planner call
  vs the same model + proposal forward passes alone.

Columns: planner ms (median per call), bare ms (the same work alone, calls interleaved
with the planner's), ratio (target: simulator SMC <= 1.15, issue 13), and where the
planner's time went: "planner's own" is the time outside the model and the proposal
(sampling, weights, resampling, elites), and for the simulator the model's split into
stepping MuJoCo, MuJoCo's fields of the new states (`envs/mujoco_fields.py`) and the
task's batched observation/reward functions (which the bare rollout does not compute).
Ratios are measured in one run (the machine is shared: compare ratios, not seconds).
`--model CKPT` adds the same rows for a trained dynamics checkpoint (models issue), with
`--proposal CKPT` a trained proposal, and where SMC fuses the proposal into the model
step (bf16 or --compile) a row "fused/unfused": the fused call against the unfused loop.
Where mbrl-lib 0.2.0 imports (package `mbrl`; it is no dependency of this project: install
it into another environment that sees this one, its hydra-core pin does not import on
Python 3.11, hydra-core 1.3 does), a row "mbrl-lib CEM / our CEM" per --model mode.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any, Callable

import mujoco
import numpy as np
import torch
from mujoco import rollout
from torch import nn

from mbrl_tools.envs.registry import make_task
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.planners.cem import CEMPlanner
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.models.interface import Transition, as_tensor_observation
from mbrl_tools.models.simulator import SimulatorModel
from mbrl_tools.planners.smc import SMCPlanner
from mbrl_tools.policies.gaussian import FixedGaussianProposal, GaussianPolicy

CEM_ITERATIONS = 2


class StandInModel(nn.Module):
    """Paper-sized learned-model stand-in implementing the Model protocol (untrained)."""

    def __init__(self, spec: TaskSpec, hidden: int = 256, dt: float = 0.02):
        super().__init__()
        self.spec, self.device, self.dt = spec, torch.device("cpu"), dt
        self.proprio = [g.name for g in spec.proprio_groups]
        in_size = spec.proprio_size + spec.action_size
        self.nets = nn.ModuleList(
            nn.Sequential(
                nn.Linear(in_size, hidden),
                nn.ELU(),
                nn.Linear(hidden, hidden),
                nn.ELU(),
                nn.Linear(hidden, g.size),
            )
            for g in spec.proprio_groups
        )
        for net in self.nets:  # small outputs keep the untrained rollouts finite
            nn.init.uniform_(net[-1].weight, -1e-3, 1e-3)

    def start(self, env: Any, observation: Any, num_particles: int) -> dict[str, torch.Tensor]:
        obs = as_tensor_observation(observation)
        return {k: v.reshape(1, -1).expand(num_particles, -1).clone() for k, v in obs.items()}

    def observe(self, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return state

    def forward_groups(
        self, state: dict[str, torch.Tensor], actions: torch.Tensor
    ) -> list[torch.Tensor]:
        x = torch.cat([state[g] for g in self.proprio] + [actions], dim=1)
        return [net(x) for net in self.nets]

    def step(self, state: dict[str, torch.Tensor], actions: torch.Tensor) -> Transition:
        deltas = self.forward_groups(state, actions)
        new = dict(state)
        for name, delta in zip(self.proprio, deltas):
            new[name] = state[name] + self.dt * delta
        reward = (new["sensors_velocimeter"] * new["target_direction"]).sum(dim=1)
        return Transition(new, new, reward, torch.zeros(reward.shape[0], dtype=torch.bool))

    def reorder(
        self, state: dict[str, torch.Tensor], indices: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        return {k: v.index_select(0, indices) for k, v in state.items()}


CLOCK = time.perf_counter  # --clock cpu: time.process_time (the process's CPU time)


def paired_ms(
    plan: Callable[[], Any], bare: Callable[[], Any], repeats: int
) -> tuple[float, float]:
    """Median ms of `plan` and of `bare`, calls interleaved so that load changes hit both."""
    plan(), bare()  # warm up (thread pools, batches, allocator)
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for fn, out in ((plan, times[0]), (bare, times[1])):
            start = CLOCK()
            fn()
            out.append((CLOCK() - start) * 1e3)
    return statistics.median(times[0]), statistics.median(times[1])


def own_ms(infos: list[dict[str, Any]]) -> float:
    """Median time a call spends outside the model and the proposal (the planner itself)."""
    return statistics.median(
        i["plan_ms"] - i.get("model_ms", 0.0) - i.get("proposal_ms", 0.0) for i in infos
    )


def simulator_rows(
    task, env, observation, samples: int, horizon: int, repeats: int, threads: int
) -> list[tuple[str, float, float, str]]:
    model = SimulatorModel(task, threads=threads)
    proposal = FixedGaussianProposal(task.spec, 1.0)
    smc = SMCPlanner(proposal, PlannerConfig("smc", samples=samples, horizon=horizon))
    cem = CEMPlanner(
        proposal, PlannerConfig("cem", samples=samples, horizon=horizon, iterations=CEM_ITERATIONS)
    )
    nsub = task.physics_steps_per_control
    mj_model, data = env.model, [mujoco.MjData(env.model) for _ in range(threads)]
    start = env.physics_state()
    warm = env.data.qacc_warmstart.copy()
    rng = np.random.default_rng(0)

    def bare(n: int) -> Callable[[], Any]:
        to_ctrl = getattr(
            task, "controls", lambda actions: actions
        )  # as the planner's model maps them
        controls = np.repeat(
            to_ctrl(rng.uniform(-1, 1, (n, horizon, 1, task.spec.action_size))), nsub, axis=2
        )
        controls = controls.reshape(n, horizon * nsub, -1)
        states = np.repeat(start[None], n, 0)
        warms = np.repeat(warm[None], n, 0)
        return lambda: rollout.rollout(
            mj_model, data, states, controls, initial_warmstart=warms, persistent_pool=True
        )

    bare_smc = bare(samples)
    bare_one = bare(1)
    rows = []
    for name, planner, bare_fn in (
        ("SMC", smc, bare_smc),
        ("CEM", cem, lambda: ([bare_smc() for _ in range(CEM_ITERATIONS)], bare_one())),
    ):
        seed, infos = iter(range(10**6)), []
        model.timings.update({k: 0.0 for k in model.timings})
        plan, base = paired_ms(
            lambda: infos.append(planner.act(model, env, observation, next(seed))[1]),
            bare_fn,
            repeats,
        )
        split = {k: v / (repeats + 1) for k, v in model.timings.items()}
        rows.append(
            (
                f"simulator {name} S={samples} H={horizon}",
                plan,
                base,
                f"planner's own {own_ms(infos):.1f} ms; in model: MuJoCo {split['physics_ms']:.1f} ms, "
                f"MuJoCo fields {split.get('fields_ms', 0.0):.1f} ms, "
                f"task functions {split['task_ms']:.1f} ms",
            )
        )
    return rows


def learned_rows(
    task, observation, samples: int, horizon: int, repeats: int
) -> list[tuple[str, float, float, str]]:
    model = StandInModel(task.spec).eval()
    proposal = GaussianPolicy.proposal(task.spec).eval()
    smc = SMCPlanner(proposal, PlannerConfig("smc", samples=samples, horizon=horizon))
    cem = CEMPlanner(
        proposal, PlannerConfig("cem", samples=samples, horizon=horizon, iterations=CEM_ITERATIONS)
    )
    g = torch.Generator().manual_seed(0)

    @torch.no_grad()
    def forwards(n: int, with_proposal: bool) -> None:
        state = model.start(None, observation, n)
        actions = torch.zeros(n, task.spec.action_size)
        for _ in range(horizon):
            if with_proposal:
                actions = proposal.sample(state, g)
            model.forward_groups(state, actions)

    rows = []
    for name, planner, bare_fn in (
        ("SMC", smc, lambda: forwards(samples, True)),
        (
            "CEM",
            cem,
            lambda: ([forwards(samples, False) for _ in range(CEM_ITERATIONS)], forwards(1, True)),
        ),
    ):
        seed, infos = iter(range(10**6)), []
        plan, base = paired_ms(
            lambda: infos.append(planner.act(model, None, observation, next(seed))[1]),
            bare_fn,
            repeats,
        )
        rows.append(
            (
                f"stand-in model {name} S={samples} H={horizon}",
                plan,
                base,
                f"planner's own {own_ms(infos):.1f} ms; bare = model (+ proposal) forward passes",
            )
        )
    return rows


def checkpoint_rows(
    task,
    observation,
    checkpoint: str,
    samples: int,
    horizon: int,
    repeats: int,
    precision: str = "fp32",
    compile: bool = False,
    proposal_checkpoint: str | None = None,
) -> list[tuple[str, float, float, str]]:
    """A trained dynamics checkpoint (`--model CKPT`) with the paper-size proposal (untrained,
    or `--proposal CKPT`). Where SMC fuses proposal and model step (bf16 / compile:
    planners/fused.py), an extra row times the fused call against the unfused loop
    (`SMCPlanner(fuse=False)`, the path before the fusion) on the same model, interleaved."""
    from mbrl_tools.models.learned import LearnedModel
    from mbrl_tools.planners.fused import fused_plan_step

    model = LearnedModel(checkpoint, task.spec, precision=precision, compile=compile)
    tag = f" {model.precision}{'+compile' if compile else ''}"
    if proposal_checkpoint:
        from mbrl_tools.policies.bc_learner import load_proposal

        proposal = load_proposal(proposal_checkpoint, task.spec, "cpu")[0].eval()
    else:
        proposal = GaussianPolicy.proposal(task.spec).eval()
    smc = SMCPlanner(proposal, PlannerConfig("smc", samples=samples, horizon=horizon))
    cem = CEMPlanner(
        proposal, PlannerConfig("cem", samples=samples, horizon=horizon, iterations=CEM_ITERATIONS)
    )
    g = torch.Generator().manual_seed(0)

    @torch.no_grad()
    def calls(n: int, with_proposal: bool) -> None:
        state = model.start(None, observation, n)
        obs, actions = model.observe(state), torch.zeros(n, task.spec.action_size)
        for _ in range(horizon):
            if with_proposal:
                actions = proposal.sample(obs, g)
            model.step(state, actions)

    rows = []
    for name, planner, bare_fn in (
        ("SMC", smc, lambda: calls(samples, True)),
        (
            "CEM",
            cem,
            lambda: ([calls(samples, False) for _ in range(CEM_ITERATIONS)], calls(1, True)),
        ),
    ):
        seed, infos = iter(range(10**6)), []
        plan, base = paired_ms(
            lambda: infos.append(planner.act(model, None, observation, next(seed))[1]),
            bare_fn,
            repeats,
        )
        rows.append(
            (
                f"learned model {name} S={samples} H={horizon}{tag}",
                plan,
                base,
                f"planner's own {own_ms(infos):.1f} ms; bare = model.step (+ proposal) calls"
                + (f"; CEM/SMC {plan / rows[0][1]:.2f} (target <= 2.2)" if name == "CEM" else "")
                + (
                    "; SMC fused proposal + model step"
                    if name == "SMC" and infos[-1].get("fused")
                    else ""
                ),
            )
        )
    peer = peer_cem(task, checkpoint, observation, samples, horizon, cem.config)
    if peer is not None:
        seed = iter(range(10**6))
        plan, base = paired_ms(peer, lambda: cem.act(model, None, observation, next(seed)), repeats)
        rows.append(
            (
                f"mbrl-lib CEM / our CEM S={samples} H={horizon}{tag}",
                plan,
                base,
                "planner = mbrl-lib 0.2.0 CEMOptimizer (I 2, same elite fraction, momentum 0.1, "
                "truncated normal) over the same checkpoint in fp32 eager (its only mode); bare = "
                "our CEM (I 2) in this row's mode; ratio = peer / ours (issue 25 target: >= 4)",
            )
        )
    if fused_plan_step(model, proposal) is not None:
        unfused = SMCPlanner(
            proposal, PlannerConfig("smc", samples=samples, horizon=horizon), fuse=False
        )
        seed = iter(range(10**6))
        plan, base = paired_ms(
            lambda: smc.act(model, None, observation, next(seed)),
            lambda: unfused.act(model, None, observation, next(seed)),
            repeats,
        )
        rows.append(
            (
                f"learned SMC fused/unfused S={samples} H={horizon}{tag}",
                plan,
                base,
                "bare = the unfused SMC loop (proposal.sample + model.step per step), same model; "
                "ratio = fused / unfused (issue 13 target: fused <= 12 ms at S 250 H 10, 1 thread)",
            )
        )
    return rows


def peer_cem(
    task, checkpoint: str, observation, samples: int, horizon: int, config: Any
) -> Callable[[], Any] | None:
    """One call of mbrl-lib's CEM optimizer (`pip install mbrl==0.2.0`, package `mbrl`) over
    the dynamics `checkpoint`, as mbrl-lib's TrajectoryOptimizer makes it (mean of the bounds
    as the first mean), or None where mbrl-lib is not importable. Both in their default
    mode: mbrl-lib has no reduced precision or compiling, so its objective is the fp32 eager
    model, stepped by our `LearnedModel` (faster than mbrl-lib's own model wrappers: a
    comparison in the peer's favour), from the same start state."""
    try:
        from mbrl.planning import CEMOptimizer
    except Exception:  # not installed, or its dependencies do not import here
        return None
    from mbrl_tools.models.learned import LearnedModel
    from mbrl_tools.planners.base import Timer, open_loop_returns

    model = LearnedModel(checkpoint, task.spec, precision="fp32", compile=False)
    size = task.spec.action_size
    optimizer = CEMOptimizer(
        num_iterations=config.iterations,
        elite_ratio=config.elite,
        population_size=samples,
        lower_bound=[[-1.0] * size] * horizon,
        upper_bound=[[1.0] * size] * horizon,
        alpha=1 - 0.9,  # its momentum keeps alpha of the old mean; ours moves 0.9 to the elites
        device=torch.device("cpu"),
    )

    @torch.no_grad()
    def call() -> torch.Tensor:
        start = model.start(None, observation, samples)
        timer = Timer()

        def objective(population: torch.Tensor) -> torch.Tensor:
            return open_loop_returns(model, start, population, config.discount, None, timer)[0]

        return optimizer.optimize(objective, x0=torch.zeros(horizon, size))[0]

    return call


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="skip the S=2000, H=30 budget")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    parser.add_argument("--model", metavar="CKPT", help="also time a trained dynamics checkpoint")
    parser.add_argument(
        "--proposal",
        metavar="CKPT",
        help="a trained proposal checkpoint for the --model rows "
        "(default: an untrained paper-size proposal)",
    )
    parser.add_argument(
        "--precision",
        default="fp32",
        help="comma list of learned-model precisions (fp32, bf16, auto) for the --model rows",
    )
    parser.add_argument(
        "--compile", action="store_true", help="also time the --model rows with torch.compile"
    )
    parser.add_argument("--skip-simulator", action="store_true", help="learned-model rows only")
    parser.add_argument("--skip-learned", action="store_true", help="simulator rows only")
    parser.add_argument("--task", default="ant-walk-forward", help="task of the simulator rows")
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="cpu: time calls by the process's CPU time (with --threads 1, less "
        "sensitive to other processes on a loaded machine)",
    )
    args = parser.parse_args()
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    torch.set_num_threads(args.threads)
    task = make_task(args.task, episode_steps=1000)
    env = task.make_env(seed=0)
    timestep = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):  # a walking-like state: feet in contact, warm start populated
        timestep = env.step(
            rng.uniform(-1, 1, task.spec.action_size) * (0.3 if "op3" in args.task else 1.0)
        )
    observation = timestep.observation
    budgets = [(250, 10, args.repeats)] + ([] if args.quick else [(2000, 30, 1)])
    from mbrl_tools.core.precision import cpu_isa

    print(
        f"{args.task}, {args.threads} threads, CPU {cpu_isa()}, torch {torch.__version__}, mujoco {mujoco.__version__}, "
        f"CEM iterations {CEM_ITERATIONS}; median of {args.repeats} calls (1 for S=2000), "
        f"planner and bare calls interleaved, {args.clock} clock"
    )
    print(f"{'call':50s} {'planner ms':>11s} {'bare ms':>9s} {'ratio':>6s}  notes")
    for samples, horizon, repeats in budgets:
        rows = (
            []
            if args.skip_simulator
            else simulator_rows(task, env, observation, samples, horizon, repeats, args.threads)
        )
        if not args.skip_learned:
            rows += learned_rows(task, observation, samples, horizon, repeats)
        if args.model:
            for precision in args.precision.split(","):
                for compile in (False, True) if args.compile else (False,):
                    rows += checkpoint_rows(
                        task,
                        observation,
                        args.model,
                        samples,
                        horizon,
                        repeats,
                        precision,
                        compile,
                        args.proposal,
                    )
        for row in rows:
            name, plan, base, note = row
            print(f"{name:50s} {plan:11.1f} {base:9.1f} {plan / base:6.2f}  {note}", flush=True)


if __name__ == "__main__":
    main()
