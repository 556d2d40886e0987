"""Issue 25's rows, measured in one run on this machine (compare ratios: the machine is shared).

    .venv/bin/python benchmarks/speed_issue25.py [--threads 1] [--rounds 7] [--compile] [--json]

1. The machine: CPU, vector ISA, one-thread fp32/bf16 matmul rates of the model and critic
   shapes (`precision.measure_rates`) and what `--precision auto` picks (`auto_decision`).
2. Activations: one learned-model step (`FusedStep`: network + integration, the Ant
   structured model of the paper's size, 6 groups x 256x256, S 250) per activation, fp32
   and bf16, eager (and compiled with --compile); ms, the ratio to ELU, and the network's
   matmul FLOPs over the whole step's time as a share of the measured matmul rate (the
   issue's target: >= 40 %).
3. Learned-model SMC (S 250, H 10, the shipped checkpoints/ant-walk model and forward
   proposal): `--precision auto` (eager, and +compile with --compile) against fp32 eager;
   ms per planning call, ratio (the issue's target on a native-bf16 CPU: >= 2.5x).
4. train-model gradient steps per second (the Ant model, batch 256 windows of T 10, the
   multi-step loss and Adam, as `benchmarks/training.py`), fp32 against bf16 autocast, and
   what share of the measured matmul rate the step reaches: its FLOPs are the network's
   per-sample FLOPs x 256 windows x 9 predicted steps x 3 (forward, and a backward of twice
   the forward's matmul work), the elementwise and Adam work left out (a lower bound).

Every section interleaves its cases round by round (a burst of load hits all of them) and
reports each case's median over rounds of the mean per call, and the fastest round.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from models import ant_spec  # benchmarks/models.py
from mbrl_tools.core import precision
from mbrl_tools.core.activations import ACTIVATIONS
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.fused_step import FusedStep
from mbrl_tools.models.losses import multistep_loss
from mbrl_tools.models.normalizer import Normalizer

ROOT = Path(__file__).resolve().parents[1]
MODEL = str(ROOT / "checkpoints/ant-walk/model.pt")
PROPOSAL = str(ROOT / "checkpoints/ant-walk/proposal-forward.pt")


def interleaved(
    cases: dict[str, Callable[[], Any]], calls: int, rounds: int
) -> dict[str, dict[str, float]]:
    """{case: {"median_ms", "best_ms"}} per call, cases interleaved round by round."""
    for fn in cases.values():
        fn()  # warm-up (compiles, allocator, thread pools)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(rounds):
        for name, fn in cases.items():
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            times[name].append((time.perf_counter() - start) / calls * 1e3)
    return {k: {"median_ms": statistics.median(v), "best_ms": min(v)} for k, v in times.items()}


def _norm(spec) -> Normalizer:
    p, nu, d = spec.proprio_size, spec.action_size, spec.proprio_size + 3
    rng = np.random.default_rng(0)
    return Normalizer(
        rng.normal(size=p + nu).astype(np.float32),
        np.ones(p + nu, np.float32),
        np.zeros(p, np.float32),
        np.ones(p, np.float32),
        np.ones(d, np.float32),
    )


def activation_rows(args, rates: dict[str, float]) -> dict[str, Any]:
    spec, s = ant_spec(), 250
    d = spec.proprio_size + 3
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(s, d, generator=gen)
    obs[:, -3:] = torch.nn.functional.normalize(obs[:, -3:], dim=-1)
    act = torch.rand(s, spec.action_size, generator=gen) * 2 - 1
    reward = lambda o: (o["sensors_velocimeter"] * o["target_direction"]).sum(-1)  # noqa: E731
    cases, flops = {}, 0
    for name in ACTIVATIONS:
        torch.manual_seed(0)
        model = StructuredDynamics(spec, _norm(spec), (256, 256), activation=name).eval()
        flops = model.net.flops_per_sample() * s
        for prec in ("fp32", "bf16"):
            for compile in (False, True) if args.compile else (False,):
                step = FusedStep(model, reward, prec, compile=compile)
                cases[f"{name} {prec}{' compiled' if compile else ''}"] = lambda f=step: f(obs, act)
    with torch.no_grad():
        rows = interleaved(cases, args.calls, args.rounds)
    for key, row in rows.items():
        row["vs_elu"] = rows["elu" + key[key.index(" ") :]]["median_ms"] / row["median_ms"]
        prec = key.split()[1]
        row["network_gflops"] = flops / (row["median_ms"] * 1e-3) / 1e9
        row["share_of_matmul_rate"] = row["network_gflops"] / rates[prec]
    return rows


def smc_rows(args) -> dict[str, Any]:
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.models.learned import LearnedModel
    from mbrl_tools.planners.config import PlannerConfig
    from mbrl_tools.planners.smc import SMCPlanner
    from mbrl_tools.policies.bc_learner import load_proposal

    task = make_task("ant-walk-forward", episode_steps=1000)
    env = task.make_env(seed=0)
    timestep = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(20):  # a walking-like state (as benchmarks/planners.py)
        timestep = env.step(rng.uniform(-1, 1, task.spec.action_size))
    observation = timestep.observation
    proposal = load_proposal(PROPOSAL, task.spec, "cpu")[0].eval()
    auto = precision.resolve_precision("auto", "cpu")
    modes = [("fp32 eager", "fp32", False), (f"auto ({auto}) eager", "auto", False)]
    if args.compile:
        modes.append((f"auto ({auto}) compiled", "auto", True))
    cases, seeds = {}, iter(range(10**6))
    for label, prec, compile in modes:
        model = LearnedModel(MODEL, task.spec, precision=prec, compile=compile)
        planner = SMCPlanner(proposal, PlannerConfig("smc", samples=250, horizon=10))
        cases[label] = lambda m=model, p=planner: p.act(m, None, observation, next(seeds))
    rows = interleaved(cases, 1, args.smc_rounds)
    base = rows["fp32 eager"]["median_ms"]
    for row in rows.values():
        row["speedup_vs_fp32_eager"] = base / row["median_ms"]
    return rows


def training_rows(args, rates: dict[str, float]) -> dict[str, Any]:
    spec = ant_spec()
    d, nu = spec.proprio_size + 3, spec.action_size
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(size=(256, 10, d)).astype(np.float32))
    obs[..., -3:] = torch.nn.functional.normalize(obs[..., -3:], dim=-1)
    actions = torch.as_tensor(rng.uniform(-1, 1, (256, 9, nu)).astype(np.float32))
    batch, predictions = actions.shape[0], actions.shape[1]
    cases, flops = {}, 0
    for prec in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = StructuredDynamics(spec, _norm(spec)).train()
        flops = 3 * model.net.flops_per_sample() * batch * predictions
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)

        def step(model=model, opt=opt, prec=prec) -> None:
            with precision.autocast(prec):
                loss = multistep_loss(model, obs, actions, model.loss_std).float()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        cases[prec] = step
    rows = interleaved(cases, args.train_steps, args.rounds)
    for prec, row in rows.items():
        row["steps_per_s"] = 1e3 / row["median_ms"]
        row["flops_per_step"] = flops
        row["gflops"] = flops / (row["median_ms"] * 1e-3) / 1e9
        row["share_of_matmul_rate"] = row["gflops"] / rates[prec]
    rows["bf16"]["speedup"] = rows["fp32"]["median_ms"] / rows["bf16"]["median_ms"]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--calls", type=int, default=10, help="model steps per timed round")
    parser.add_argument(
        "--smc-rounds", type=int, default=10, help="planning calls per SMC case (interleaved)"
    )
    parser.add_argument("--train-steps", type=int, default=2, help="gradient steps per timed round")
    parser.add_argument(
        "--compile", action="store_true", help="add torch.compile rows (a minute of compiling)"
    )
    parser.add_argument(
        "--skip", default="", help="comma list of sections to skip: activations,smc,training"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    torch.set_num_threads(args.threads)
    skip = set(filter(None, args.skip.split(",")))
    rates = precision.measure_rates()
    auto = precision.auto_decision()
    out: dict[str, Any] = {
        "cpu": precision.cpu_model(),
        "isa": precision.cpu_isa(),
        "torch": torch.__version__,
        "threads": args.threads,
        "matmul_gflops_1thread": rates,
        "auto": auto.to_json(),
    }
    print(
        f"CPU {out['cpu']} ({out['isa']}), torch {out['torch']}, {args.threads} thread(s); one-thread matmuls "
        f"fp32 {rates['fp32']:.0f} GFLOP/s, bf16 {rates['bf16']:.0f} ({rates['bf16'] / rates['fp32']:.2f}x); "
        f"--precision auto -> {auto.precision} ({auto.source})",
        flush=True,
    )
    if "activations" not in skip:
        out["activations"] = activation_rows(args, rates)
        print("\nlearned-model step (FusedStep, Ant 6 x 256x256, S 250): ms per step, ratio to ELU")
        for k, r in out["activations"].items():
            print(
                f"  {k:<22} {r['median_ms']:7.3f} ms (best {r['best_ms']:.3f})  {r['vs_elu']:.2f}x elu's speed, "
                f"network matmuls at {100 * r['share_of_matmul_rate']:.0f} % of the matmul rate"
            )
    if "smc" not in skip:
        out["smc"] = smc_rows(args)
        print(
            "\nlearned-model SMC (S 250, H 10, shipped model + forward proposal): ms per planning call"
        )
        for k, r in out["smc"].items():
            print(
                f"  {k:<22} {r['median_ms']:7.1f} ms (best {r['best_ms']:.1f})  "
                f"{r['speedup_vs_fp32_eager']:.2f}x fp32 eager"
            )
    if "training" not in skip:
        out["training"] = training_rows(args, rates)
        print("\ntrain-model gradient step (Ant 6 x 256x256, batch 256 x T 10, Adam)")
        for k, r in out["training"].items():
            print(
                f"  {k:<6} {r['median_ms']:7.1f} ms/step (best {r['best_ms']:.1f}), {r['steps_per_s']:.2f} steps/s, "
                f"{r['gflops']:.1f} GFLOP/s = {100 * r['share_of_matmul_rate']:.0f} % of the {k} matmul rate"
                + (f", {r['speedup']:.2f}x fp32" if "speedup" in r else "")
            )
    if args.json:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
