"""GTTP environment throughput next to raw `mj_step` on the same model, in one run.

For each of ant-gttp and op3-gttp, three loops over control steps, run in alternating
chunks (so that the machine's load hits them alike) and timed by the process's CPU time
(`--clock wall` for wall time):

* env: `env.step` with random Gaussian actions, episodes restarted as they end;
* raw: plain `mujoco.mj_step` on the task's compiled model, `substeps` per call, with the
  controls of the env's first state held (zeros: a resting robot, few contacts), restarted
  every 3000 physics steps (the issue's "raw mj_step throughput");
* same actions: plain `mj_step` driving the env's own trajectory (its first state, its
  actions mapped to ctrl as the env maps them, restarted where its episodes end; exactly the
  env's trajectory while no episode ends early, as on the Ant, which does not fall).

The same-actions loop is checked: from the env's first state, its physics state after
`CHUNK` steps (or the env's first episode end, if sooner) must equal the env's bit for
bit (printed: "same trajectory").

Ratios: env/raw (target >= 0.5 on ant-gttp, issue 13) and env/same, the fraction of the
simulation's own speed the environment keeps (1.0 = no overhead of its own); and the
environment's own time per step, 1/env - 1/same (its Python and wrapper work). Also the
batched observe+reward throughput (states/s) at batch 256 on fresh states, as the planners
use it (MuJoCo's fields included).

    .venv/bin/python benchmarks/gttp_envs.py [--seconds 5] [--clock cpu|wall]
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import mujoco
import numpy as np

from mbrl_tools.envs.physics_state import get_state
from mbrl_tools.envs.registry import make_task

CHUNK = 200  # control steps per turn


def _actions(task) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.clip(rng.normal(0, 0.2, (4096, task.spec.action_size)), -1, 1)


def _controls(task, actions: np.ndarray) -> np.ndarray:
    if hasattr(task, "controls"):
        return task.controls(actions)
    return task.body.action_to_ctrl(actions)  # before Task.controls existed


def env_loop(task) -> Callable[[int], None]:
    env = task.make_env(0)
    env.reset()
    actions, state = _actions(task), {"i": 0}

    def run(n: int) -> None:
        for _ in range(n):
            ts = env.step(actions[state["i"] % len(actions)])
            state["i"] += 1
            if ts.last():
                env.reset()

    return run


def raw_loop(task) -> Callable[[int], None]:
    model, data = task.model, mujoco.MjData(task.model)
    env = task.make_env(0)
    env.reset()
    init = env.physics_state()
    mujoco.mj_setState(model, data, init, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    data.ctrl[:] = env.data.ctrl
    sub, state = task.physics_steps_per_control, {"n": 0}

    def run(n: int) -> None:
        for _ in range(n):
            mujoco.mj_step(model, data, sub)
            state["n"] += sub
            if state["n"] % 3000 < sub:
                mujoco.mj_setState(model, data, init, mujoco.mjtState.mjSTATE_FULLPHYSICS)

    return run


def same_actions_loop(task) -> Callable[[int], None]:
    model, data = task.model, mujoco.MjData(task.model)
    env = task.make_env(0)
    env.reset()
    init = env.physics_state()
    mujoco.mj_setState(model, data, init, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    controls = _controls(task, _actions(task))
    sub, episode, state = task.physics_steps_per_control, task.spec.episode_steps, {"i": 0}

    def run(n: int) -> None:
        for _ in range(n):
            data.ctrl[:] = controls[state["i"] % len(controls)]
            mujoco.mj_step(model, data, sub)
            state["i"] += 1
            if state["i"] % episode == 0:
                mujoco.mj_setState(model, data, init, mujoco.mjtState.mjSTATE_FULLPHYSICS)

    return run


def same_trajectory(task, steps: int = CHUNK) -> tuple[bool, int]:
    """Whether `same_actions_loop`'s physics is the env's own, bit for bit, after `steps`
    control steps or the env's first episode end if sooner (the OP3 falls); and the steps."""
    env = task.make_env(0)
    env.reset()
    model, data = task.model, mujoco.MjData(task.model)
    mujoco.mj_setState(model, data, env.physics_state(), mujoco.mjtState.mjSTATE_FULLPHYSICS)
    actions, controls = _actions(task), _controls(task, _actions(task))
    for i in range(steps):
        last = env.step(actions[i]).last()
        data.ctrl[:] = controls[i]
        mujoco.mj_step(model, data, task.physics_steps_per_control)
        if last:
            break
    return env.physics_state().tobytes() == get_state(model, data).tobytes(), i + 1


def interleaved_rates(
    loops: dict[str, Callable[[int], None]], seconds: float, clock
) -> dict[str, float]:
    """Control steps per second of each loop, run CHUNK steps at a time in turn."""
    for run in loops.values():
        run(CHUNK // 4)  # warm up
    spent = {name: 0.0 for name in loops}
    steps = {name: 0 for name in loops}
    while min(spent.values()) < seconds:
        for name, run in loops.items():
            start = clock()
            run(CHUNK)
            spent[name] += clock() - start
            steps[name] += CHUNK
    return {name: steps[name] / spent[name] for name in loops}


def batched_rate(task, batch: int = 256, repeats: int = 5) -> float:
    env = task.make_env(1)
    env.reset()
    rng = np.random.default_rng(0)
    base = np.repeat(env.physics_state()[None], batch, axis=0)
    states = [
        base
        + np.concatenate([np.zeros((batch, 1)), rng.normal(0, 1e-3, (batch, base.shape[1] - 1))], 1)
        for _ in range(repeats + 1)
    ]  # fresh states each call: no memo
    tstates = np.repeat(env.task_state()[None], batch, axis=0)
    actions = np.zeros((batch, task.spec.action_size))
    task.observe(states[-1], tstates)  # warm up (the fields' batch is built once)
    start = time.perf_counter()
    for s in states[:repeats]:
        task.observe(s, tstates)
        task.reward(s, tstates, actions)
    return batch * repeats / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="per loop")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    args = parser.parse_args()
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    print(f"{args.clock} clock, {args.seconds:g} s per loop in chunks of {CHUNK} control steps")
    for name in ("ant-gttp", "op3-gttp"):
        task = make_task(name)
        sub = task.physics_steps_per_control
        rates = interleaved_rates(
            {"env": env_loop(task), "raw": raw_loop(task), "same": same_actions_loop(task)},
            args.seconds,
            clock,
        )
        batched = batched_rate(task)
        own = 1e6 * (1 / rates["env"] - 1 / rates["same"])
        same, steps = same_trajectory(task)
        print(
            f"{name}: env {rates['env']:7.0f} | raw mj_step {rates['raw']:7.0f} | same actions "
            f"{rates['same']:7.0f} control steps/s ({sub} substeps; same trajectory over {steps} steps: "
            f"{'yes' if same else 'NO'}) | env/raw {rates['env'] / rates['raw']:.2f} "
            f"| env/same {rates['env'] / rates['same']:.2f} | env's own {own:5.1f} us/step "
            f"| batched observe+reward {batched:7.0f} states/s (batch 256)",
            flush=True,
        )


if __name__ == "__main__":
    main()
