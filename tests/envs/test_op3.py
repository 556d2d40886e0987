"""OP3 embodiment: model location, proprioception, walking tasks, batched = env."""

from __future__ import annotations

import numpy as np
import pytest

from mbrl_tools.envs import embodiments as embodiment_lib
from mbrl_tools.envs.op3 import embodiment as op3_body
from mbrl_tools.envs.op3 import assets as op3_assets
from mbrl_tools.envs.op3.embodiment import WALK_POSE
from mbrl_tools.envs.registry import make_task
from mbrl_tools.core.errors import MbrlError
from trajectories import env_episode


def test_op3_model_facts():
    body = embodiment_lib.get_embodiment("op3")
    m = body.model
    assert (m.nq, m.nv, m.nu) == (27, 26, 20)
    assert m.opt.timestep == pytest.approx(0.002)
    assert m.nsensor == 2  # the added IMU: gyro, velocimeter


@pytest.mark.parametrize("direction", ["forward", "backward"])
def test_walk_spec(direction):
    task = make_task(f"op3-walk-{direction}", episode_steps=10)
    spec = task.spec
    assert spec.proprio_size == 64
    assert [g.name for g in spec.proprio_groups] == [
        "joints_pos",
        "joints_vel",
        "sensors_velocimeter",
        "sensors_gyro",
        "end_effectors_pos",
        "world_zaxis",
    ]
    assert spec.group("target_direction").shape == (3,)
    assert spec.control_dt == pytest.approx(0.03) and task.physics_steps_per_control == 15
    assert spec.action_shape == (20,) and set(spec.action_minimum) == {-1.0}


def test_walk_batched_equals_env():
    """Bit for bit: both read MuJoCo's fields through one formula (envs/mujoco_fields.py)."""
    task = make_task("op3-walk-backward", episode_steps=40)
    _, states, tstates, obs, rewards, actions, discounts = env_episode(task, seed=3, std=0.15)
    batched = task.observe(states, tstates)
    for name in batched:
        np.testing.assert_array_equal(batched[name], np.array([o[name] for o in obs]), err_msg=name)
    np.testing.assert_array_equal(task.reward(states[1:], tstates[:-1], actions), rewards)
    np.testing.assert_array_equal(task.terminated(states[1:], tstates[1:]), discounts == 0)


def test_walk_pose_regulariser_and_direction():
    fwd = make_task("op3-walk-forward", episode_steps=5)
    _, states, tstates, _, _, actions, _ = env_episode(fwd, seed=0, std=0.0, steps=3)
    bwd = make_task("op3-walk-backward", episode_steps=5)
    # Same state, opposite directions: the velocity term flips, the pose term stays.
    r_f = fwd.reward(states[1:], tstates[:-1], actions)
    r_b = bwd.reward(states[1:], -tstates[:-1], actions)
    joints = fwd.observe(states[1:], tstates[:-1])["joints_pos"]
    pose_term = 0.1 * np.exp(-2 * np.sum((joints - WALK_POSE) ** 2, axis=1) / 20)
    np.testing.assert_allclose(r_f + r_b, 2 * pose_term, atol=1e-10)


def test_op3_falls_and_terminates():
    task = make_task("op3-walk-forward", episode_steps=200)
    env = task.make_env(0)
    env.reset()
    action = np.zeros(20)
    action[[10, 16]] = [-0.6, 0.6]  # both hips flexed hard: the robot folds and falls
    for step in range(200):
        ts = env.step(action)
        if ts.last():
            break
    assert ts.discount == 0.0 and step < 199
    assert task.terminated(env.physics_state()[None], env.task_state()[None])[0]


def test_op3_standing_does_not_terminate():
    task = make_task("op3-walk-forward", episode_steps=30)
    _, _, _, _, _, _, discounts = env_episode(task, seed=1, std=0.0)
    assert len(discounts) == 30 and np.all(discounts == 1.0)


def test_missing_op3_says_how_to_get_it(monkeypatch, mbrl):
    monkeypatch.delenv("MENAGERIE_ROOT", raising=False)
    monkeypatch.setattr(op3_assets, "_package_dir", lambda: None)
    op3_body._op3.cache_clear()
    try:
        with pytest.raises(MbrlError) as info:
            make_task("op3-gttp")
        message = str(info.value)
        assert "\n" not in message
        for hint in (op3_assets.ASSET_PACKAGE, "MENAGERIE_ROOT", "model_path"):
            assert hint in message
        code, _, err = mbrl("tasks", "--task", "op3-walk-forward")
        assert code == 2 and "pip install" in err and len(err.strip().splitlines()) == 1
    finally:
        op3_body._op3.cache_clear()


def test_menagerie_root_and_model_path(monkeypatch, tmp_path):
    found = op3_assets.find_op3_dir()
    monkeypatch.setenv("MENAGERIE_ROOT", str(found.parent))
    assert op3_assets.find_op3_dir() == found
    monkeypatch.setenv("MENAGERIE_ROOT", str(tmp_path))
    with pytest.raises(MbrlError, match="MENAGERIE_ROOT"):
        op3_assets.find_op3_dir()
    assert op3_assets.find_op3_dir(found / "op3.xml") == found
    with pytest.raises(MbrlError, match="model_path"):
        op3_assets.find_op3_dir(tmp_path)
