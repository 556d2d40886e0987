"""Recording one episode of a behaviour policy, and the seeds of episode i of a run.

Shared by every producer of episodes (`rollout.run_episode` for collect / plan-eval, the
MPO actor), so all of them record the same fields the log schema holds. Lives in the
data layer so that both runners and agents can use it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mbrl_tools.data.episode import Episode
from mbrl_tools.envs.base import Environment, Task


def episode_seeds(base_seed: int, index: int) -> tuple[int, np.random.Generator]:
    """(environment seed, policy generator) of episode `index` of a run seeded `base_seed`."""
    env_seq, policy_seq = np.random.SeedSequence([base_seed, index]).spawn(2)
    return int(env_seq.generate_state(1)[0] & 0x7FFFFFFF), np.random.default_rng(policy_seq)


def record_episode(
    task: Task, env: Environment, policy: Any, env_seed: int, rng: np.random.Generator, index: int
) -> Episode:
    """Run one episode of a behaviour policy (`reset(env)`, `act(env, obs, rng) -> (action,
    log_prob)`) from `env.reset(seed=env_seed)`, recording all the log schema holds."""
    timestep = env.reset(seed=env_seed)
    policy.reset(env)
    groups = [g.name for g in task.spec.observation_groups]
    observations = {g: [timestep.observation[g]] for g in groups}
    physics_states = [env.physics_state()]
    task_states = [env.task_state()]
    actions, rewards, discounts, log_probs = [], [], [], []
    while not timestep.last():
        action, log_prob = policy.act(env, timestep.observation, rng)
        timestep = env.step(action)
        actions.append(action)
        log_probs.append(log_prob)
        rewards.append(timestep.reward)
        discounts.append(timestep.discount)
        for g in groups:
            observations[g].append(timestep.observation[g])
        physics_states.append(env.physics_state())
        task_states.append(env.task_state())
    nu = task.spec.action_size
    return Episode(
        index=index,
        seed=env_seed,
        observations={g: np.asarray(v, dtype=np.float32) for g, v in observations.items()},
        actions=np.asarray(actions, dtype=np.float32).reshape(-1, nu),
        rewards=np.asarray(rewards, dtype=np.float32),
        discounts=np.asarray(discounts, dtype=np.float32),
        log_probs=np.asarray(log_probs, dtype=np.float32),
        physics_states=np.asarray(physics_states, dtype=np.float64),
        task_states=np.asarray(task_states, dtype=np.float64).reshape(len(task_states), -1),
        info={
            **env.episode_info(),
            **(policy.episode_stats() if hasattr(policy, "episode_stats") else {}),
        },
    )


def evaluation_returns(
    task: Task, env: Environment, policy: Any, episodes: int, seed: int
) -> list[float]:
    """Returns of `episodes` episodes of `policy`; episode i starts from seed (seed, i)."""
    returns = []
    for i in range(episodes):
        env_seed, rng = episode_seeds(seed, i)
        returns.append(record_episode(task, env, policy, env_seed, rng, i).episode_return)
    return returns
