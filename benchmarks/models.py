"""Benchmark of the learned dynamics model's hot path (one command, numbers in one run).

    python benchmarks/models.py [--particles 250] [--hidden 256,256] [--threads 2] [--device cpu] [--json]
    python benchmarks/models.py --fused [--compile] | --gttp   (the fused / GTTP step rows)

Reports, for the Ant structured model (6 per-group MLPs, 45 inputs):
* one batched model step (network + joint-angle equation + target-direction integrator)
  for S particles, and an H-step open-loop rollout, in microseconds;
* the same with the G groups evaluated as separate nn.Sequential MLPs, and the ratio;
* achieved GFLOP/s of the fused network against one plain matmul of the same FLOP
  count ([S, 256] @ [256, N]) timed in the same run.
Timings are medians over interleaved rounds (the machine is shared: compare ratios).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.losses import open_loop
from mbrl_tools.models.normalizer import Normalizer

ANT_GROUPS = (
    ("joints_pos", 8),
    ("joints_vel", 8),
    ("sensors_velocimeter", 3),
    ("sensors_gyro", 3),
    ("end_effectors_pos", 12),
    ("world_zaxis", 3),
)


def ant_spec() -> TaskSpec:
    """The ant-walk spec's groups and timing (built without compiling MuJoCo)."""
    groups = tuple(ObsGroup(n, (s,), True) for n, s in ANT_GROUPS) + (
        ObsGroup("target_direction", (3,), False),
    )
    return TaskSpec(
        "ant-walk-forward", "ant", groups, (8,), (-1.0,) * 8, (1.0,) * 8, 0.02, 0.005, 1000, 3, 0
    )


def time_us(fn, sync, reps: int) -> float:
    sync()
    start = time.perf_counter()
    for _ in range(reps):
        fn()
    sync()
    return (time.perf_counter() - start) / reps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--particles", type=int, default=250)
    parser.add_argument("--horizon", type=int, default=10)
    parser.add_argument("--hidden", default="256,256")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default: torch's)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--reps", type=int, default=20, help="calls per timed round")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--fused",
        action="store_true",
        help="only the fused-step rows (fp32/bf16, eager/compiled) "
        "against the measured matmul peak (benchmarks/fused_step_rows.py)",
    )
    parser.add_argument(
        "--compile", action="store_true", help="with --fused: also the torch.compile rows"
    )
    parser.add_argument(
        "--gttp",
        action="store_true",
        help="only the ant-gttp model-step rows: eager and "
        "compiled (CompiledModelStep), fp32 and bf16 (benchmarks/gttp_model_rows.py)",
    )
    args = parser.parse_args()
    if args.gttp:
        import gttp_model_rows

        gttp_model_rows.main(args)
        return
    if args.fused:
        import fused_step_rows

        fused_step_rows.main(args)
        return
    if args.threads:
        torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    sync = (lambda: torch.cuda.synchronize()) if dev.type == "cuda" else (lambda: None)
    spec = ant_spec()
    p, nu = spec.proprio_size, spec.action_size
    d = p + 3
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
    fused = StructuredDynamics(spec, norm, hidden).to(dev).eval()
    separate = StructuredDynamics(spec, norm, hidden).to(dev).eval()
    separate.net = fused.net.separate().to(dev)
    s, h = args.particles, args.horizon
    obs = torch.randn(s, d, device=dev)
    obs[:, -3:] = torch.nn.functional.normalize(obs[:, -3:], dim=-1)
    act = torch.rand(s, nu, device=dev) * 2 - 1
    acts = torch.rand(s, h, nu, device=dev) * 2 - 1
    x = torch.randn(s, p + nu, device=dev)
    flops = fused.net.flops_per_sample() * s
    n_cols = max(1, round(flops / (2 * s * hidden[0])))
    a_mat, b_mat = torch.randn(s, hidden[0], device=dev), torch.randn(hidden[0], n_cols, device=dev)
    cases = {
        "step_fused": lambda: fused.step(obs, act),
        "step_separate": lambda: separate.step(obs, act),
        "rollout_fused": lambda: open_loop(fused, obs, acts),
        "rollout_separate": lambda: open_loop(separate, obs, acts),
        "net_fused": lambda: fused.net(x),
        "net_separate": lambda: separate.net(x),
        "matmul_same_flops": lambda: a_mat @ b_mat,
    }
    with torch.no_grad():
        assert torch.allclose(fused.step(obs, act), separate.step(obs, act), atol=1e-4)
        for fn in cases.values():  # warm-up
            for _ in range(5):
                fn()
        samples: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(args.rounds):
            for name, fn in cases.items():
                reps = max(1, args.reps // h) if name.startswith("rollout") else args.reps
                samples[name].append(time_us(fn, sync, reps))
    med = {k: statistics.median(v) for k, v in samples.items()}
    gflops = lambda us: flops / (us * 1e-6) / 1e9
    result = {
        "device": str(dev),
        "threads": torch.get_num_threads(),
        "particles": s,
        "horizon": h,
        "hidden": list(hidden),
        "groups": len(ANT_GROUPS),
        "flops_per_network_call": flops,
        "step_us": {"fused": med["step_fused"], "separate": med["step_separate"]},
        "rollout_us": {"fused": med["rollout_fused"], "separate": med["rollout_separate"]},
        "network_us": {
            "fused": med["net_fused"],
            "separate": med["net_separate"],
            "matmul_same_flops": med["matmul_same_flops"],
        },
        "separate_over_fused": {
            "step": med["step_separate"] / med["step_fused"],
            "rollout": med["rollout_separate"] / med["rollout_fused"],
            "network": med["net_separate"] / med["net_fused"],
        },
        "gflops": {
            "fused_network": gflops(med["net_fused"]),
            "separate_network": gflops(med["net_separate"]),
            "plain_matmul": 2 * s * hidden[0] * n_cols / (med["matmul_same_flops"] * 1e-6) / 1e9,
        },
    }
    result["gflops"]["fused_over_matmul"] = (
        result["gflops"]["fused_network"] / result["gflops"]["plain_matmul"]
    )
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(
        f"Ant structured model, {s} particles, hidden {hidden}, {len(ANT_GROUPS)} groups, "
        f"{result['threads']} threads on {dev}"
    )
    print(
        f"  one step      : fused {med['step_fused']:9.1f} us   separate {med['step_separate']:9.1f} us   "
        f"separate/fused {result['separate_over_fused']['step']:.2f}x"
    )
    print(
        f"  {h}-step rollout: fused {med['rollout_fused']:9.1f} us   separate {med['rollout_separate']:9.1f} us   "
        f"separate/fused {result['separate_over_fused']['rollout']:.2f}x"
    )
    print(
        f"  network only  : fused {med['net_fused']:9.1f} us   separate {med['net_separate']:9.1f} us"
    )
    print(
        f"  GFLOP/s       : fused net {result['gflops']['fused_network']:.1f}, separate net "
        f"{result['gflops']['separate_network']:.1f}, plain matmul of the same FLOPs "
        f"{result['gflops']['plain_matmul']:.1f} (fused reaches {result['gflops']['fused_over_matmul']:.0%})"
    )


if __name__ == "__main__":
    main()
