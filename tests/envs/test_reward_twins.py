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
    obs = {"target_root_pos": rng.normal(0, 0.5, (64, 3)), "target_joints": rng.normal(0, 0.7, (64, nj))}
    expected = planner_reward_from_obs(embodiment, obs)
    got = planner_reward_torch(embodiment)({k: torch.as_tensor(v) for k, v in obs.items()})
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)


def test_op3_walk_reward_twin():
    rng = np.random.default_rng(1)
    vel, direction = rng.normal(size=(32, 3)), rng.normal(size=(32, 3))
    joints = WALK_POSE + rng.normal(0, 0.3, (32, 20))
    expected = walk_reward(vel, direction, joints)
    got = walk_reward_torch(*(torch.as_tensor(x, dtype=torch.float32) for x in (vel, direction, joints)))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-5, atol=1e-6)


def test_ant_walk_reward_twin():
    task = make_task("ant-walk-forward", episode_steps=6)
    _, states, tstates, obs, rewards, actions, _ = env_episode(task, seed=2, std=0.5)
    expected = task.reward(states[1:], tstates[1:], actions)
    batch = task.observe(states[1:], tstates[1:])
    got = ant_walk_reward_torch(torch.as_tensor(batch["sensors_velocimeter"]), torch.as_tensor(batch["target_direction"]))
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(expected, rewards, rtol=1e-5, atol=1e-6)
