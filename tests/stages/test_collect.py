"""`mbrl collect` / `mbrl data info` / `mbrl tasks` end to end, through the CLI."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mbrl_tools.data.logs import LogFile
from mbrl_tools.core.errors import MbrlError


def _arrays(path):
    return [
        (e.index, e.actions, e.rewards, e.log_probs, e.physics_states, e.observations["joints_pos"])
        for e in LogFile(path).episodes()
    ]


def _assert_same_contents(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x[0] == y[0]
        for u, v in zip(x[1:], y[1:]):
            np.testing.assert_array_equal(u, v)


def test_collect_is_independent_of_worker_count(tmp_path, mbrl):
    two = tmp_path / "two.h5"
    one = tmp_path / "one.h5"
    args = [
        "collect",
        "--task",
        "ant-walk-forward",
        "--policy",
        "gaussian:1.0",
        "--episodes",
        "4",
        "--episode-steps",
        "50",
        "--seed",
        "3",
    ]
    code, out, err = mbrl(*args, "--workers", "2", "--out", two)
    assert code == 0, err
    assert "4 episodes, 200 steps" in out
    assert mbrl(*args, "--workers", "1", "--out", one)[0] == 0
    _assert_same_contents(_arrays(one), _arrays(two))

    code, out, _ = mbrl("data", "info", two, "--json")
    info = json.loads(out)
    assert code == 0 and info["episodes"] == 4 and info["steps"] == 200
    assert info["episode_lengths"] == {"min": 50, "max": 50}
    assert info["has_log_probs"] and info["physics_state_size"] == 30
    assert "physics_states" in info["fields"] and "task_states" in info["fields"]
    episode = LogFile(two).episode(0)
    # The logged log-prob is the Gaussian density of the executed (clipped) action.
    expected = (-0.5 * episode.actions.astype(np.float64) ** 2 - 0.5 * np.log(2 * np.pi)).sum(-1)
    np.testing.assert_allclose(episode.log_probs, expected, rtol=1e-5)
    assert np.all(np.abs(episode.actions) <= 1.0)


def test_different_seeds_differ(tmp_path, mbrl):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    base = [
        "collect",
        "--task",
        "walker-walk",
        "--policy",
        "uniform",
        "--episodes",
        "1",
        "--episode-steps",
        "5",
    ]
    assert mbrl(*base, "--seed", "1", "--out", a)[0] == 0
    assert mbrl(*base, "--seed", "2", "--out", b)[0] == 0
    assert not np.array_equal(LogFile(a).episode(0).actions, LogFile(b).episode(0).actions)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--task", "ant-fly"], "unknown task 'ant-fly'"),
        (["--policy", "gaussian:abc"], "gaussian policy spec needs a number"),
        (["--policy", "gaussian:-1"], "positive std"),
        (["--policy", "teleport:3"], "unknown policy spec 'teleport:3'"),
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--episode-steps", "0"], "--episode-steps must be at least 1"),
    ],
)
def test_bad_input_is_one_line_error(tmp_path, mbrl, args, message):
    base = {
        "--task": "ant-walk-forward",
        "--policy": "uniform",
        "--episodes": "1",
        "--out": str(tmp_path / "x.h5"),
        "--episode-steps": "3",
    }
    for key, value in zip(args[::2], args[1::2]):
        base[key] = value
    flat = [item for pair in base.items() for item in pair]
    code, out, err = mbrl("collect", *flat)
    assert code == 2
    assert err.startswith("error: ") and message in err and err.count("\n") == 1
    assert "Traceback" not in err + out


def test_existing_out_and_resume_onto_another_task_are_refused(tmp_path, mbrl):
    path = tmp_path / "x.h5"
    base = ["--policy", "uniform", "--episodes", "1", "--episode-steps", "3", "--out", path]
    assert mbrl("collect", "--task", "ant-walk-forward", *base)[0] == 0
    code, _, err = mbrl("collect", "--task", "ant-walk-forward", *base)
    assert code == 2 and "exists; pass --resume" in err
    code, _, err = mbrl("collect", "--task", "ant-walk-backward", *base, "--resume")
    assert code == 2 and "cannot resume" in err and "ant-walk-forward" in err
    code, _, err = mbrl("data", "info", tmp_path / "nope.h5")
    assert code == 2 and "no such file" in err


def test_tasks_json_lists_specs(mbrl):
    code, out, _ = mbrl("tasks", "--json")
    assert code == 0
    tasks = {t["name"]: t for t in json.loads(out)["tasks"]}
    assert tasks["ant-walk-forward"]["proprioceptive_size"] == 37
    assert tasks["ant-walk-forward"]["task_groups"] == {"target_direction": [3]}
    assert tasks["humanoid-run"]["action_shape"] == [21]
    assert tasks["walker-stand"]["embodiment"] == "walker"


def test_kill_9_keeps_finished_episodes_and_resume_completes(tmp_path):
    path = tmp_path / "killed.h5"
    cmd = [
        sys.executable,
        "-m",
        "cli",
        "collect",
        "--task",
        "ant-walk-forward",
        "--policy",
        "gaussian:0.5",
        "--episodes",
        "16",
        "--episode-steps",
        "250",
        "--seed",
        "5",
        "--out",
        str(path),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    finished = 0
    deadline = time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
            try:
                finished = len(LogFile(path))
            except MbrlError:
                continue  # not created yet, or being written this instant
            if finished >= 2:
                break
        assert proc.poll() is None, "collection finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    survivors = LogFile(path)
    assert 2 <= len(survivors) < 16
    assert all(e.length == 250 for e in survivors.episodes())
    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert len(LogFile(path)) == 16
    fresh = tmp_path / "fresh.h5"
    subprocess.run(cmd[:-1] + [str(fresh)], check=True, capture_output=True)
    _assert_same_contents(_arrays(path), _arrays(fresh))
