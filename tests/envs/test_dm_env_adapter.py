"""The dm_env adapter: dm_env's own test suite (`EnvironmentTestMixin`) on every task, the
same episodes as the project's environment (same seed, same actions: same bits), and the
end of an episode as dm_env says it (LAST; discount 0 on a fall, 1 at the time limit)."""

import dm_env
import numpy as np
import pytest
from absl.testing import absltest
from dm_env import test_utils

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.dm_env_adapter import DmEnvAdapter, make_dm_env
from mbrl_tools.envs.registry import make_task, task_names

TASKS = task_names()
FALLING = [n for n in TASKS if n.startswith("op3-")]  # episodes end when the OP3 falls
EPISODE_STEPS = 5


def _actions(spec, count, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.uniform(spec.minimum, spec.maximum) for _ in range(count)]


def _suite_case(name):
    """dm_env's interface tests for task `name`: episodes of 5 steps, 12 random actions per
    sequence, so `test_longer_action_sequence` crosses two LASTs and the FIRSTs after them."""

    class Case(test_utils.EnvironmentTestMixin, absltest.TestCase):
        def make_object_under_test(self):
            return make_dm_env(name, seed=0, episode_steps=EPISODE_STEPS)

        def make_action_sequence(self):
            yield from _actions(self.environment.action_spec(), 2 * EPISODE_STEPS + 2)

    Case.__name__ = Case.__qualname__ = "TestDmEnvSuite_" + name.replace("-", "_")
    return Case


for _name in TASKS:
    _case = _suite_case(_name)
    globals()[_case.__name__] = _case
del _name, _case


def test_the_suite_runs_for_every_task():
    assert sorted(k for k in globals() if k.startswith("TestDmEnvSuite_")) == sorted(
        "TestDmEnvSuite_" + n.replace("-", "_") for n in TASKS
    )


@pytest.mark.parametrize("name", TASKS)
def test_specs_are_the_task_specs(name):
    env = make_dm_env(name, episode_steps=EPISODE_STEPS)
    spec = env.task.spec
    obs_spec = env.observation_spec()
    assert list(obs_spec) == [g.name for g in spec.observation_groups]
    assert all(
        obs_spec[g.name].shape == g.shape and obs_spec[g.name].dtype == np.float64
        for g in spec.observation_groups
    )
    action = env.action_spec()
    assert action.shape == tuple(spec.action_shape) and action.dtype == np.float64
    np.testing.assert_array_equal(action.minimum, spec.action_minimum)
    np.testing.assert_array_equal(action.maximum, spec.action_maximum)
    env.close()
    env.close()  # again: a no-op


@pytest.mark.parametrize("name", TASKS)
def test_episodes_equal_the_project_environments(name):
    steps = 8
    seed = 5
    project = make_task(name, episode_steps=steps).make_env(seed=0)
    env = DmEnvAdapter(name, seed=seed, episode_steps=steps)
    for episode in range(2):  # the second: both continue their random streams
        timestep = env.reset()
        expected = project.reset(seed=seed) if episode == 0 else project.reset()
        assert timestep.first() and timestep.reward is None and timestep.discount is None
        for g in timestep.observation:
            np.testing.assert_array_equal(timestep.observation[g], expected.observation[g])
        for action in _actions(env.action_spec(), steps, seed=episode):
            timestep, expected = env.step(action), project.step(action)
            assert (timestep.step_type, timestep.reward, timestep.discount) == (
                expected.step_type,
                expected.reward,
                expected.discount,
            )
            for g in timestep.observation:
                np.testing.assert_array_equal(timestep.observation[g], expected.observation[g])
            if timestep.last():
                break
        assert timestep.last()


def test_the_time_limit_is_last_with_discount_1_and_the_next_step_starts_an_episode():
    env = make_dm_env("point-mass-reach", episode_steps=3)
    first = env.step(np.ones(2))  # a fresh environment: the step is a reset
    assert first.first()
    ends = [env.step(np.ones(2)) for _ in range(3)]
    assert [(t.step_type, t.discount) for t in ends] == [
        (dm_env.StepType.MID, 1.0),
        (dm_env.StepType.MID, 1.0),
        (dm_env.StepType.LAST, 1.0),
    ]
    again = env.step(np.ones(2))
    assert again.first()
    np.testing.assert_array_equal(again.observation["position"], first.observation["position"])


@pytest.mark.parametrize("name", FALLING)
def test_a_fall_is_last_with_discount_0(name):
    env = make_dm_env(name, episode_steps=200)
    env.reset()
    for count, action in enumerate(_actions(env.action_spec(), 200), start=1):
        timestep = env.step(action)
        if timestep.last():
            break
    assert timestep.discount == 0.0 and count < 200  # random actions topple the OP3 in ~30 steps
    assert env.step(action).first()


def test_bad_input_is_one_line():
    with pytest.raises(MbrlError, match="unknown task 'walker-fly'"):
        make_dm_env("walker-fly")
    with pytest.raises(MbrlError, match=r"seed must be an integer in \[0, 2\*\*32\)"):
        make_dm_env("point-mass-reach", seed=2**32)
    env = make_dm_env("point-mass-reach")
    env.reset()
    with pytest.raises(MbrlError, match=r"must have shape \(2,\), got \(1,\)"):
        env.step(np.zeros(1))
