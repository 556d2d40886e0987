"""Fused learned-model step rows for benchmarks/models.py --fused (numbers in one run).

For the Ant structured model (6 groups, 256x256, the paper's size) at S particles: one
model step (network + integration + target direction + reward) for the eager
`StructuredDynamics.step` and for `FusedStep` in fp32 / bf16 (eager, and compiled with
--compile), next to the FLOPs per step and the matmul peaks measured in the same run:
a large 2048^3 matmul in each dtype, and one [6S, 256] x [256, 256] matmul (the same
FLOPs as the hidden layer in one call). "% peak" is the step's FLOP rate over the
large-matmul bf16 peak (the issue's target: >= 50 %).
"""

from __future__ import annotations

import time
import warnings

import torch

from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.fused_step import FusedStep
from mbrl_tools.core.precision import cpu_isa


def _ms(fn, reps: int, rounds: int) -> float:
    for _ in range(3):
        fn()
    out = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(reps):
            fn()
        out.append((time.perf_counter() - start) / reps * 1e3)
    return min(out)  # shared machine: the least-disturbed round


def main(args) -> None:
    warnings.filterwarnings("ignore", category=DeprecationWarning)
    from models import ant_spec  # benchmarks/models.py
    from mbrl_tools.models.normalizer import Normalizer
    import numpy as np

    if args.threads:
        torch.set_num_threads(args.threads)
    spec = ant_spec()
    p, nu, d = spec.proprio_size, spec.action_size, spec.proprio_size + 3
    rng = np.random.default_rng(0)
    norm = Normalizer(
        rng.normal(size=p + nu).astype(np.float32),
        np.ones(p + nu, np.float32),
        np.zeros(p, np.float32),
        np.ones(p, np.float32),
        np.ones(d, np.float32),
    )
    torch.manual_seed(0)
    hidden = tuple(int(h) for h in args.hidden.split(","))
    model = StructuredDynamics(spec, norm, hidden).eval()
    s = args.particles
    obs = torch.randn(s, d)
    obs[:, -3:] = torch.nn.functional.normalize(obs[:, -3:], dim=-1)
    act = torch.rand(s, nu) * 2 - 1
    reward = lambda o: (o["sensors_velocimeter"] * o["target_direction"]).sum(-1)
    flops = model.net.flops_per_sample() * s
    big = {dt: torch.randn(2048, 2048, dtype=dt) for dt in (torch.float32, torch.bfloat16)}
    same = {
        dt: (torch.randn(6 * s, hidden[0], dtype=dt), torch.randn(hidden[0], hidden[-1], dtype=dt))
        for dt in (torch.float32, torch.bfloat16)
    }
    cases = {
        "eager StructuredDynamics.step fp32": lambda: reward(
            model.layout.unflatten(model.step(obs, act))
        )
    }
    warm = {}
    for precision in ("fp32", "bf16"):
        for compile in (False, True) if args.compile else (False,):
            fused = FusedStep(model, reward, precision, compile=compile)
            start = time.perf_counter()
            with torch.no_grad():
                fused(obs, act)
            name = f"FusedStep {precision}{' compiled' if compile else ''}"
            warm[name] = time.perf_counter() - start
            cases[name] = lambda f=fused: f(obs, act)
    with torch.no_grad():
        peak = {
            dt: 2 * 2048**3 / (_ms(lambda m=m: m @ m, 2, 3) * 1e-3) / 1e9 for dt, m in big.items()
        }
        same_rate = {
            dt: 2
            * 6
            * s
            * hidden[0]
            * hidden[-1]
            / (_ms(lambda a=a, b=b: a @ b, args.reps, 5) * 1e-3)
            / 1e9
            for dt, (a, b) in same.items()
        }
        rows = {name: _ms(fn, args.reps, args.rounds) for name, fn in cases.items()}
    bf16_peak = peak[torch.bfloat16]
    print(
        f"Ant structured model step, {s} particles, hidden {hidden}, {torch.get_num_threads()} threads, "
        f"CPU {cpu_isa()}, torch {torch.__version__}"
    )
    print(f"FLOPs per step (network, padding included): {flops / 1e6:.1f} MFLOP")
    print(
        f"matmul peak 2048^3: fp32 {peak[torch.float32]:.0f} GFLOP/s, bf16 {bf16_peak:.0f} GFLOP/s; "
        f"[{6 * s},{hidden[0]}]x[{hidden[0]},{hidden[-1]}]: fp32 {same_rate[torch.float32]:.0f}, "
        f"bf16 {same_rate[torch.bfloat16]:.0f} GFLOP/s"
    )
    base = rows["eager StructuredDynamics.step fp32"]
    print(
        f"{'step':36s} {'ms':>8s} {'GFLOP/s':>8s} {'% bf16 peak':>11s} {'speed-up':>8s}  first call s"
    )
    for name, ms in rows.items():
        rate = flops / (ms * 1e-3) / 1e9
        print(
            f"{name:36s} {ms:8.3f} {rate:8.0f} {rate / bf16_peak:10.0%} {base / ms:8.2f}  "
            f"{warm.get(name, 0.0):.1f}"
        )
