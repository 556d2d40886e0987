"""GTTP environment throughput next to raw `mj_step` on the same model, in one run.

For each of ant-gttp and op3-gttp: control steps/s of the environment (random Gaussian
actions, episodes restarted as they end), physics steps/s of plain `mujoco.mj_step` on
the task's compiled model (same substeps, same controls), and the ratio
env_steps/s / (mj_steps/s / substeps), i.e. the fraction of raw simulation speed the
environment keeps (1.0 = no overhead). Also the batched observe+reward throughput
(states/s) at batch 256, as the planners use it.

    .venv/bin/python benchmarks/gttp_envs.py [--seconds 5]
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from mbrl_tools.envs.registry import make_task


def env_rate(task, seconds: float) -> float:
    env = task.make_env(0)
    env.reset()
    rng = np.random.default_rng(0)
    actions = np.clip(rng.normal(0, 0.2, (4096, task.spec.action_size)), -1, 1)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        ts = env.step(actions[steps % len(actions)])
        steps += 1
        if ts.last():
            env.reset()
    return steps / (time.perf_counter() - start)


def raw_rate(task, seconds: float) -> float:
    model = task.model
    data = mujoco.MjData(model)
    env = task.make_env(0)
    env.reset()
    mujoco.mj_setState(model, data, env.physics_state(), mujoco.mjtState.mjSTATE_FULLPHYSICS)
    data.ctrl[:] = env.data.ctrl
    init = env.physics_state()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        mujoco.mj_step(model, data, 100)
        n += 100
        if n % 3000 == 0:
            mujoco.mj_setState(model, data, init, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return n / (time.perf_counter() - start)


def batched_rate(task, batch: int = 256, repeats: int = 5) -> float:
    env = task.make_env(1)
    env.reset()
    states = np.repeat(env.physics_state()[None], batch, axis=0)
    states[:, 1:] += np.random.default_rng(0).normal(0, 1e-3, states[:, 1:].shape)
    tstates = np.repeat(env.task_state()[None], batch, axis=0)
    actions = np.zeros((batch, task.spec.action_size))
    start = time.perf_counter()
    for _ in range(repeats):
        task.observe(states, tstates)
        task.reward(states, tstates, actions)
    return batch * repeats / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    for name in ("ant-gttp", "op3-gttp"):
        task = make_task(name)
        sub = task.physics_steps_per_control
        env_sps = env_rate(task, args.seconds)
        raw_sps = raw_rate(task, args.seconds)
        batched = batched_rate(task)
        print(f"{name}: env {env_sps:8.0f} control steps/s | raw mj_step {raw_sps:8.0f} physics steps/s "
              f"= {raw_sps / sub:7.0f} control steps/s ({sub} substeps) | ratio env/raw {env_sps * sub / raw_sps:.2f} "
              f"| batched observe+reward {batched:7.0f} states/s (batch 256)")


if __name__ == "__main__":
    main()
