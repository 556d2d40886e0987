"""Shared test helper: step a real environment with clipped Gaussian actions and keep
everything the batched functions are compared against."""

from __future__ import annotations

import numpy as np


def env_episode(task, seed: int, std: float, steps: int | None = None):
    """(env, physics states [T+1], task states [T+1], observations [T+1], rewards [T],
    actions [T], discounts [T]) of one episode (or its first `steps` steps)."""
    env = task.make_env(seed)
    ts = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    low, high = np.array(task.spec.action_minimum), np.array(task.spec.action_maximum)
    states, tstates, obs, rewards, actions, discounts = (
        [env.physics_state()],
        [env.task_state()],
        [ts.observation],
        [],
        [],
        [],
    )
    while not ts.last() and (steps is None or len(actions) < steps):
        a = np.clip(rng.normal(0.0, std, task.spec.action_shape), low, high)
        ts = env.step(a)
        actions.append(a)
        states.append(env.physics_state())
        tstates.append(env.task_state())
        obs.append(ts.observation)
        rewards.append(ts.reward)
        discounts.append(ts.discount)
    return (
        env,
        np.array(states),
        np.array(tstates).reshape(len(states), -1),
        obs,
        np.array(rewards),
        np.array(actions),
        np.array(discounts),
    )


def walking_like_start(task, steps: int = 20):
    """(env, timestep) after `steps` uniform-random actions from seed 0: a moving, non-resting
    state to start rollouts from (the fused-step and fused-SMC tests share it)."""
    env = task.make_env(seed=0)
    timestep = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        timestep = env.step(rng.uniform(-1, 1, task.spec.action_size))
    return env, timestep
