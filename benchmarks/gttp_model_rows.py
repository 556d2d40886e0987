"""GTTP learned-model step rows for benchmarks/models.py --gttp (numbers in one run).

The ant-gttp structured model (proprioceptive MLPs + the kinematics model + the GTTP
task-observation integrators; `FusedStep` does not take it) at S particles, hidden sizes
as --hidden for both networks: one model step in eager fp32, eager bf16 (autocast, what
the MPC actor ran before `finetune --compile` reached it), and `CompiledModelStep` in fp32
and bf16 (torch.compile of the same step). Rounds are interleaved; the ratios are
against eager bf16 in the same run.
"""

from __future__ import annotations

import statistics
import time

import torch

from mbrl_tools.agents.mpc.model_learning import placeholder_normalizer
from mbrl_tools.core.precision import autocast
from mbrl_tools.envs.registry import make_task
from mbrl_tools.models.fused_step import CompiledModelStep
from mbrl_tools.models.loading import build_model
from mbrl_tools.models.structure import ObsLayout


def main(args) -> None:
    if args.threads:
        torch.set_num_threads(args.threads)
    spec = make_task("ant-gttp").spec
    layout = ObsLayout.from_spec(spec)
    hidden = [int(h) for h in args.hidden.split(",")]
    arch = {
        "class": "StructuredDynamics",
        "hidden": hidden,
        "stochastic": False,
        "integration_scheme": "midpoint",
        "kinematics_hidden": hidden,
    }
    torch.manual_seed(0)
    net = build_model(spec, placeholder_normalizer(layout, spec.action_size), arch).eval()
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(args.particles, layout.size, generator=g) * 0.3
    act = torch.rand(args.particles, spec.action_size, generator=g) * 2 - 1

    def eager(precision):
        def run():
            with autocast(precision):
                return net.step(obs, act).float()

        return run

    compiled = {p: CompiledModelStep(net, p) for p in ("fp32", "bf16")}
    cases = {
        "eager fp32": eager("fp32"),
        "eager bf16": eager("bf16"),
        "compiled fp32": lambda: compiled["fp32"](obs, act),
        "compiled bf16": lambda: compiled["bf16"](obs, act),
    }
    samples: dict[str, list[float]] = {k: [] for k in cases}
    with torch.no_grad():
        for name, fn in cases.items():  # warm-up (the compiled rows compile here: a minute or two)
            start = time.perf_counter()
            fn()
            if name.startswith("compiled"):
                print(
                    f"  {name}: first call (compiling) {time.perf_counter() - start:.0f} s",
                    flush=True,
                )
            for _ in range(3):
                fn()
        for _ in range(args.rounds):
            for name, fn in cases.items():
                start = time.perf_counter()
                for _ in range(args.reps):
                    fn()
                samples[name].append((time.perf_counter() - start) / args.reps * 1e3)
    med = {k: statistics.median(v) for k, v in samples.items()}
    print(
        f"ant-gttp structured model + kinematics model, {args.particles} particles, hidden {hidden}, "
        f"{torch.get_num_threads()} threads; compiled: {all(c.compiled for c in compiled.values())}"
    )
    for name, ms in med.items():
        print(
            f"  {name:14s}: {ms:7.2f} ms per step   eager bf16 / this {med['eager bf16'] / ms:5.2f}x"
        )
