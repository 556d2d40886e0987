"""`mbrl finetune` end to end: reproducibility, kill -9 + --resume, refusals, policy.pt."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from mbrl_tools.agents.mpo.actor import Actor
from mbrl_tools.core.artifacts import load_checkpoint, make_metadata, save_checkpoint
from mbrl_tools.data.logs import LogFile
from mbrl_tools.envs.registry import make_task
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.policies.gaussian import GaussianPolicy
from mbrl_tools.stages.finetune import FinetuneConfig, _eval_seed, finetune, read_metrics

# Tiny networks and short episodes: 50-step walker episodes, learning from 100 transitions,
# 8 env steps per learner step.
TINY = [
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
]  # pinned: the resume and determinism tests compare runs bit for bit


def _without_wall_times(path):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in read_metrics(path)]


def _log_arrays(path):
    return [(e.index, e.actions, e.log_probs, e.physics_states) for e in LogFile(path).episodes()]


def _assert_same_logs(a, b):
    a, b = _log_arrays(a), _log_arrays(b)
    assert [x[0] for x in a] == [x[0] for x in b]
    for x, y in zip(a, b):
        for u, v in zip(x[1:], y[1:]):
            np.testing.assert_array_equal(u, v)


def test_run_is_reproducible_and_its_files_fit_the_other_stages(tmp_path, mbrl):
    a, b = tmp_path / "a", tmp_path / "b"
    code, out, err = mbrl("finetune", *TINY, "--steps", "200", "--out", a)
    assert code == 0, err
    assert "200 env steps, 25 learner steps, 4 episodes" in out
    assert "return" in err and "eval at env 200" in err  # progress lines (not a terminal)
    assert mbrl("finetune", *TINY, "--steps", "200", "--out", b)[0] == 0
    records = _without_wall_times(a / "metrics.jsonl")
    assert records == _without_wall_times(b / "metrics.jsonl")
    _assert_same_logs(a / "episodes.h5", b / "episodes.h5")

    kinds = [r["kind"] for r in records]
    assert kinds.count("episode") == 4 and kinds.count("eval") == 3  # env 0, 100, 200
    assert kinds[-1] == "finished" and kinds.count("finished") == 1  # the loop's last line
    assert records[-1]["env_steps"] == 200 and records[-1]["episodes"] == 4
    assert kinds.count("learner") == 25 // 5
    episode = next(r for r in records if r["kind"] == "episode")
    assert {"env_steps", "learner_steps", "return", "length", "episode", "weights_version"} <= set(
        episode
    )
    learner = next(r for r in records if r["kind"] == "learner")
    assert {
        "critic_loss",
        "policy_loss",
        "temperature",
        "kl_mean",
        "q_mean",
        "learner_steps",
        "env_steps",
    } <= set(learner)
    evals = [r for r in records if r["kind"] == "eval"]
    assert [r["env_steps"] for r in evals] == [0, 100, 200] and len(evals[0]["returns"]) == 2
    # learner steps follow the rate limit: 0 before 100 transitions, then env_steps // 8
    for r in records:
        if r["kind"] == "eval":
            assert r["learner_steps"] == (0 if r["env_steps"] < 100 else r["env_steps"] // 8)

    run = json.loads((a / "run.json").read_text())
    assert (run["kind"], run["task"], run["variant"], run["seed"]) == (
        "run",
        "walker-walk",
        "mpo",
        3,
    )
    assert run["config"]["batch_size"] == 16 and run["config"]["steps_per_update"] == 8
    assert run["mpo_config"]["bc_weight"] == 0.0 and run["mpo_config"]["alpha"] == 1.0
    agent = load_checkpoint(a / "agent.pt", "agent")
    assert (
        agent["state"]["counters"]["env_steps"] == 200 and agent["state"]["learner"]["steps"] == 25
    )
    # the checkpoint holds every line but the "finished" one after it (a resume for more steps drops it)
    assert agent["state"]["metrics_lines"] == len(records) - 1

    # episodes.h5 is an ordinary log; policy.pt drives `collect --policy checkpoint:`
    log = LogFile(a / "episodes.h5")
    assert len(log) == 4 and log.task == "walker-walk"
    code, out, err = mbrl(
        "collect",
        "--task",
        "walker-walk",
        "--policy",
        f"checkpoint:{a / 'policy.pt'}",
        "--episodes",
        "1",
        "--episode-steps",
        "20",
        "--out",
        tmp_path / "c.h5",
    )
    assert code == 0, err
    assert LogFile(tmp_path / "c.h5").episode(0).length == 20
    code, out, err = mbrl(
        "plan-eval",
        "--task",
        "walker-walk",
        "--planner",
        "none",
        "--proposal",
        a / "policy.pt",
        "--episodes",
        "1",
        "--episode-steps",
        "10",
        "--out",
        tmp_path / "pe",
    )
    assert code == 0 and "pre-trained proposal alone" in out, err


def test_kill_9_then_resume_equals_an_uninterrupted_run(tmp_path, mbrl):
    steps = ["--steps", "350"]
    full = tmp_path / "full"
    assert mbrl("finetune", *TINY, *steps, "--out", full)[0] == 0
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "cli", "finetune", *TINY, *steps, "--out", str(killed)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            time.sleep(0.02)
            path = killed / "metrics.jsonl"
            if path.exists() and path.read_text().count('"kind": "episode"') >= 3:
                break
        assert proc.poll() is None, "the run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert load_checkpoint(killed / "agent.pt", "agent")["state"]["counters"]["env_steps"] < 350
    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, env=env)
    assert resumed.returncode == 0, resumed.stderr
    assert _without_wall_times(killed / "metrics.jsonl") == _without_wall_times(
        full / "metrics.jsonl"
    )
    _assert_same_logs(killed / "episodes.h5", full / "episodes.h5")
    assert len(json.loads((killed / "run.json").read_text())["resumes"]) == 1
    # resuming a finished run to more steps continues it
    code, out, err = mbrl("finetune", *TINY, "--steps", "400", "--out", full, "--resume")
    assert code == 0 and "400 env steps" in out, err


def _proposal_checkpoint(path, task_name, groups="all", hidden=(8,)):
    spec = make_task(task_name).spec
    if groups == "all":
        policy = GaussianPolicy.policy(spec, hidden)
    else:  # over some groups only, as a task-agnostic proposal is
        policy = GaussianPolicy(spec, [spec.observation_groups[0].name], hidden)
    save_checkpoint(
        path,
        make_metadata(
            "proposal",
            task_name,
            spec.to_json(),
            embodiment=spec.embodiment,
            policy=policy.config(),
        ),
        {"policy": policy.state_dict()},
    )
    return policy


@pytest.mark.parametrize(
    "args, message",
    [
        (["--task", "ant-fly"], "unknown task 'ant-fly'"),
        (["--steps", "0"], "--steps must be at least 1"),
        (["--epsilon", "nan"], "--epsilon must be a finite number"),
        (["--bc-weight", "inf", "--variant", "mpo-bc"], "--bc-weight must be a finite number"),
        (["--variant", "mpc-mpo-bc", "--p-plan", "1.5"], "--p-plan must be in [0, 1]"),
        (["--variant", "sac"], "unknown variant 'sac'"),
        (["--bc-weight", "0.1"], "variant mpo has no BC term"),
        (["--precision", "fp16"], "--precision must be fp32 or bf16"),
        (["--critic-hidden", "0"], "--critic-hidden needs at least one positive layer size"),
        (["--sequence-length", "60"], "--sequence-length 60 is longer than an episode"),
        (["--replay-size", "20"], "--min-replay 100 exceeds --replay-size 20"),
        (["--actors", "0"], "--actors must be at least 1"),
        (["--checkpoint-every", "-1"], "--checkpoint-every must be >= 0 seconds"),
        (["--checkpoint-every", "nan"], "--checkpoint-every must be a finite number"),
        (["--mpo", "foo=1"], "--mpo foo=...: not an MPO config field"),
        (["--mpo", "epsilon=0.5"], "set it with its own option (--epsilon"),
        (["--mpo", "dual_lr=-1"], "dual_lr must be positive"),
        (["--policy", "missing.pt"], "no such checkpoint"),
        (["--policy", "ANT"], "does not fit task 'walker-walk'"),
        (["--policy", "PROPRIO"], "a task-agnostic proposal does not fit"),
        (
            ["--policy", "WALKER", "--policy-hidden", "16"],
            "differs from the --policy checkpoint's [8]",
        ),
    ],
)
def test_bad_input_is_one_line_error_and_writes_nothing(tmp_path, mbrl, args, message):
    _proposal_checkpoint(tmp_path / "ant.pt", "ant-walk-forward")
    _proposal_checkpoint(tmp_path / "proprio.pt", "walker-walk", groups="some")
    _proposal_checkpoint(tmp_path / "walker.pt", "walker-walk")
    files = {
        "ANT": tmp_path / "ant.pt",
        "PROPRIO": tmp_path / "proprio.pt",
        "WALKER": tmp_path / "walker.pt",
        "missing.pt": tmp_path / "missing.pt",
    }
    base = dict(zip(TINY[::2], TINY[1::2]), **{"--steps": "100"})
    if "--policy" in args:
        del base["--policy-hidden"]
    for key, value in zip(args[::2], args[1::2]):
        base[key] = str(files.get(value, value))
    out = tmp_path / "run"
    code, stdout, err = mbrl("finetune", *[x for kv in base.items() for x in kv], "--out", out)
    assert code == 2, err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert "Traceback" not in err + stdout
    assert not out.exists()


def test_existing_out_and_mismatched_resume_are_refused(tmp_path, mbrl):
    out = tmp_path / "run"
    assert mbrl("finetune", *TINY, "--steps", "50", "--out", out)[0] == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    for extra, message in [
        ([], "exists; pass --resume"),
        (
            ["--resume", "--task", "walker-run"],
            "it is a run of task 'walker-walk', not 'walker-run'",
        ),
        (["--resume", "--variant", "mpo-bc"], "it is a run of variant 'mpo'"),
        (["--resume", "--batch-size", "8"], "cannot resume with batch_size=8; the run used 16"),
        (["--resume", "--seed", "4"], "cannot resume with seed=4"),
    ]:
        args = dict(zip(TINY[::2], TINY[1::2]))
        flags = [x for x in extra if x == "--resume"]
        rest = [x for x in extra if x != "--resume"]
        args.update(dict(zip(rest[::2], rest[1::2])))
        code, _, err = mbrl(
            "finetune",
            *[x for kv in args.items() for x in kv],
            "--steps",
            "100",
            "--out",
            out,
            *flags,
        )
        assert code == 2 and message in err and err.count("\n") == 1, (extra, err)
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    code, _, err = mbrl("finetune", *TINY, "--steps", "100", "--out", tmp_path / "none", "--resume")
    assert code == 2 and "nothing to resume" in err


def test_start_from_a_policy_checkpoint(tmp_path, mbrl):
    start = _proposal_checkpoint(tmp_path / "walker.pt", "walker-walk", hidden=(8,))
    args = dict(zip(TINY[::2], TINY[1::2]))
    del args["--policy-hidden"]
    out = tmp_path / "run"
    code, _, err = mbrl(
        "finetune",
        *[x for kv in args.items() for x in kv],
        "--steps",
        "50",
        "--policy",
        tmp_path / "walker.pt",
        "--mpo",
        "dual_lr=0.01",
        "--out",
        out,
    )
    assert code == 0, err
    run = json.loads((out / "run.json").read_text())
    assert run["mpo_config"]["dual_lr"] == 0.01 and run["config"]["mpo"] == {"dual_lr": 0.01}
    assert run["config"]["policy_hidden"] == [8]
    assert run["parents"][0]["kind"] == "proposal" and len(run["parents"][0]["sha256"]) == 64
    first_eval = next(r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "eval")
    actor = Actor("walker-walk", (8,), seed=3, task_config={"episode_steps": 50})
    assert first_eval["returns"] == actor.evaluate(start.state_dict(), 2, _eval_seed(3, 0))


def test_a_resume_names_the_start_policy_by_any_path_to_the_same_file(tmp_path, mbrl, monkeypatch):
    import shutil

    (tmp_path / "ckpt").mkdir()
    start = tmp_path / "ckpt" / "walker.pt"
    _proposal_checkpoint(start, "walker-walk", hidden=(8,))
    args = dict(zip(TINY[::2], TINY[1::2]))
    del args["--policy-hidden"]
    out = tmp_path / "run"

    def finetune(steps, policy, *extra):
        return mbrl(
            "finetune",
            *[x for kv in args.items() for x in kv],
            "--steps",
            steps,
            "--policy",
            policy,
            "--out",
            out,
            *extra,
        )

    assert finetune("50", start)[0] == 0  # recorded absolute
    monkeypatch.chdir(tmp_path)
    code, _, err = finetune("50", "ckpt/walker.pt", "--resume")  # relative: the same file
    assert code == 0, err
    moved = tmp_path / "moved" / "walker.pt"  # the checkout moved: a copy at another path
    moved.parent.mkdir()
    shutil.move(start, moved)
    code, _, err = finetune("50", moved, "--resume")
    assert code == 0, err
    assert len(json.loads((out / "run.json").read_text())["resumes"]) == 2  # both resumed
    # (at --steps 50 a resume checks and returns: the checks are what is tested here)
    _proposal_checkpoint(tmp_path / "other.pt", "walker-walk", hidden=(8,))
    assert (tmp_path / "other.pt").read_bytes() != moved.read_bytes()  # another file
    code, _, err = finetune("50", tmp_path / "other.pt", "--resume")
    assert code == 2 and err.count("\n") == 1, err
    assert f"cannot resume with policy='{tmp_path / 'other.pt'}'" in err
    assert "not the same file" in err


class _NaNAfter:
    """The real learner, fed a NaN reward from its `after`-th step on."""

    def __init__(self, learner, after):
        self._learner, self._after = learner, after

    def __getattr__(self, name):
        return getattr(self._learner, name)

    def step(self, batch):
        if self._learner.steps >= self._after:
            batch.rewards[0, 0] = np.nan
        return self._learner.step(batch)


def test_nan_loss_stops_the_run_and_keeps_the_last_checkpoint(tmp_path):
    from mbrl_tools.agents.mpo.learner import MPOLearner

    config = FinetuneConfig(
        task="walker-walk",
        steps=400,
        seed=1,
        episode_steps=50,
        batch_size=8,
        sequence_length=4,
        min_replay=100,
        critic_hidden=(16,),
        policy_hidden=(16,),
        eval_every=1000,
        eval_episodes=1,
        checkpoint_every=0,
    )  # a checkpoint per episode
    factory = lambda spec, cfg, device, precision: _NaNAfter(
        MPOLearner(spec, cfg, device, precision), 15
    )  # noqa: E731
    with pytest.raises(
        MbrlError, match=r"non-finite critic loss .*the run stopped, .*agent.pt keeps the last good"
    ):
        finetune(config, tmp_path / "run", learner_factory=factory)
    state = load_checkpoint(tmp_path / "run" / "agent.pt", "agent")["state"]
    assert (
        state["learner"]["steps"] == 12 and state["counters"]["env_steps"] == 100
    )  # the boundary before


def test_actor_processes_feed_the_learner(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "cli",
        "finetune",
        *TINY,
        "--steps",
        "200",
        "--actors",
        "2",
        "--out",
        str(out),
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    episodes = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "episode"]
    assert sum(r["length"] for r in episodes) >= 200 and {r["actor"] for r in episodes} <= {0, 1}
    assert all(r["weights_version"] <= r["learner_steps"] for r in episodes)
    assert len(LogFile(out / "episodes.h5")) == len(episodes)


@pytest.mark.slow  # three processes importing torch and MuJoCo, then a kill: 16-25 s on 2 busy cores
def test_actor_processes_die_with_a_killed_parent(tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "cli",
        "finetune",
        *TINY,
        "--steps",
        "100000",
        "--actors",
        "2",
        "--out",
        str(tmp_path / "killed"),
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        metrics = tmp_path / "killed" / "metrics.jsonl"
        deadline = time.time() + 90
        while time.time() < deadline and not (
            metrics.exists() and metrics.read_text().count('"actor"') >= 2
        ):
            time.sleep(0.2)  # wait until the actors run episodes (past their start-up imports)
        children = _children(proc.pid)
        assert len(children) >= 2, "actor processes did not start"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 20
        while time.time() < deadline and any(_alive(c) for c in children):
            time.sleep(0.1)
        assert not any(_alive(c) for c in children)
    finally:
        if proc.poll() is None:
            proc.kill()


def _children(pid):
    out = subprocess.run(
        ["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True
    ).stdout
    return [int(x) for x in out.split()]


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_resume_drops_what_was_written_after_the_checkpoint(tmp_path):
    """As if killed just before a checkpoint: episodes.h5 and metrics.jsonl ran ahead of agent.pt."""
    import shutil

    config = FinetuneConfig(
        task="walker-walk",
        steps=300,
        seed=2,
        episode_steps=50,
        batch_size=8,
        sequence_length=4,
        min_replay=100,
        critic_hidden=(16,),
        policy_hidden=(16,),
        eval_every=100,
        eval_episodes=1,
        metrics_every=3,
        replay_size=120,
    )
    straight = tmp_path / "straight"
    finetune(config, straight)
    run = tmp_path / "run"
    finetune(FinetuneConfig(**{**config.__dict__, "steps": 200}), run)
    shutil.copy(run / "agent.pt", tmp_path / "agent-200.pt")
    finetune(FinetuneConfig(**{**config.__dict__, "steps": 250}), run, resume=True)
    assert len(LogFile(run / "episodes.h5")) == 5
    shutil.copy(tmp_path / "agent-200.pt", run / "agent.pt")  # the checkpoint at 250 never happened
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"kind": "episode", "env_ste')  # half a line
    finetune(config, run, resume=True)  # replay_size 120: refilled with the last two episodes only
    assert _without_wall_times(run / "metrics.jsonl") == _without_wall_times(
        straight / "metrics.jsonl"
    )
    _assert_same_logs(run / "episodes.h5", straight / "episodes.h5")
    a = load_checkpoint(run / "agent.pt", "agent")["state"]
    b = load_checkpoint(straight / "agent.pt", "agent")["state"]
    assert a["replay"] == b["replay"] and a["counters"]["env_steps"] == 300
    for key, value in b["learner"]["policy"].items():
        assert torch.equal(a["learner"]["policy"][key], value)


@pytest.mark.parametrize("flags", [{"avx2"}, {"amx_bf16"}])
def test_a_bf16_run_on_a_cpu_that_emulates_bf16_warns_once_before_its_first_episode(
    tmp_path, monkeypatch, flags
):
    from mbrl_tools.core import precision

    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset(flags))
    config = FinetuneConfig(
        task="walker-walk",
        steps=50,
        seed=4,
        episode_steps=50,
        batch_size=8,
        sequence_length=4,
        min_replay=50,
        critic_hidden=(16,),
        policy_hidden=(16,),
        eval_every=50,
        eval_episodes=1,
        precision="bf16",
    )
    events = []
    finetune(config, tmp_path / "run", callback=lambda kind, record: events.append((kind, record)))
    warnings = [record["message"] for kind, record in events if kind == "warning"]
    assert len(warnings) == ("amx_bf16" not in flags)
    if warnings:
        assert events[0][0] == "warning" and "emulated" in warnings[0]


@pytest.mark.parametrize(
    "precision, flags, recorded, warned",
    [
        ("auto", {"avx2"}, "fp32", False),
        ("auto", {"amx_bf16"}, "bf16", False),
        ("bf16", {"avx2"}, "bf16", True),
    ],
)
def test_cli_precision_auto_is_decided_by_the_cpu_and_recorded(
    tmp_path, mbrl, monkeypatch, precision, flags, recorded, warned
):
    from mbrl_tools.core import precision as module

    monkeypatch.setattr(module, "cpu_flags", lambda: frozenset(flags))
    # auto is measured (bf16 2x faster here, as on an AMX CPU); the flag check still guards against emulated bf16
    monkeypatch.setattr(
        module, "measure_rates", lambda dtypes=("fp32", "bf16"), **_: {"fp32": 70.0, "bf16": 140.0}
    )
    code, _, err = mbrl(
        "finetune", *TINY, "--steps", "50", "--precision", precision, "--out", tmp_path / "run"
    )
    assert code == 0
    assert (
        json.loads((tmp_path / "run" / "run.json").read_text())["config"]["precision"] == recorded
    )
    assert ("emulated" in err) == warned


def test_resume_of_a_run_killed_before_its_first_checkpoint_starts_it_again(tmp_path):
    config = FinetuneConfig(
        task="walker-walk",
        steps=100,
        seed=4,
        episode_steps=50,
        batch_size=8,
        sequence_length=4,
        min_replay=50,
        critic_hidden=(16,),
        policy_hidden=(16,),
        eval_every=50,
        eval_episodes=1,
    )
    finetune(config, tmp_path / "straight")
    run = tmp_path / "run"

    def killed_at_first_eval(
        kind, record
    ):  # after run.json, episodes.h5 and the env-0 eval, before agent.pt
        if kind == "eval":
            raise _Killed

    with pytest.raises(_Killed):
        finetune(config, run, callback=killed_at_first_eval)
    assert (
        not (run / "agent.pt").exists() and not (run / "episodes.h5").exists()
    )  # made with its first episode
    finetune(config, run, resume=True)
    assert _without_wall_times(run / "metrics.jsonl") == _without_wall_times(
        tmp_path / "straight" / "metrics.jsonl"
    )
    _assert_same_logs(run / "episodes.h5", tmp_path / "straight" / "episodes.h5")


def _snapshot(run):
    return {
        p.name: (p.stat().st_size, p.stat().st_mtime_ns)
        for p in run.iterdir()
        if not p.is_symlink()
    }


def test_resume_without_a_readable_agent_pt_never_deletes_episodes_and_force_starts_over(
    tmp_path, mbrl
):
    """Issue 30 case 3: a --resume whose agent.pt was deleted, is a symlink loop or is not a
    checkpoint is refused in one line naming what is there, where it used to start over and
    delete the logged episodes; --force (not with --resume) is the way to start over."""
    run = tmp_path / "run"
    args = [*TINY, "--steps", "100", "--out", run]
    assert mbrl("finetune", *args)[0] == 0
    (run / "agent.pt").unlink()
    before = _snapshot(run)
    code, _, err = mbrl("finetune", *args, "--resume")
    assert code == 2 and err.count("\n") == 1, err
    assert "agent.pt is missing but episodes.h5 holds 2 episodes" in err and "metrics.jsonl" in err
    assert "--force instead of --resume" in err
    os.symlink("agent.pt", run / "agent.pt")  # a symlink loop
    code, _, err = mbrl("finetune", *args, "--resume")
    assert code == 2 and "agent.pt: a broken symlink" in err and err.count("\n") == 1, err
    (run / "agent.pt").unlink()
    (run / "agent.pt").write_bytes(b"not a checkpoint")
    code, _, err = mbrl("finetune", *args, "--resume")
    assert (
        code == 2 and "agent.pt: not a readable mbrl-tools checkpoint" in err and "--force" in err
    ), err
    assert _snapshot(run) == {
        **before,
        "agent.pt": _snapshot(run)["agent.pt"],
    }  # nothing else touched
    code, _, err = mbrl("finetune", *args, "--resume", "--force")
    assert code == 2 and "--resume and --force exclude each other" in err
    code, _, err = mbrl("finetune", *args)
    assert code == 2 and "exists; pass --resume to continue it, --force to delete it" in err
    (run / "notes.txt").write_text("mine")
    code, _, err = mbrl("finetune", *args, "--force")
    assert (
        code == 2 and "holds notes.txt, which no run writes" in err and (run / "notes.txt").exists()
    )
    (run / "notes.txt").unlink()
    code, stdout, err = mbrl("finetune", *[*TINY, "--steps", "50", "--out", run], "--force")
    assert code == 0 and "50 env steps" in stdout, err
    assert len(LogFile(run / "episodes.h5")) == 1
    assert load_checkpoint(run / "agent.pt", "agent")["state"]["counters"]["env_steps"] == 50


def _finetune_process(out, steps, *extra):
    cmd = [
        sys.executable,
        "-m",
        "cli",
        "finetune",
        *TINY,
        "--steps",
        str(steps),
        "--out",
        str(out),
        *extra,
    ]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
    )


def _episodes_in_checkpoint_and_log(run):
    state = load_checkpoint(run / "agent.pt", "agent")["state"]
    return len(state["episode_order"]), len(LogFile(run / "episodes.h5"))


def test_a_second_writer_of_a_live_run_is_refused(tmp_path, mbrl):
    """Issue 30 case 1: `finetune --out R` running, and a fresh `finetune --out R` or a
    `--resume` started beside it (here: this test's own process) are refused in one line;
    the live run finishes whole, and the lock goes with it."""
    run = tmp_path / "run"
    live = _finetune_process(run, 1500)
    try:
        deadline = time.time() + 120
        while (
            time.time() < deadline
            and live.poll() is None
            and not (
                (run / "metrics.jsonl").exists()
                and '"kind": "episode"' in (run / "metrics.jsonl").read_text()
            )
        ):
            time.sleep(0.05)
        assert live.poll() is None, "the live run ended before the second writer started"
        for extra in ([], ["--resume"]):
            code, _, err = mbrl("finetune", *TINY, "--steps", "1500", "--out", run, *extra)
            assert (
                code == 2
                and err
                == f"error: {run}: another mbrl process is writing it; wait for it to "
                "finish or choose another --out\n"
            ), (extra, err)
        _, err = live.communicate(timeout=300)
    finally:
        if live.poll() is None:
            live.kill()
    assert live.returncode == 0, err
    assert _episodes_in_checkpoint_and_log(run) == (30, 30)
    assert not (tmp_path / ".run.lock").exists()
    code, stdout, err = mbrl(
        "finetune", *TINY, "--steps", "1550", "--out", run, "--resume"
    )  # released
    assert code == 0 and "1550 env steps" in stdout, err


def test_two_fresh_runs_started_together_one_runs_and_one_is_refused(tmp_path):
    """Issue 30 case 2: two `finetune --out R` started at once: one run, one one-line refusal,
    and the run left behind is whole (resumable), not a log without schema and no agent.pt."""
    run = tmp_path / "run"
    procs = [_finetune_process(run, 600) for _ in range(2)]
    try:
        results = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], results
    err = next(e for p, (_, e) in zip(procs, results) if p.returncode == 2)
    assert err.count("\n") == 1 and (
        "another mbrl process is writing it" in err or "exists; pass --resume" in err
    )
    assert _episodes_in_checkpoint_and_log(run) == (12, 12)


class _Killed(Exception):
    """Stands for a kill -9: raised from the progress callback, so nothing after it runs."""


class _Clock:
    """A fake time.perf_counter for the finetune stage: 25 s pass per finished episode."""

    def __init__(self):
        self.now = 1000.0

    def perf_counter(self):
        return self.now


@pytest.mark.parametrize(
    "checkpoint_every, eval_every, checkpointed_at",
    [
        (
            60.0,
            1000,
            300,
        ),  # 25 s per episode: checkpoints after episodes 3 and 6 (env 150, 300), not 7
        (3600.0, 200, 200),  # none due by time: only the evaluation at env 200 wrote one
        (0.0, 1000, 350),  # every episode (the behaviour before the cadence)
    ],
)
def test_a_kill_between_checkpoints_loses_nothing_and_reruns_the_same_episodes(
    tmp_path, monkeypatch, checkpoint_every, eval_every, checkpointed_at
):
    import types
    from dataclasses import replace

    from mbrl_tools.stages.finetune import loop as stage  # the loop reads the clock

    clock = _Clock()
    monkeypatch.setattr(stage, "time", types.SimpleNamespace(perf_counter=clock.perf_counter))
    config = FinetuneConfig(
        task="walker-walk",
        steps=500,
        seed=6,
        episode_steps=50,
        batch_size=8,
        sequence_length=4,
        min_replay=100,
        critic_hidden=(16,),
        policy_hidden=(16,),
        eval_every=eval_every,
        eval_episodes=1,
        metrics_every=3,
        checkpoint_every=checkpoint_every,
    )
    straight = tmp_path / "straight"
    finetune(
        replace(config, checkpoint_every=0.0), straight
    )  # where checkpoints fall changes nothing computed

    episodes = []

    def killed_after_8(kind, record):
        if kind == "episode":
            clock.now += 25.0
            episodes.append(record["episode"])
            if (
                len(episodes) == 8
            ):  # episode 8 is in episodes.h5 and metrics.jsonl, then the process dies
                raise _Killed

    run = tmp_path / "run"
    with pytest.raises(_Killed):
        finetune(config, run, callback=killed_after_8)
    assert (
        load_checkpoint(run / "agent.pt", "agent")["state"]["counters"]["env_steps"]
        == checkpointed_at
    )
    assert (
        len(LogFile(run / "episodes.h5")) == 8
    )  # ahead of the checkpoint: dropped on resume, then re-run

    rerun = []
    finetune(
        config,
        run,
        resume=True,
        callback=lambda kind, record: (
            rerun.append(record["episode"]) if kind == "episode" else None
        ),
    )
    assert rerun == list(
        range(checkpointed_at // 50, 10)
    )  # from the checkpoint on, each episode once
    assert _without_wall_times(run / "metrics.jsonl") == _without_wall_times(
        straight / "metrics.jsonl"
    )
    _assert_same_logs(run / "episodes.h5", straight / "episodes.h5")
    a = load_checkpoint(run / "agent.pt", "agent")["state"]
    b = load_checkpoint(straight / "agent.pt", "agent")["state"]
    assert (
        a["counters"]["env_steps"] == b["counters"]["env_steps"] == 500
        and a["replay"] == b["replay"]
    )
    for key, value in b["learner"]["policy"].items():
        assert torch.equal(a["learner"]["policy"][key], value)
    runs = json.loads((run / "run.json").read_text())
    assert runs["config"]["checkpoint_every"] == checkpoint_every and len(runs["resumes"]) == 1


def test_checkpoint_every_may_change_on_resume_and_is_in_help(tmp_path, mbrl):
    out = tmp_path / "run"
    assert mbrl("finetune", *TINY, "--steps", "50", "--out", out)[0] == 0
    code, stdout, err = mbrl(
        "finetune", *TINY, "--steps", "100", "--checkpoint-every", "0", "--out", out, "--resume"
    )
    assert code == 0 and "100 env steps" in stdout, err
    for command in ("finetune", "transfer"):
        code, stdout, _ = mbrl(command, "--help")
        assert code == 0 and "--checkpoint-every" in stdout


def _first_key(tensors):
    return next(iter(tensors))


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda p: p.__setitem__("bogus", torch.zeros(1)),
            "unexpected key state/learner/policy/bogus",
        ),
        (lambda p: p.pop(_first_key(p)), "missing key state/learner/policy/center"),
        (
            lambda p: p.__setitem__(_first_key(p), torch.zeros(3, 3)),
            "state/learner/policy/center has shape [3, 3], expected [6]",
        ),
    ],
)
def test_a_resume_from_an_agent_pt_that_does_not_fit_names_the_file_and_the_key(
    tmp_path, mbrl, edit, message
):
    """Issue 30 case 11: was `MPO learner state does not fit these networks: Error(s) in loading
    state_dict for GaussianPolicy:`, cut off, naming neither the file nor the key."""
    run = tmp_path / "run"
    args = [*TINY, "--steps", "50", "--out", run]
    assert mbrl("finetune", *args)[0] == 0
    blob = torch.load(run / "agent.pt", weights_only=False)
    edit(blob["state"]["learner"]["policy"])
    torch.save(blob, run / "agent.pt")
    before = _snapshot(run)
    code, _, err = mbrl("finetune", *args, "--resume")
    assert (
        code == 2
        and err == f"error: {run / 'agent.pt'}: does not fit this run's learner: {message}\n"
    ), err
    assert _snapshot(run) == before


def test_a_start_policy_with_a_wrong_shape_tensor_names_the_file_and_the_key(tmp_path, mbrl):
    """Issue 30 case 12: was `unexpected RuntimeError: ... size mismatch ... please report it`."""
    _proposal_checkpoint(tmp_path / "walker.pt", "walker-walk", hidden=(8,))
    blob = torch.load(tmp_path / "walker.pt", weights_only=False)
    blob["state"]["policy"]["torso.0.weight"] = torch.zeros(8, 3)
    torch.save(blob, tmp_path / "walker.pt")
    args = dict(zip(TINY[::2], TINY[1::2]))
    del args["--policy-hidden"]
    out = tmp_path / "run"
    code, _, err = mbrl(
        "finetune",
        *[x for kv in args.items() for x in kv],
        "--steps",
        "50",
        "--policy",
        tmp_path / "walker.pt",
        "--out",
        out,
    )
    assert code == 2 and err.count("\n") == 1, err
    assert (
        f"{tmp_path / 'walker.pt'}: its policy weights do not fit the run's policy network "
        "(state/policy/torso.0.weight has shape [8, 3], expected [8, 24])"
    ) in err
    assert not out.exists()
    # --force onto an existing run: the refusal comes before the old run is deleted
    assert mbrl("finetune", *TINY, "--steps", "50", "--out", out)[0] == 0
    before = _snapshot(out)
    code, _, err = mbrl(
        "finetune",
        *[x for kv in args.items() for x in kv],
        "--steps",
        "50",
        "--policy",
        tmp_path / "walker.pt",
        "--out",
        out,
        "--force",
    )
    assert code == 2 and "its policy weights do not fit" in err and _snapshot(out) == before


def test_resume_without_precision_keeps_the_runs_where_auto_would_pick_another(
    tmp_path, mbrl, monkeypatch
):
    """--precision's default is auto, decided by the machine (and --device): a --resume that
    gives none continues in the run's recorded precision, as it would be refused in another; a
    precision given still has to be the run's. --device may change on --resume."""
    import cli.common
    import cli.finetune
    from mbrl_tools.core import precision as module

    run = tmp_path / "run"
    assert mbrl("finetune", *TINY, "--steps", "50", "--out", run)[0] == 0  # TINY: fp32
    picked = []  # auto picks bf16 here, as on an AMX CPU or a bf16 GPU
    monkeypatch.setattr(
        module, "resolve_precision", lambda p, device="cpu": picked.append(p) or "bf16"
    )
    unpinned = [a for a in TINY if a not in ("--precision", "fp32")]
    assert len(unpinned) == len(TINY) - 2
    code, _, err = mbrl("finetune", *unpinned, "--steps", "100", "--out", run, "--resume")
    assert code == 0, err
    resumed = json.loads((run / "run.json").read_text())["resumes"]
    assert [r["config"]["precision"] for r in resumed] == ["fp32"] and picked == []
    code, _, err = mbrl(
        "finetune", *unpinned, "--precision", "bf16", "--steps", "150", "--out", run, "--resume"
    )
    assert code == 2 and "cannot resume with precision='bf16'; the run used 'fp32'" in err
    # another --device (no GPU needed: the run stops where the stage would start)
    monkeypatch.setattr(cli.common, "resolve_device", lambda device: device)
    configs = []

    def stage(config, *args, **kwargs):
        configs.append(config)
        raise MbrlError("stopped before the run")

    monkeypatch.setattr(cli.finetune, "finetune", stage)
    code, _, err = mbrl(
        "finetune", *unpinned, "--device", "cuda:0", "--steps", "150", "--out", run, "--resume"
    )
    assert code == 2 and "stopped before the run" in err
    assert [(c.device, c.precision) for c in configs] == [("cuda:0", "fp32")]
    assert "device" in FinetuneConfig.RESUMABLE
