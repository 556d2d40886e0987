"""The runner interface without Ray: option checks, the missing-Ray message, the reaper."""

import os
import signal
import subprocess
import sys
import time

import pytest

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.runners import ray_backend
from mbrl_tools.runners.backend import Backend
from mbrl_tools.runners.episode import EpisodeJob, run_episode


@pytest.mark.parametrize(
    "address",
    [
        "local",
        "auto",
        "127.0.0.1:6379",
        "head-node.example:6379",
        "ray://10.0.0.5:10001",
        "[::1]:6379",
    ],
)
def test_ray_addresses_that_are_accepted(address):
    assert Backend(ray=address).ray == address


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (
            {"ray": "nowhere"},
            "--ray expects local, auto, HOST:PORT or ray://HOST:PORT, got 'nowhere'",
        ),
        ({"ray": "ray://"}, "--ray expects"),
        ({"ray": "host:port"}, "--ray expects"),
        ({"actor_cpus": 2.0}, "--actor-cpus needs --ray"),
        ({"ray": "local", "actor_cpus": 0.0}, "--actor-cpus must be a positive number"),
        ({"ray": "local", "actor_cpus": float("nan")}, "--actor-cpus must be a positive number"),
        ({"workers": 0}, "--workers must be at least 1"),
    ],
)
def test_bad_backend_options_are_one_line(kwargs, message):
    with pytest.raises(
        MbrlError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")
    ):
        Backend(**kwargs)


def test_missing_ray_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(
        MbrlError, match=r"^--ray needs Ray, which is not installed: pip install -e '\.\[ray\]'$"
    ):
        list(
            Backend(ray="local").map(run_episode, [EpisodeJob("walker-walk", {"episode_steps": 5})])
        )


def test_cli_refuses_bad_ray_options_before_any_work(tmp_path, mbrl):
    out = tmp_path / "x.h5"
    code, _, err = mbrl(
        "collect", "--task", "walker-walk", "--episodes", "1", "--ray", "nowhere", "--out", out
    )
    assert (
        code == 2
        and err.strip()
        == "error: --ray expects local, auto, HOST:PORT or ray://HOST:PORT, got 'nowhere'"
    )
    code, _, err = mbrl(
        "finetune", "--task", "walker-walk", "--actor-cpus", "2", "--out", tmp_path / "run"
    )
    assert code == 2 and "--actor-cpus needs --ray" in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not (tmp_path / "run").exists()


def test_the_pool_backend_maps_like_map_jobs():
    jobs = [EpisodeJob("walker-walk", {"episode_steps": 5}, "gaussian:1.0", 7, i) for i in range(2)]
    got = {job.index: episode for job, episode in Backend(workers=1).map(run_episode, jobs)}
    assert sorted(got) == [0, 1] and got[1].length == 5 and got[0].seed != got[1].seed


DRIVER = """
import subprocess, sys, time
subprocess.Popen([sys.executable, "-m", "mbrl_tools.runners.reaper", str(__import__("os").getpid())])
child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
print(child.pid, flush=True)
time.sleep(120)
"""


def test_the_reaper_ends_a_killed_drivers_descendants():
    """What a local Ray instance's agents need after a kill -9 of the run (runners/reaper.py)."""
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, text=True)
    try:
        grandchild = int(driver.stdout.readline())
        time.sleep(1.5)  # the reaper has seen it
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
        deadline = time.time() + 10
        while time.time() < deadline and _alive(grandchild):
            time.sleep(0.1)
        assert not _alive(grandchild)
    finally:
        if driver.poll() is None:
            driver.kill()


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_weights_become_plain_arrays_for_the_object_store():
    import numpy as np
    import torch

    plain = ray_backend.plain_weights(
        {
            "policy": {"w": torch.ones(2, dtype=torch.bfloat16), "n": torch.tensor([3])},
            "model_architecture": {"hidden": [4]},
            "proposal_weight": 0.5,
        }
    )
    assert plain["policy"]["w"].dtype == np.float32 and plain["policy"]["n"].dtype == np.int64
    assert plain["model_architecture"] == {"hidden": [4]} and plain["proposal_weight"] == 0.5
