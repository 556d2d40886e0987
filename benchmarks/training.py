"""Dynamics-model training step, fp32 against bf16 autocast (`--precision`), in one run.

    .venv/bin/python benchmarks/training.py [--threads 1] [--steps 10]

One `mbrl train-model` gradient step on the Ant structured model (256x256 per group,
batch 256 windows of T=10, the open-loop multi-step loss, Adam), timed in interleaved
rounds for each precision; prints ms per step, the bf16 speed-up and the two losses on
the same batch (random inputs: a speed benchmark, not a training run).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from models import ant_spec
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.losses import multistep_loss
from mbrl_tools.models.normalizer import Normalizer
from mbrl_tools.core.precision import autocast, cpu_isa


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=5, help="steps per timed round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    spec = ant_spec()
    p, nu, d = spec.proprio_size, spec.action_size, spec.proprio_size + 3
    rng = np.random.default_rng(0)
    norm = Normalizer(
        np.zeros(p + nu, np.float32),
        np.ones(p + nu, np.float32),
        np.zeros(p, np.float32),
        np.ones(p, np.float32),
        np.ones(d, np.float32),
    )
    obs = torch.as_tensor(rng.normal(size=(256, 10, d)).astype(np.float32))
    obs[..., -3:] = torch.nn.functional.normalize(obs[..., -3:], dim=-1)
    actions = torch.as_tensor(rng.uniform(-1, 1, (256, 9, nu)).astype(np.float32))
    runs = {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = StructuredDynamics(spec, norm).train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)

        def step(model=model, opt=opt, precision=precision) -> float:
            with autocast(precision):
                loss = multistep_loss(model, obs, actions, model.loss_std).float()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return float(loss.detach())

        runs[precision] = (step, step(), [])
    for _ in range(args.rounds):
        for precision, (step, _, times) in runs.items():
            start = time.perf_counter()
            for _ in range(args.steps):
                step()
            times.append((time.perf_counter() - start) / args.steps * 1e3)
    ms = {k: min(v[2]) for k, v in runs.items()}
    print(
        f"train-model step, Ant 256x256 x 6 groups, batch 256 x T=10, {args.threads} threads, CPU {cpu_isa()}"
    )
    for precision in runs:
        print(
            f"  {precision}: {ms[precision]:8.1f} ms / step   first-step loss {runs[precision][1]:.7g}"
        )
    print(f"  bf16 speed-up: {ms['fp32'] / ms['bf16']:.2f}x")


if __name__ == "__main__":
    main()
