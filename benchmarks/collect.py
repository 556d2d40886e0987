"""Collection throughput vs the raw dm_control env.step loop, measured in one run.

    .venv/bin/python benchmarks/collect.py [--task ant-walk-forward] [--episodes 4] [--steps 500]

Prints env steps/s of (a) a bare loop over the dm_control environment with Gaussian
actions, (b) `mbrl collect` with one worker (policy, log-probs, physics states, HDF5
writes), and their ratio. Target: ratio >= 0.8 (logging must not dominate).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mbrl_tools.stages.collect import collect
from mbrl_tools.envs.registry import make_task


def raw_loop(task_name: str, episodes: int, steps: int) -> float:
    task = make_task(task_name, episode_steps=steps)
    raw_env = task.make_env(seed=0).raw  # the dm_control environment itself
    rng = np.random.default_rng(0)
    low, high = np.array(task.spec.action_minimum), np.array(task.spec.action_maximum)
    total, start = 0, time.perf_counter()
    for _ in range(episodes):
        raw_env.reset()
        for _ in range(steps):
            raw_env.step(np.clip(rng.normal(0, 1, task.spec.action_shape), low, high))
            total += 1
    return total / (time.perf_counter() - start)


def collected(task_name: str, episodes: int, steps: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        collect(
            task_name,
            "gaussian:1.0",
            episodes,
            Path(tmp) / "bench.h5",
            workers=1,
            task_config={"episode_steps": steps},
        )
        return episodes * steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--task", default="ant-walk-forward")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    collected(args.task, 1, 10)  # warm up imports and caches
    raw, logged = [], []
    for _ in range(args.repeats):  # interleaved, so machine noise hits both alike
        raw.append(raw_loop(args.task, args.episodes, args.steps))
        logged.append(collected(args.task, args.episodes, args.steps))
    raw_rate, logged_rate = float(np.median(raw)), float(np.median(logged))
    print(
        f"task {args.task}: {args.episodes} episodes x {args.steps} steps, median of {args.repeats}"
    )
    print(f"  raw dm_control env.step loop : {raw_rate:8.0f} steps/s")
    print(f"  mbrl collect (1 worker)      : {logged_rate:8.0f} steps/s")
    print(f"  ratio collect / raw          : {logged_rate / raw_rate:8.2f}  (target >= 0.80)")


if __name__ == "__main__":
    main()
