"""MuJoCo's fields of batches of states: bit-equal to mj_forward on the full model."""

import mujoco
import numpy as np
import pytest

from mbrl_tools.envs.mujoco_fields import DEFAULT_FIELDS, FieldsBatch, MujocoFields
from mbrl_tools.envs.physics_state import get_state
from mbrl_tools.envs.registry import make_task


def _random_states(model, rng, n=7):
    data, states = mujoco.MjData(model), []
    for _ in range(n):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = model.qpos0 + rng.normal(0, 0.5, model.nq)
        mujoco.mj_normalizeQuat(model, data.qpos)
        data.qvel[:] = rng.normal(0, 2.0, model.nv)
        states.append(get_state(model, data))
    return np.array(states)


def _forward(model, state):
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mujoco.mj_forward(
        model, data
    )  # contacts, constraints and all: the fields do not depend on them
    return data


@pytest.mark.parametrize("name", ["ant-gttp", "op3-gttp"])
def test_fields_equal_mj_forward_bit_for_bit(name):
    model = make_task(name).model
    states = _random_states(model, np.random.default_rng(0))
    fields = MujocoFields(model).compute(states, threads=2)
    assert len(fields) == len(states)
    for i, state in enumerate(states):
        data = _forward(model, state)
        for field in DEFAULT_FIELDS + ("qpos", "qvel"):
            np.testing.assert_array_equal(
                getattr(fields, field)[i], getattr(data, field), err_msg=field
            )


def test_unread_sensors_are_skipped_and_read_ones_exact():
    task = make_task("ant-walk-forward")
    model, read = task.model, task.fields.model.sensor_needstage < int(mujoco.mjtStage.mjSTAGE_ACC)
    assert 0 < read.sum() < model.nsensor  # velocimeter, gyro, end effectors out of 36
    states = _random_states(model, np.random.default_rng(1))
    fields = task.fields.compute(states)
    columns = np.concatenate(
        [model.sensor_adr[s] + np.arange(model.sensor_dim[s]) for s in np.flatnonzero(read)]
    )
    for i, state in enumerate(states):
        np.testing.assert_array_equal(
            fields.sensordata[i, columns], _forward(model, state).sensordata[columns]
        )


def test_thread_count_and_memo():
    model = make_task("ant-gttp").model
    states = _random_states(model, np.random.default_rng(2), n=5)
    one, two = MujocoFields(model), MujocoFields(model)
    a, b = one.compute(states, threads=1), two.compute(states, threads=3)
    for field in DEFAULT_FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert one.compute(states.copy()) is a  # the same states again: remembered
    assert one.compute(states[:4]) is not a
    with pytest.raises(ValueError):
        a.xpos[0, 0, 0] = 1.0  # read-only: memoised arrays are shared


def test_nonfinite_state_gives_nonfinite_fields_of_its_row_only():
    model = make_task("ant-gttp").model
    states = _random_states(model, np.random.default_rng(3), n=3)
    states[1, 2] = np.nan
    fields = MujocoFields(model).compute(states)
    assert not np.isfinite(fields.xpos[1]).all()
    assert np.isfinite(fields.xpos[[0, 2]]).all()


def test_of_data_is_a_batch_of_one_view():
    task = make_task("ant-gttp")
    env = task.make_env(0)
    env.reset()
    fields = FieldsBatch.of_data(env.data)
    assert fields.xpos.shape == (1, task.model.nbody, 3)
    assert np.shares_memory(fields.xpos, env.data.xpos)
    np.testing.assert_array_equal(
        FieldsBatch.take(fields.qpos, np.array([2, 0])), env.data.qpos[None, [2, 0]]
    )
