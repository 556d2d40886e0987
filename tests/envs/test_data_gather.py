"""DataGather: one take over an MjData's buffer copies exactly the entries asked for."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mbrl_tools.envs.data_gather import DataGather
from mbrl_tools.envs.registry import make_task


def test_gather_copies_the_entries_in_order_and_follows_the_data():
    model = make_task("ant-gttp").model
    data = mujoco.MjData(model)
    entries = [
        ("xquat", [3, 2]),
        ("qvel", [5, 0]),
        ("xmat", [2]),
        ("sensordata", [1]),
        ("qpos", []),
    ]
    gather = DataGather(data, entries)
    assert gather.sizes == [8, 2, 9, 1, 0]

    def expected():
        return np.concatenate(
            [data.xquat[[3, 2]].ravel(), data.qvel[[5, 0]], data.xmat[2], data.sensordata[[1]]]
        )

    data.qvel[:] = np.arange(model.nv) + 0.5
    for _ in range(3):  # the view is of the live data: each read sees the latest step
        mujoco.mj_step(model, data)
        mujoco.mj_step1(model, data)
        values = gather.read()
        assert isinstance(values, list) and np.array(values).tobytes() == expected().tobytes()


def test_gather_refuses_non_float_fields():
    data = mujoco.MjData(make_task("ant-gttp").model)
    with pytest.raises(ValueError, match="float64"):
        DataGather(data, [("qpos", [0]), ("body_awake", [0])])
