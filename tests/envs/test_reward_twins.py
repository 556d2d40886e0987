"""Torch reward twins (used by learned-model planning) equal their numpy originals."""

import numpy as np
import pytest
import torch

from mbrl_tools.envs.ant.walk import walk_reward_torch as ant_walk_reward_torch
from mbrl_tools.envs.gttp import CONSTANTS, planner_reward_from_obs, planner_reward_torch
from mbrl_tools.envs.op3.embodiment import WALK_POSE
from mbrl_tools.envs.op3.walk import walk_reward, walk_reward_torch
from mbrl_tools.envs.registry import make_task
from trajectories import env_episode


@pytest.mark.parametrize("embodiment", sorted(CONSTANTS))
def test_gttp_planner_reward_twin(embodiment):
    rng = np.random.default_rng(0)
    nj = 8 if embodiment == "ant" else 20
    obs = {
        "target_root_pos": rng.normal(0, 0.5, (64, 3)),
        "target_joints": rng.normal(0, 0.7, (64, nj)),
    }
    expected = planner_reward_from_obs(embodiment, obs)
    got = planner_reward_torch(embodiment)({k: torch.as_tensor(v) for k, v in obs.items()})
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)


def test_op3_walk_reward_twin():
    rng = np.random.default_rng(1)
    vel, direction = rng.normal(size=(32, 3)), rng.normal(size=(32, 3))
    joints = WALK_POSE + rng.normal(0, 0.3, (32, 20))
    expected = walk_reward(vel, direction, joints)
    got = walk_reward_torch(
        *(torch.as_tensor(x, dtype=torch.float32) for x in (vel, direction, joints))
    )
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-5, atol=1e-6)


def test_ant_walk_reward_twin():
    task = make_task("ant-walk-forward", episode_steps=6)
    _, states, tstates, obs, rewards, actions, _ = env_episode(task, seed=2, std=0.5)
    expected = task.reward(states[1:], tstates[1:], actions)
    batch = task.observe(states[1:], tstates[1:])
    got = ant_walk_reward_torch(
        torch.as_tensor(batch["sensors_velocimeter"]), torch.as_tensor(batch["target_direction"])
    )
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(expected, rewards, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize(
    "sigmoid,value_at_margin", [("gaussian", 0.1), ("linear", 0.5), ("linear", 0.0)]
)
def test_suite_tolerance_twin(sigmoid, value_at_margin):
    from dm_control.utils import rewards as dm_rewards
    from mbrl_tools.envs.suite.tasks import tolerance_torch

    x = np.linspace(-3.0, 4.0, 141)
    for lower, upper, margin in ((1.2, np.inf, 0.6), (0.0, 0.0, 2.0), (0.5, 1.0, 0.0)):
        expected = dm_rewards.tolerance(
            x,
            bounds=(lower, upper),
            margin=margin,
            sigmoid=sigmoid,
            value_at_margin=value_at_margin,
        )
        got = tolerance_torch(torch.as_tensor(x), lower, upper, margin, sigmoid, value_at_margin)
        np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)


def _suite_rewards(name: str, seed: int = 3):
    from mbrl_tools.envs.registry import observation_reward

    task = make_task(name, episode_steps=40)
    _, states, tstates, obs, rewards, actions, _ = env_episode(task, seed=seed, std=0.5)
    expected = task.reward(states[1:], tstates[1:], actions)
    batch = task.observe(states[1:], tstates[1:])
    got = observation_reward(task.spec)(
        {k: torch.as_tensor(np.array(v)) for k, v in batch.items()}
    ).numpy()
    return got, expected, actions


def test_walker_stand_observation_reward_is_the_task_reward():
    from mbrl_tools.envs.registry import has_observation_task_reward

    got, expected, _ = _suite_rewards("walker-stand")
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)
    assert has_observation_task_reward(make_task("walker-stand").spec)
    assert not has_observation_task_reward(make_task("walker-walk").spec)


def test_walker_walk_observation_reward_is_close_to_the_task_reward():
    # the stand-in reads the root's x velocity for the centre of mass's
    got, expected, _ = _suite_rewards("walker-walk")
    assert np.corrcoef(got, expected)[0, 1] > 0.9
    assert np.abs(got - expected).max() < 0.2


def test_humanoid_stand_observation_reward_is_the_task_reward_less_small_control():
    from dm_control.utils import rewards as dm_rewards

    got, expected, actions = _suite_rewards("humanoid-stand")
    small_control = (
        4 + dm_rewards.tolerance(actions, margin=1, value_at_margin=0, sigmoid="quadratic").mean(-1)
    ) / 5
    np.testing.assert_allclose(got * small_control, expected, rtol=1e-10, atol=1e-12)
