"""The ground-truth model reproduces env.step exactly (states, observations, rewards)."""

import numpy as np
import pytest
import torch

from mbrl_tools.envs.registry import make_task
from mbrl_tools.models.interface import Model
from mbrl_tools.models.simulator import SimulatorModel


@pytest.fixture(scope="module")
def task():
    return make_task("ant-walk-forward", episode_steps=100)


@pytest.fixture()
def env_after_warmup(task):
    """An env a few random steps into an episode: contacts and warm starts matter."""
    env = task.make_env(seed=3)
    timestep = env.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):
        timestep = env.step(rng.uniform(-1, 1, 8))
    return env, timestep


def test_is_a_model(task):
    assert isinstance(SimulatorModel(task), Model)


def _assert_steps_equal_env(model, env, timestep, actions, num):
    """Particles stepped with the env's actions: physics, observations, rewards bit-equal."""
    state = model.start(env, timestep.observation, num)
    for name, value in timestep.observation.items():
        np.testing.assert_array_equal(
            model.observe(state)[name].numpy(), np.repeat(value[None], num, 0), err_msg=name
        )
    for t, action in enumerate(actions):
        state, obs, reward, terminated = model.step(state, torch.as_tensor(action).expand(num, -1))
        timestep = env.step(action)
        np.testing.assert_array_equal(
            model.physics_states(state),
            np.repeat(env.physics_state()[None], num, 0),
            err_msg=f"physics at step {t}",
        )
        for name, value in timestep.observation.items():
            np.testing.assert_array_equal(
                obs[name].numpy(), np.repeat(value[None], num, 0), err_msg=f"{name} at step {t}"
            )
        np.testing.assert_array_equal(reward.numpy(), np.full(num, timestep.reward))
        np.testing.assert_array_equal(terminated.numpy(), np.full(num, timestep.discount == 0.0))
        np.testing.assert_array_equal(state.task_states, np.repeat(env.task_state()[None], num, 0))
        if timestep.last():
            break


def test_rollout_equals_env_step(task, env_after_warmup):
    """Particles stepped with the env's actions match env.step exactly."""
    env, timestep = env_after_warmup
    model = SimulatorModel(task, dtype=torch.float64, threads=2)
    actions = np.random.default_rng(1).uniform(-1.2, 1.2, (25, 8))  # beyond bounds: both clamp
    _assert_steps_equal_env(model, env, timestep, actions, num=4)


@pytest.mark.parametrize("name", ["ant-gttp", "op3-gttp", "op3-walk-forward"])
def test_embodiment_tasks_equal_env_step(name):
    """The task's action -> ctrl map (OP3: servo targets around the walking pose) is the env's."""
    task = make_task(name, episode_steps=50)
    env = task.make_env(seed=2)
    timestep = env.reset()
    rng = np.random.default_rng(3)
    for _ in range(3):
        timestep = env.step(rng.uniform(-0.3, 0.3, task.spec.action_size))
    model = SimulatorModel(task, dtype=torch.float64, threads=2)
    _assert_steps_equal_env(
        model, env, timestep, rng.uniform(-0.3, 0.3, (6, task.spec.action_size)), num=2
    )


def test_step_is_functional_and_reorder_moves_whole_particles(task, env_after_warmup):
    env, timestep = env_after_warmup
    model = SimulatorModel(task, dtype=torch.float64)
    start = model.start(env, timestep.observation, 3)
    rows = start.rows.copy()
    actions = torch.tensor(np.random.default_rng(2).uniform(-1, 1, (3, 8)))
    one = model.step(start, actions)
    np.testing.assert_array_equal(start.rows, rows)  # input untouched
    again = model.step(start, actions)  # same start, same actions: same result
    np.testing.assert_array_equal(one.state.rows, again.state.rows)
    order = torch.tensor([2, 0, 0])
    moved = model.reorder(one.state, order)
    np.testing.assert_array_equal(moved.rows, one.state.rows[[2, 0, 0]])
    # stepping reordered particles == reordering stepped particles
    stepped_moved = model.step(model.reorder(start, order), actions[order])
    np.testing.assert_array_equal(stepped_moved.state.rows, moved.rows)
    np.testing.assert_array_equal(stepped_moved.reward.numpy(), one.reward[order].numpy())


def test_nonfinite_action_fails_only_its_particle(task, env_after_warmup):
    env, timestep = env_after_warmup
    model = SimulatorModel(task)
    state = model.start(env, timestep.observation, 3)
    actions = torch.zeros(3, 8)
    actions[1, 4] = float("nan")
    out = model.step(state, actions)
    assert torch.isnan(out.reward[1]) and torch.isfinite(out.reward[[0, 2]]).all()
    out = model.step(out.state, torch.zeros(3, 8))  # failure is sticky
    assert torch.isnan(out.reward[1]) and torch.isfinite(out.reward[[0, 2]]).all()


def test_start_from_logged_state_with_warmstart(task, env_after_warmup):
    env, timestep = env_after_warmup
    model = SimulatorModel(task, dtype=torch.float64)
    logged = model.start_from_states(
        env.physics_state(), env.task_state(), 2, warmstart=env.data.qacc_warmstart.copy()
    )
    live = model.start(env, timestep.observation, 2)
    actions = torch.full((2, 8), 0.3, dtype=torch.float64)
    a, b = model.step(logged, actions), model.step(live, actions)
    np.testing.assert_array_equal(model.physics_states(a.state), model.physics_states(b.state))


def test_results_do_not_depend_on_thread_count(task, env_after_warmup):
    env, timestep = env_after_warmup
    actions = torch.tensor(np.random.default_rng(4).uniform(-1, 1, (6, 3, 8)))
    results = []
    for threads in (1, 2):
        model = SimulatorModel(task, threads=threads, dtype=torch.float64)
        results.append(model.rollout(model.start(env, timestep.observation, 6), actions))
    np.testing.assert_array_equal(results[0].state.rows, results[1].state.rows)
    np.testing.assert_array_equal(results[0].reward.numpy(), results[1].reward.numpy())
