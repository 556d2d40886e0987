"""point-mass-reach: its known optimum, and everything the MPC agent needs (learned-model
reward, the structured model without task groups, the simulator model)."""

import numpy as np
import pytest
import torch
from dm_control.mujoco import wrapper

from mbrl_tools.envs.point.reach import GOAL, known_optimum, reach_reward, reach_reward_torch
from mbrl_tools.envs.registry import make_task
from mbrl_tools.envs.registry import has_observation_task_reward, observation_reward
from mbrl_tools.models.learned import LearnedModel
from mbrl_tools.models.simulator import SimulatorModel
from trajectories import env_episode


def _episode_return(task, policy, seed=0):
    env = task.make_env(seed)
    ts = env.reset(seed=seed)
    total, ys = 0.0, []
    while not ts.last():
        ts = env.step(policy(ts.observation))
        total += ts.reward
        ys.append(ts.observation["position"][1])
    return total, np.array(ys)


def test_the_optimum_is_achieved_by_its_plan_and_bounded_by_its_dual():
    task = make_task("point-mass-reach")
    opt = known_optimum(task.spec.episode_steps)
    assert 0 <= opt.gap < 1e-4, opt
    assert 35.0 < opt.best_return < 36.5  # 50 steps, ~0.9 s to get to the goal 0.5 m away
    plan = iter(opt.controls)
    replayed, ys = _episode_return(task, lambda obs: np.array([next(plan), 0.0]))
    assert replayed == pytest.approx(
        opt.best_return, abs=1e-9
    )  # the dynamics are linear: B u is exact
    assert np.all(ys == 0.0)
    assert np.all(np.abs(opt.controls) <= 1.0) and opt.controls[0] == pytest.approx(1.0)


def test_no_policy_beats_the_bound_and_a_good_controller_comes_close():
    task = make_task("point-mass-reach")
    opt = known_optimum(task.spec.episode_steps)
    goal = np.asarray(GOAL)
    pd = lambda obs: np.clip(8.0 * (goal - obs["position"]) - 4.0 * obs["velocity"], -1, 1)  # noqa: E731
    returns = {
        "pd": _episode_return(task, pd)[0],
        "zero": _episode_return(task, lambda obs: np.zeros(2))[0],
    }
    rng = np.random.default_rng(0)
    returns["random"] = _episode_return(task, lambda obs: np.clip(rng.normal(0, 0.7, 2), -1, 1))[0]
    for name, value in returns.items():
        assert value <= opt.upper_bound, (name, value)
    assert returns["zero"] == 0.0  # the mass never moves: r = 1 - |goal| / |goal|
    assert returns["pd"] > 0.9 * opt.best_return and returns["random"] < 0.5 * opt.best_return, (
        returns
    )


def test_learned_model_reward_is_the_task_reward():
    task = make_task("point-mass-reach", episode_steps=20)
    _, states, task_states, obs, rewards, actions, _ = env_episode(task, seed=1, std=0.8)
    assert has_observation_task_reward(task.spec)
    fn = observation_reward(task.spec)
    batch = {k: torch.as_tensor(np.array([o[k] for o in obs[1:]])) for k in obs[0]}
    np.testing.assert_allclose(fn(batch).numpy(), rewards, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        reach_reward_torch(batch["position"], GOAL).numpy(),
        reach_reward(batch["position"].numpy(), GOAL),
        rtol=1e-12,
    )


def test_structured_model_and_simulator_plan_on_the_point_mass():
    from mbrl_tools.agents.mpc.model_learning import build_agent_model, placeholder_normalizer
    from mbrl_tools.models.structure import ObsLayout, embodiment_groups

    task = make_task("point-mass-reach", episode_steps=10)
    spec = task.spec
    roles = embodiment_groups(spec)
    assert (roles.joint_angles, roles.joint_velocities) == ("position", "velocity")
    layout = ObsLayout.from_spec(spec)
    model = build_agent_model(spec, (8, 8), placeholder_normalizer(layout, spec.action_size))
    assert model.integrators == []  # no task groups to integrate
    env = task.make_env(0)
    ts = env.reset(seed=0)
    learned = LearnedModel(model, spec)
    step = learned.step(learned.start(env, ts.observation, 4), torch.zeros(4, 2))
    assert step.observation["position"].shape == (4, 2) and torch.isfinite(step.reward).all()
    sim = SimulatorModel(task, dtype=torch.float64)
    actions = torch.tensor([[1.0, -0.5]] * 3, dtype=torch.float64)
    out = sim.step(sim.start(env, ts.observation, 3), actions)
    real = env.step(actions[0].numpy())
    np.testing.assert_array_equal(
        out.observation["position"][0].numpy(), real.observation["position"]
    )
    assert float(out.reward[0]) == pytest.approx(real.reward, abs=1e-12)


def test_a_reloaded_physics_is_the_one_that_steps():
    """PhysicsEnv takes its MjData handles again at every reset: after a dm_control reload
    (a new MjData), the env must step the new data, not the old one."""
    env = make_task("point-mass-reach").make_env(seed=0)
    env.reset()
    env.step(np.ones(2))
    physics = env.physics
    old = physics.data.ptr
    physics._reload_from_data(
        wrapper.MjData(physics.model)
    )  # what dm_control's reload_from_* end in
    assert physics.data.ptr is not old
    env.reset()
    start = float(physics.data.time)
    env.step(np.ones(2))
    assert physics.data.time > start
    np.testing.assert_array_equal(physics.data.qpos, physics.data.ptr.qpos)
