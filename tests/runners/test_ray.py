"""The Ray backend on a local Ray instance (2 CPUs, 127.0.0.1) that this module starts and stops.

Same data whatever the backend (collect and plan-eval), the agent on Ray actors, and the
faults: a Ray worker killed under collect (Ray re-runs its task), an actor killed mid-run
(restarted, its episode runs again), the learner killed (--resume continues the run).
Where Ray is not installed these tests skip, except under MBRL_REQUIRE_RAY=1 (.ci/run),
where they fail.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

os.environ.setdefault(
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0"
)  # before Ray is imported: bind 127.0.0.1 only
try:
    import ray
except ImportError:
    if os.environ.get("MBRL_REQUIRE_RAY") == "1":
        raise
    pytest.skip("Ray is not installed (pip install -e '.[ray]')", allow_module_level=True)

from mbrl_tools.agents.policy_specs import PlannerSpec
from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.data.logs import LogFile
from mbrl_tools.runners.reaper import descendants
from mbrl_tools.stages.collect import collect
from mbrl_tools.stages.finetune import FinetuneConfig, finetune, read_metrics
from mbrl_tools.stages.plan_eval import evaluate, sweep_rows

# the tiny agent of tests/stages/test_finetune.py: 50-step walker episodes, learning from 100 transitions
TINY = dict(
    task="walker-walk",
    variant="mpo",
    episode_steps=50,
    critic_hidden=(32, 32),
    policy_hidden=(32, 32),
    batch_size=16,
    sequence_length=5,
    min_replay=100,
    eval_every=100,
    eval_episodes=2,
    metrics_every=5,
    seed=3,
)
TINY_ARGS = [
    "--task",
    "walker-walk",
    "--variant",
    "mpo",
    "--episode-steps",
    "50",
    "--critic-hidden",
    "32,32",
    "--policy-hidden",
    "32,32",
    "--batch-size",
    "16",
    "--sequence-length",
    "5",
    "--min-replay",
    "100",
    "--eval-every",
    "100",
    "--eval-episodes",
    "2",
    "--metrics-every",
    "5",
    "--seed",
    "3",
    "--precision",
    "fp32",
]  # TINY's precision (the CLI's default is auto)
ARRAYS = ("actions", "rewards", "discounts", "log_probs", "physics_states", "task_states")


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance for this module (started once: Ray takes seconds to start); its address."""
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        logging_level="warning",
        object_store_memory=256 << 20,
    )
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def _ray_processes(title):
    """Ray worker processes of this test's instance (descendants of this process) titled `title`."""
    found = []
    for pid in descendants(os.getpid()):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                name = f.read().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if name.startswith(title):
            found.append(pid)
    return found


class _Killer(threading.Thread):
    """SIGKILLs the first Ray worker process seen titled `title` (busy with that task or method) once armed."""

    def __init__(self, title):
        super().__init__(daemon=True)
        self.title, self.killed, self.armed, self.stop = (
            title,
            [],
            threading.Event(),
            threading.Event(),
        )

    def run(self):
        self.armed.wait()
        while not self.stop.is_set() and not self.killed:
            pids = _ray_processes(self.title)
            if pids:
                os.kill(pids[0], signal.SIGKILL)
                self.killed.append(pids[0])
            time.sleep(0.005)

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.armed.set()
        self.join()


def _without_wall_times(path):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in read_metrics(path)]


def test_collect_is_the_same_on_the_pool_and_on_ray_even_when_a_worker_dies(cluster, tmp_path):
    """The pool with one worker (in-process; tests/stages/test_collect.py holds 1 and 2 workers equal)."""
    args = dict(
        task_name="walker-walk",
        policy_spec="gaussian:1.0",
        episodes=4,
        seed=5,
        task_config={"episode_steps": 150},
    )
    collect(out=tmp_path / "pool.h5", workers=1, **args)
    with _Killer("ray::_run_task") as killer:  # a worker in the middle of an episode
        killer.armed.set()
        result = collect(out=tmp_path / "ray.h5", ray=cluster, **args)
    assert killer.killed, "no Ray task was running to be killed"
    assert result["ran"] == 4
    pool, on_ray = LogFile(tmp_path / "pool.h5"), LogFile(tmp_path / "ray.h5")
    assert len(on_ray) == 4  # the killed worker's episode ran again, once
    for i in range(4):
        a, b = pool.episode(i), on_ray.episode(i)
        assert (a.index, a.seed, a.episode_return) == (b.index, b.seed, b.episode_return)
        for name in ARRAYS:
            np.testing.assert_array_equal(
                getattr(a, name), getattr(b, name), err_msg=f"episode {i} {name}"
            )
        for group in a.observations:
            np.testing.assert_array_equal(a.observations[group], b.observations[group])


def test_plan_eval_is_the_same_in_process_and_on_ray(cluster):
    rows = sweep_rows(
        PlannerSpec(),
        {
            "planner": ["none", "smc"],
            "model": ["ground-truth"],
            "proposal": ["gaussian:0.5"],
            "samples": [8],
            "horizon": [3],
        },
    )
    kwargs = dict(seed=2, task_config={"episode_steps": 20})
    local = evaluate("walker-walk", rows, 2, **kwargs)
    on_ray = evaluate("walker-walk", rows, 2, ray=cluster, actor_cpus=0.5, **kwargs)

    def outcome(results):
        return [
            [(e["episode"], e["seed"], e["return"], e["length"]) for e in row["per_episode"]]
            for row in results["rows"]
        ]

    assert outcome(on_ray) == outcome(local)
    assert [len(r) for r in outcome(local)] == [2, 2]


def test_one_ray_actor_runs_the_same_agent_as_in_process(cluster, tmp_path):
    finetune(FinetuneConfig(**TINY, steps=150), tmp_path / "local")
    finetune(FinetuneConfig(**TINY, steps=150, ray=cluster), tmp_path / "ray")
    assert _without_wall_times(tmp_path / "ray" / "metrics.jsonl") == _without_wall_times(
        tmp_path / "local" / "metrics.jsonl"
    )


def test_ray_actors_fetch_weights_only_when_their_version_changed(cluster):
    from mbrl_tools.agents.mpo.actor import Actor
    from mbrl_tools.runners.ray_backend import RayActors

    actor = Actor("walker-walk", (8,), seed=1, task_config={"episode_steps": 10})
    weights = [{k: v + 0.1 * i for k, v in actor.policy.state_dict().items()} for i in range(2)]
    group = RayActors(ray, actor, 1)
    try:
        got = []
        for index, version in [(0, 0), (1, 0), (2, 7)]:
            group.submit(0, index, version, weights[min(version, 1)])
            got.append(group.receive())
    finally:
        group.close()
    assert [t["pulled"] for t in group.timings] == [1, 0, 1] and group.puts == 2
    for (w, version, episode), (index, weights_used) in zip(
        got, [(0, weights[0]), (1, weights[0]), (2, weights[1])]
    ):
        expected = actor.run_episode(weights_used, index)  # in-process, the same weights
        assert (w, episode.index) == (0, index) and version == [0, 0, 7][index]
        np.testing.assert_array_equal(episode.actions, expected.actions)
        np.testing.assert_array_equal(episode.log_probs, expected.log_probs)


def test_a_killed_ray_actor_is_restarted_and_the_run_goes_on(cluster, tmp_path):
    faults = []

    def callback(kind, record):
        if kind == "episode":  # from the first episode on, kill an actor in the middle of one
            killer.armed.set()
        if kind == "fault":
            faults.append(record)

    out = tmp_path / "run"
    with _Killer("ray::_RemoteActor.run") as killer:
        result = finetune(
            FinetuneConfig(**TINY, steps=250, actors=2, ray=cluster), out, callback=callback
        )
    assert killer.killed, "no actor was running an episode to be killed"
    assert result.env_steps >= 250
    records = list(read_metrics(out / "metrics.jsonl"))
    [fault] = [r for r in records if r["kind"] == "fault"]
    assert fault == {**faults[0], "kind": "fault"} and fault["restarts"] == 1
    episodes = [r for r in records if r["kind"] == "episode"]
    indices = sorted(r["episode"] for r in episodes)
    assert indices == list(range(len(episodes)))  # nothing lost: the killed episode ran again
    assert fault["episode"] in indices and {r["actor"] for r in episodes} == {0, 1}
    assert all(r["weights_version"] <= r["learner_steps"] for r in episodes)
    assert sorted(e.index for e in LogFile(out / "episodes.h5").episodes()) == indices


def test_a_killed_learner_on_ray_resumes(cluster, tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "cli",
        "finetune",
        *TINY_ARGS,
        "--steps",
        "250",
        "--actors",
        "2",
        "--ray",
        cluster,
        "--out",
        str(out),
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    log = tmp_path / "stderr.txt"
    with open(log, "w") as stderr:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=stderr, env=env)
    try:
        metrics = out / "metrics.jsonl"
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
            if metrics.exists() and metrics.read_text().count('"kind": "episode"') >= 2:
                break
        assert proc.poll() is None, (
            f"the run ended before it could be killed: {log.read_text()[-2000:]}"
        )
        actors = _ray_processes("ray::_RemoteActor")
        assert len(actors) == 2
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    deadline = time.time() + 30  # Ray ends the actors of a dead driver
    while time.time() < deadline and any(pid in _ray_processes("ray::") for pid in actors):
        time.sleep(0.2)
    assert not any(pid in _ray_processes("ray::") for pid in actors)
    assert load_checkpoint(out / "agent.pt", "agent")["state"]["counters"]["env_steps"] < 250
    # the learner again, in this process: --resume continues the run on Ray
    config = FinetuneConfig(**TINY, steps=250, actors=2, ray=cluster)
    result = finetune(config, out, resume=True)
    run = json.loads((out / "run.json").read_text())
    assert len(run["resumes"]) == 1 and run["resumes"][0]["config"]["ray"] == cluster
    episodes = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "episode"]
    assert result.env_steps == episodes[-1]["env_steps"] >= 250
    assert sorted(e.index for e in LogFile(out / "episodes.h5").episodes()) == sorted(
        r["episode"] for r in episodes
    )
    assert all(r["weights_version"] <= r["learner_steps"] for r in episodes)
