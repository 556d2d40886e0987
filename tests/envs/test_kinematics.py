"""Batched kinematics must equal MuJoCo's own kinematics for arbitrary states."""

import mujoco
import numpy as np
import pytest
from dm_control import suite

from mbrl_tools.envs.kinematics import BatchedKinematics
from mbrl_tools.envs.physics_state import StateLayout, get_state
from mbrl_tools.envs.registry import make_task


def _random_states(model, data, rng, n=6):
    states = []
    for _ in range(n):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = model.qpos0 + rng.normal(0, 0.5, model.nq)
        mujoco.mj_normalizeQuat(model, data.qpos)
        data.qvel[:] = rng.normal(0, 2.0, model.nv)
        states.append(get_state(model, data))
    return np.array(states)


@pytest.mark.parametrize("domain", ["humanoid", "walker"])
def test_bodies_sites_and_subtree_velocity_match_mujoco(domain):
    physics = suite.load(domain, "walk", task_kwargs={"random": 0}).physics
    model, data = physics.model.ptr, physics.data.ptr
    states = _random_states(model, data, np.random.default_rng(1))
    kin_model = BatchedKinematics(model)
    kin = kin_model.compute(states)
    torso = model.body("torso").id
    for i, state in enumerate(states):
        mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(model, data)
        mujoco.mj_subtreeVel(model, data)
        np.testing.assert_allclose(kin.xpos[i], data.xpos, atol=1e-10)
        np.testing.assert_allclose(kin.xmat[i].reshape(-1, 9), data.xmat, atol=1e-10)
        np.testing.assert_allclose(kin.xipos[i], data.xipos, atol=1e-10)
        np.testing.assert_allclose(
            kin_model.subtree_com(kin, torso)[i], data.subtree_com[torso], atol=1e-10
        )
        np.testing.assert_allclose(
            kin_model.subtree_linvel(kin, torso)[i], data.subtree_linvel[torso], atol=1e-9
        )
        for site in range(model.nsite):
            pos, mat = kin_model.site_pose(kin, site)
            np.testing.assert_allclose(pos[i], data.site_xpos[site], atol=1e-10)
            np.testing.assert_allclose(mat[i].reshape(9), data.site_xmat[site], atol=1e-10)
        # Body velocities: compare with mj_objectVelocity (world frame, [rot, lin] at the origin).
        for body in range(1, model.nbody):
            vel = np.zeros(6)
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, body, vel, 0)
            np.testing.assert_allclose(kin.angvel[i, body], vel[:3], atol=1e-9)
            np.testing.assert_allclose(kin.linvel[i, body], vel[3:], atol=1e-9)


def test_state_layout_slices_qpos_and_qvel():
    task = make_task("ant-walk-forward", episode_steps=5)
    env = task.make_env(0)
    env.reset(seed=3)
    layout = StateLayout.of(env.model)
    state = env.physics_state()
    assert layout.size == state.shape[0] == task.spec.physics_state_size
    np.testing.assert_array_equal(layout.get(state, "qpos"), env.data.qpos)
    np.testing.assert_array_equal(layout.get(state, "qvel"), env.data.qvel)
    assert layout.get(state, "time")[0] == env.data.time
