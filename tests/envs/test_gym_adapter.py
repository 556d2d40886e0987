"""The gymnasium adapter: gymnasium's own `check_env` on every task, the same episodes as
the project's environment (same seed, same actions: same bits), terminated vs truncated,
registration under the task names, and gymnasium imported by the adapter alone."""

import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.gym_adapter import GymnasiumAdapter, gym_id, register_gymnasium_envs
from mbrl_tools.envs.registry import make_task, task_names

TASKS = task_names()
FALLING = [n for n in TASKS if n.startswith("op3-")]  # episodes end when the OP3 falls
REPO = Path(__file__).resolve().parents[2]

# The one warning check_env gives every MuJoCo observation space (gymnasium's own MuJoCo
# environments included): observations are unbounded.
_UNBOUNDED = (
    "A Box observation space minimum value is -infinity",
    "A Box observation space maximum value is infinity",
)


def _actions(task, count, seed=0):
    low, high = np.asarray(task.spec.action_minimum), np.asarray(task.spec.action_maximum)
    rng = np.random.default_rng(seed)
    return [rng.uniform(low, high).astype(np.float32) for _ in range(count)]


@pytest.mark.parametrize("flatten", [False, True], ids=["dict", "flat"])
@pytest.mark.parametrize("name", TASKS)
def test_gymnasiums_check_env_passes(name, flatten):
    env = gymnasium.make(gym_id(name), episode_steps=5, flatten=flatten)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # spec set by make: the close / re-make checks run too
    others = [str(w.message) for w in caught if not any(u in str(w.message) for u in _UNBOUNDED)]
    assert others == []
    env.close()


@pytest.mark.parametrize("name", TASKS)
def test_episodes_equal_the_project_environments(name):
    steps = 8
    task = make_task(name, episode_steps=steps)
    project = task.make_env(seed=0)
    env = GymnasiumAdapter(name, episode_steps=steps)
    for seed in (3, 11):
        obs, info = env.reset(seed=seed)
        timestep = project.reset(seed=seed)
        assert info == {}
        assert list(obs) == [g.name for g in task.spec.observation_groups]
        for g in obs:
            np.testing.assert_array_equal(obs[g], timestep.observation[g])
        for action in _actions(task, steps, seed):
            obs, reward, terminated, truncated, _ = env.step(action)
            timestep = project.step(action.astype(np.float64))
            assert reward == timestep.reward
            for g in obs:
                np.testing.assert_array_equal(obs[g], timestep.observation[g])
            assert terminated == (timestep.last() and timestep.discount == 0.0)
            assert truncated == (timestep.last() and timestep.discount == 1.0)
            if timestep.last():
                break
        assert terminated or truncated


def test_another_seed_gives_another_episode_and_an_unseeded_reset_continues_the_stream():
    env = GymnasiumAdapter("ant-walk-forward", episode_steps=5)
    first = env.reset(seed=1)[0]["joints_pos"]
    assert not np.array_equal(first, env.reset(seed=2)[0]["joints_pos"])
    np.testing.assert_array_equal(first, env.reset(seed=1)[0]["joints_pos"])
    after_1 = env.reset()[0]["joints_pos"]
    assert not np.array_equal(after_1, first)
    env.reset(seed=1)
    np.testing.assert_array_equal(after_1, env.reset()[0]["joints_pos"])


def test_the_time_limit_truncates_and_nothing_terminates_before_it():
    env = GymnasiumAdapter("point-mass-reach", episode_steps=3)
    env.reset(seed=0)
    ends = [env.step(np.ones(2, np.float32))[2:4] for _ in range(3)]
    assert ends == [(False, False), (False, False), (False, True)]
    with pytest.raises(MbrlError, match="call reset"):
        env.step(np.ones(2, np.float32))


@pytest.mark.parametrize("name", FALLING)
def test_a_fall_terminates_with_the_episode_info(name):
    env = GymnasiumAdapter(name, episode_steps=200)
    env.reset(seed=0)
    for count, action in enumerate(_actions(env.task, 200), start=1):
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    assert (
        terminated and not truncated and count < 200
    )  # random actions topple the OP3 in ~30 steps
    assert info == env.environment.episode_info()


def test_the_flat_observation_is_the_groups_in_spec_order():
    task = make_task("ant-gttp", episode_steps=5)
    groups, _ = GymnasiumAdapter(task).reset(seed=4)
    flat_env = GymnasiumAdapter("ant-gttp", flatten=True, episode_steps=5)
    flat, _ = flat_env.reset(seed=4)
    np.testing.assert_array_equal(
        flat, np.concatenate([groups[g.name] for g in task.spec.observation_groups])
    )
    for g in task.spec.observation_groups:
        np.testing.assert_array_equal(flat[flat_env.observation_slices[g.name]], groups[g.name])


def test_every_task_is_registered_under_its_name():
    ids = register_gymnasium_envs()  # again: no duplicate, no warning
    assert ids == [f"mbrl/{n}-v0" for n in TASKS]
    assert all(gymnasium.spec(i).kwargs == {"task": n} for i, n in zip(ids, TASKS))
    env = gymnasium.make("mbrl_tools.envs.gym_adapter:mbrl/point-mass-reach-v0", episode_steps=7)
    assert env.unwrapped.task.spec.episode_steps == 7
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float32)


def test_bad_input_is_one_line():
    with pytest.raises(MbrlError, match="unknown task 'ant-walk-sideways'"):
        GymnasiumAdapter("ant-walk-sideways")
    with pytest.raises(MbrlError, match="episode_steps must be an integer of at least 1"):
        gymnasium.make(gym_id("point-mass-reach"), episode_steps=0)
    with pytest.raises(MbrlError, match="pass the task's name"):
        GymnasiumAdapter(make_task("point-mass-reach"), episode_steps=3)
    env = GymnasiumAdapter("point-mass-reach")
    with pytest.raises(MbrlError, match="before reset"):
        env.step(np.zeros(2))
    with pytest.raises(MbrlError, match=r"seed must be an integer in \[0, 2\*\*32\)"):
        env.reset(seed=-1)
    with pytest.raises(MbrlError, match="takes none"):
        env.reset(options={"goal": 1})
    env.reset(seed=0)
    with pytest.raises(MbrlError, match=r"must have shape \(2,\), got \(3,\)"):
        env.step(np.zeros(3))
    with pytest.raises(MbrlError, match="does not render"):
        GymnasiumAdapter("point-mass-reach", render_mode="rgb_array")


def test_gymnasium_is_imported_by_the_adapter_alone():
    """Without gymnasium the toolkit (tasks, the dm_env adapter, the CLI) imports and the
    adapter says in one line what to install."""
    code = (
        "import sys; sys.modules['gymnasium'] = None\n"
        "import cli.main, mbrl_tools.envs.dm_env_adapter\n"
        "from mbrl_tools.envs.registry import make_task; make_task('point-mass-reach')\n"
        "try:\n    import mbrl_tools.envs.gym_adapter\n"
        "except Exception as e:\n    print(type(e).__name__, e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert (
        out.stdout
        == "MbrlError the gymnasium adapter needs gymnasium: pip install 'mbrl-tools[gym]'\n"
    )
    importers = [
        p.relative_to(REPO).as_posix()
        for folder in ("mbrl_tools", "cli")
        for p in (REPO / folder).rglob("*.py")
        if "import gymnasium" in p.read_text() or "from gymnasium" in p.read_text()
    ]
    assert importers == ["mbrl_tools/envs/gym_adapter.py"]


def test_the_readme_example_runs():
    blocks = [
        b
        for b in re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
        if "gym_adapter" in b
    ]
    assert len(blocks) == 1 and len(blocks[0].splitlines()) == 5
    scope = {}
    exec(blocks[0], scope)
    assert set(scope["obs"]) >= {"joints_pos", "target_direction"} and scope["truncated"] is False
    assert scope["timestep"].first() and set(scope["timestep"].observation) >= {
        "joints_pos",
        "target_direction",
    }
