"""Task registry, specs, and batched observation/reward functions vs the environment."""

import json

import numpy as np
import pytest

from mbrl_tools.envs.registry import UnknownTaskError, make_task, task_names
from mbrl_tools.core.spec import TaskSpec
from trajectories import env_episode

FOUNDATION_TASKS = [
    "ant-walk-forward",
    "ant-walk-backward",
    "point-mass-reach",
    "walker-stand",
    "walker-walk",
    "walker-run",
    "humanoid-stand",
    "humanoid-walk",
    "humanoid-run",
]


def _trajectory(task, steps, seed=0, std=0.7):
    """Step the real environment; return what it observed and the logged states."""
    _, states, task_states, obs, rewards, actions, _ = env_episode(task, seed, std, steps)
    return obs, states, task_states, actions, rewards


def test_registry_lists_the_foundation_tasks():
    names = task_names()
    for name in FOUNDATION_TASKS:
        assert name in names


def test_unknown_task_is_refused_with_the_known_names():
    with pytest.raises(UnknownTaskError, match="unknown task 'ant-fly'.*ant-walk-forward"):
        make_task("ant-fly")


def test_ant_proprioception_is_the_papers_37_dimensions():
    spec = make_task("ant-walk-forward").spec
    assert [g.name for g in spec.proprio_groups] == [
        "joints_pos",
        "joints_vel",
        "sensors_velocimeter",
        "sensors_gyro",
        "end_effectors_pos",
        "world_zaxis",
    ]
    assert spec.proprio_size == 37
    assert [(g.name, g.shape) for g in spec.task_groups] == [("target_direction", (3,))]
    assert spec.control_dt == pytest.approx(0.02) and spec.physics_dt == pytest.approx(0.005)
    assert spec.action_shape == (8,) and spec.action_minimum == (-1.0,) * 8


def test_spec_json_round_trip_and_mismatch_report():
    ant = make_task("ant-walk-forward").spec
    again = TaskSpec.from_json(json.loads(json.dumps(ant.to_json())))
    assert again == ant
    walker = make_task("walker-walk").spec
    errors = ant.compatibility_errors(walker)
    assert any("embodiment 'walker' != 'ant'" in e for e in errors)
    assert any("action shape (6,) != (8,)" in e for e in errors)
    assert make_task("ant-walk-backward").spec.compatibility_errors(ant) == []


@pytest.mark.parametrize("name", FOUNDATION_TASKS)
def test_batched_functions_equal_the_environment(name):
    task = make_task(name, episode_steps=60)
    obs, states, task_states, actions, rewards = _trajectory(task, 60)
    batched = task.observe(states, task_states)
    assert set(batched) == {g.name for g in task.spec.observation_groups}
    # Tasks on MuJoCo's fields (envs/mujoco_fields.py) are bit-equal; numpy kinematics is not.
    tol = {} if task.fields is not None else {"atol": 1e-9, "rtol": 1e-9}
    check = np.testing.assert_allclose if tol else np.testing.assert_array_equal
    for group in task.spec.observation_groups:
        env_values = np.array([o[group.name] for o in obs])
        assert batched[group.name].shape == (len(states),) + group.shape
        check(batched[group.name], env_values, err_msg=group.name, **tol)
    batched_reward = task.reward(states[1:], task_states[:-1], actions)
    assert batched_reward.shape == rewards.shape
    check(batched_reward, rewards, **tol)


def test_walking_reward_sign_follows_direction():
    """Same motion, opposite corridor direction: the reward flips sign."""
    fwd = make_task("ant-walk-forward", episode_steps=30)
    bwd = make_task("ant-walk-backward", episode_steps=30)
    _, states, task_states, actions, rewards = _trajectory(fwd, 30)
    back = bwd.reward(states[1:], -task_states[:-1], actions)
    np.testing.assert_allclose(back, -rewards, atol=1e-12)
    assert np.abs(rewards).max() > 1e-3  # the Ant did move


def test_episode_is_truncated_at_episode_steps_with_discount_one():
    task = make_task("ant-walk-forward", episode_steps=7)
    env = task.make_env(0)
    timestep = env.reset(seed=1)
    n = 0
    while not timestep.last():
        timestep = env.step(np.zeros(8))
        n += 1
    assert n == 7 and timestep.discount == 1.0


def test_reset_with_the_same_seed_repeats_the_episode():
    task = make_task("walker-walk", episode_steps=5)
    env = task.make_env(0)
    first = env.reset(seed=11).observation
    env.step(np.ones(6) * 0.3)
    again = env.reset(seed=11).observation
    other = env.reset(seed=12).observation
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    assert any(not np.array_equal(first[k], other[k]) for k in first)
