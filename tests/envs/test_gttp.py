"""GTTP tasks: batched functions = environment, reward at/away from the target, curriculum."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs import gttp
from mbrl_tools.envs.registry import make_task
from trajectories import env_episode

TASKS = ["ant-gttp", "op3-gttp"]


@pytest.fixture(scope="module", params=TASKS)
def task(request):
    return make_task(request.param, episode_steps=40)


def test_spec_dimensions(task):
    spec = task.spec
    sizes = {g.name: g.size for g in spec.task_groups}
    nj = 8 if spec.embodiment == "ant" else 20
    nb = 12 if spec.embodiment == "ant" else 20
    assert sizes == {
        "target_joints": nj,
        "target_root_pos": 3,
        "target_root_quat": 4,
        "target_bodies_pos": 3 * nb,
        "target_bodies_quat": 4 * nb,
    }
    assert spec.proprio_size == (37 if spec.embodiment == "ant" else 64)
    assert spec.task_state_size == task.layout.size


def test_batched_equals_env(task):
    """Bit for bit: both read MuJoCo's fields through one formula (envs/mujoco_fields.py)."""
    env, states, tstates, obs, rewards, actions, discounts = env_episode(task, seed=5, std=0.3)
    batched = task.observe(states, tstates)
    for name in batched:
        np.testing.assert_array_equal(batched[name], np.array([o[name] for o in obs]), err_msg=name)
    np.testing.assert_array_equal(task.reward(states[1:], tstates[:-1], actions), rewards)
    np.testing.assert_array_equal(task.next_task_state(states[1:], tstates[:-1]), tstates[1:])
    np.testing.assert_array_equal(task.terminated(states[1:], tstates[1:]), discounts == 0)
    assert env.episode_info() == {"targets_reached": 0}
    planner = task.planner_reward(states, tstates, None)
    np.testing.assert_allclose(
        planner,
        gttp.planner_reward_from_obs(
            task.spec.embodiment,
            {k: np.array([o[k] for o in obs]) for k in ("target_root_pos", "target_joints")},
        ),
        atol=1e-8,
    )


def _put_on_target(env, task):
    """Set the robot exactly onto its current target pose, at rest."""
    state = env.task_state()
    sl = task.layout.slices
    data, body = env.data, task.body
    data.qvel[:] = 0.0
    data.qpos[body.root_qpos : body.root_qpos + 7] = state[sl["root_qpos"]]
    data.qpos[body.joint_qpos] = state[sl["joints"]]
    mujoco.mj_forward(env.model, data)
    return state


def _holding_action(task, env, joints):
    if task.spec.embodiment == "op3":
        return task.body.ctrl_to_action(joints)
    return task.body.hold_ctrl(env.data, joints)


def test_on_target_dense_max_then_sparse_after_n_steps(task):
    env = task.make_env(11)
    env.reset()
    state = _put_on_target(env, task)
    here = env.physics_state()[None]
    dense = task.dense_reward(here, state[None])[0]
    assert dense == pytest.approx(1.0, abs=1e-9)
    assert task.planner_reward(here, state[None], None)[0] == pytest.approx(0.8, abs=1e-9)
    n = task.constants.steps
    joints = state[task.layout.slices["joints"]]
    for step in range(1, n + 1):
        ts = env.step(_holding_action(task, env, joints))
        assert ts.reward > task.constants.threshold
        if step < n:
            assert ts.reward < 2.0, f"sparse reward too early at step {step}"
    assert ts.reward > task.constants.sparse
    assert env.episode_info()["targets_reached"] == 1
    new = env.task_state()
    assert new[task.layout.slices["counter"]][0] == 0
    assert not np.allclose(
        new[task.layout.slices["root_qpos"]], state[task.layout.slices["root_qpos"]]
    )


def test_sparse_counter_in_batched_functions(task):
    env = task.make_env(2)
    env.reset()
    state = _put_on_target(env, task)
    here = env.physics_state()[None]
    n = task.constants.steps
    s = state[None]
    for step in range(1, n + 1):
        r = task.reward(here, s, np.zeros((1, task.spec.action_size)))[0]
        assert (r > task.constants.sparse) == (step == n)
        s = task.next_task_state(here, s)
    assert (
        s[0, task.layout.slices["reached"]][0] == 1 and s[0, task.layout.slices["counter"]][0] == 0
    )


def test_reward_falls_moving_away(task):
    env = task.make_env(4)
    env.reset()
    state = _put_on_target(env, task)
    base = env.physics_state()
    layout = task.body.kin.layout
    qpos_slice = layout.slices["qpos"]
    shifts = np.array([0.0, 0.02, 0.05, 0.1, 0.3, 1.0, 3.0, 10.0])
    states = np.repeat(base[None], len(shifts), axis=0)
    states[:, qpos_slice.start + task.body.root_qpos] += shifts  # move away along x
    tstates = np.repeat(state[None], len(shifts), axis=0)
    for values in (task.dense_reward(states, tstates), task.planner_reward(states, tstates, None)):
        assert np.all(np.diff(values) < 0)
    assert task.dense_reward(states, tstates)[-1] < 0.01


@pytest.mark.parametrize("offset", [0, 1, 4])
def test_curriculum_distance_and_heading(task, offset):
    """Target m + 1 (after m reached) lies U[k a, k b] away, k = min((m + offset) / M, 1):
    offset 0 puts the first target under the robot, the default 1 a phase away."""
    task = make_task(task.spec.name, episode_steps=40, curriculum_offset=offset)
    assert task.spec.config["curriculum_offset"] == offset
    c = task.constants
    env = task.make_env(9)
    env.reset()
    first = env.task_state()
    agent_xy = env.data.qpos[task.body.root_qpos : task.body.root_qpos + 2].copy()
    rq = task.layout.slices["root_qpos"]
    k0 = min(offset / c.phases, 1.0)
    d0 = np.linalg.norm(first[rq][:2] - agent_xy)
    assert k0 * c.dist_min - 1e-9 <= d0 <= k0 * c.dist_max + 1e-9
    distances = []
    for _ in range(6):  # reach targets by standing on them
        state = _put_on_target(env, task)
        reached = int(state[task.layout.slices["reached"]][0])
        joints = state[task.layout.slices["joints"]]
        for _ in range(c.steps):
            env.step(_holding_action(task, env, joints))
        new = env.task_state()
        assert int(new[task.layout.slices["reached"]][0]) == reached + 1
        k = min((reached + 1 + offset) / c.phases, 1.0)
        dist = np.linalg.norm(
            new[rq][:2] - env.data.qpos[task.body.root_qpos : task.body.root_qpos + 2]
        )
        distances.append(dist)
        # the agent moved a little during the hold; allow for it
        assert k * c.dist_min - 0.05 <= dist <= k * c.dist_max + 0.05


def test_curriculum_and_episode_length_defaults_and_bad_values():
    ant = make_task("ant-gttp")
    assert ant.spec.config["curriculum_offset"] == gttp.DEFAULT_CURRICULUM_OFFSET == 1
    assert ant.spec.episode_steps == 500 and make_task("op3-gttp").spec.episode_steps == 1000
    for bad in (5, -1, 1.5, True, "m+1"):
        with pytest.raises(MbrlError, match="curriculum_offset must be an integer") as info:
            make_task("ant-gttp", curriculum_offset=bad)
        assert "\n" not in str(info.value)
    for bad in (0, -3):
        with pytest.raises(MbrlError, match="episode_steps must be"):
            make_task("ant-gttp", episode_steps=bad)


def test_ghost_renders_target():
    task = make_task("op3-gttp", episode_steps=5)
    env = task.make_env(0)
    env.reset()
    physics = env.physics
    try:
        with_ghost = physics.render(height=64, width=64)
    except Exception as exc:  # noqa: BLE001 - no GL here
        pytest.skip(f"no rendering backend: {exc}")
    ghost = physics.ghost_qpos.copy()
    physics.ghost_qpos = ghost.copy()
    physics.ghost_qpos[:2] += 0.3  # move the ghost aside: the image must change
    moved = physics.render(height=64, width=64)
    assert with_ghost.shape == (64, 64, 3)
    assert np.abs(with_ghost.astype(int) - moved.astype(int)).sum() > 0
    assert task.body.model.nmocap == 0  # the ghost is not part of the simulated model


@pytest.mark.parametrize("embodiment", ["ant", "op3"])
def test_single_state_path_equals_batched_bit_for_bit(embodiment):
    """The env's Python-float reward/observation = the planners' numpy batch, on random poses."""
    from mbrl_tools.envs.gttp_reward import (
        OneState,
        PoseFeatures,
        dense_reward,
        relative_quats,
        task_observation,
    )

    rng = np.random.default_rng(7)
    nb, ne, nj = (13, 0, 8) if embodiment == "ant" else (21, 5, 20)
    batch = 200

    def features(base=None, scale=1.0):
        """Random features, or `base` plus noise of `scale` (near the target: no term vanishes)."""
        shapes = [(3,), (nb, 3), (nb, 4), (3,), (ne, 3), (nj,), (nj,)]
        scale = np.broadcast_to(scale, (batch,))
        values = [
            rng.normal(size=(batch,) + shape) * scale.reshape((batch,) + (1,) * len(shape))
            for shape in shapes
        ]
        if base is not None:
            values = [
                v + getattr(base, f) for v, f in zip(values, PoseFeatures.__dataclass_fields__)
            ]
        values[2] /= np.linalg.norm(values[2], axis=-1, keepdims=True)
        values[1][:, 0] = values[0]  # the torso is the first pose body
        return PoseFeatures(*values)

    target = features()
    agent = features(target, scale=np.geomspace(1e-3, 0.3, batch))
    agent.com[3] = target.com[3]  # on target: zero distances
    agent.body_quat[3], agent.body_pos[3] = target.body_quat[3], target.body_pos[3]
    agent.root_pos[3] = agent.body_pos[3, 0]
    torso_mat = rng.normal(size=(batch, 9))
    mass = gttp.CONSTANTS[embodiment].mass_multiplier
    dense = dense_reward(embodiment, mass, agent, target)
    np.testing.assert_array_equal(
        dense, dense_reward(embodiment, mass, agent, target, relative_quats(agent, target))
    )
    obs = task_observation(agent, target, torso_mat)
    flat = np.concatenate(
        [
            obs[k]
            for k in (
                "target_joints",
                "target_root_pos",
                "target_root_quat",
                "target_bodies_pos",
                "target_bodies_quat",
            )
        ],
        axis=1,
    )
    assert (obs["target_bodies_quat"][:, ::4] >= 0).all() and (
        obs["target_root_quat"][:, 0] >= 0
    ).all()
    for i in range(batch):
        one = OneState(
            embodiment,
            mass,
            PoseFeatures(
                *(getattr(target, f)[i : i + 1] for f in PoseFeatures.__dataclass_fields__)
            ),
        )
        bodies = np.concatenate(
            [agent.body_pos[i], agent.body_quat[i]], axis=-1
        ).tolist()  # position, quaternion
        value, task_obs = one.step(
            agent.root_pos[i].tolist(),
            bodies,
            agent.com[i].tolist(),
            agent.app[i].tolist(),
            agent.joints[i].tolist(),
            agent.joints_vel[i].tolist(),
            torso_mat[i].tolist(),
        )
        assert value == dense[i], i
        np.testing.assert_array_equal(np.array(task_obs), flat[i], err_msg=str(i))


def test_nonfinite_action_raises_physics_error_as_dm_control_does():
    from dm_control.rl.control import PhysicsError

    task = make_task("ant-gttp", episode_steps=5)
    env = task.make_env(0)
    env.reset()
    with pytest.raises(PhysicsError, match="mjWARN_BADCTRL"):
        env.step(np.full(task.spec.action_size, np.nan))


@pytest.mark.parametrize("name", TASKS)
def test_env_step_fast_paths(name):
    """The step's shortcuts: `proprio_one` from an offset = from its own list; the
    PhysicsEnv's TimeStep passed on as the Environment's (float reward and discount,
    MID until the episode's last step, then LAST)."""
    task = make_task(name, episode_steps=4)
    env = task.make_env(0)
    env.reset()
    hooks, body = env.raw.hooks, task.body
    start = hooks._cuts[3]
    assert body.proprio_one(hooks._read or hooks._gather.read(), start) == body.proprio_one(
        (hooks._read or hooks._gather.read())[start:]
    )
    kinds = []
    for _ in range(4):
        ts = env.step(np.zeros(task.spec.action_size))
        assert type(ts.reward) is float and type(ts.discount) is float
        assert all(
            v.dtype == np.float64 and v.shape == g.shape and v.flags.writeable
            for v, g in zip(ts.observation.values(), task.spec.observation_groups)
        )
        assert list(ts.observation) == [g.name for g in task.spec.observation_groups]
        kinds.append(ts.step_type)
        if ts.last():
            break
    assert kinds[-1].last() and all(k.mid() for k in kinds[:-1])
