"""`mbrl finetune --variant mpc-*` end to end: files and metrics, determinism, kill -9 + resume,
--model / --freeze-model, refusals, and MPC+MPO+BC vs MPO at equal env steps on the point mass."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from mbrl_tools.core.artifacts import load_checkpoint, make_metadata, save_checkpoint
from mbrl_tools.data.logs import LogFile
from mbrl_tools.envs.registry import make_task
from mbrl_tools.policies.bc_learner import load_proposal
from mbrl_tools.policies.gaussian import GaussianPolicy
from mbrl_tools.stages.finetune import read_metrics

# Tiny: 30-step Ant episodes, SMC S 16 H 3, learning from 60 transitions at 4 env steps per update.
TINY = [
    "--task",
    "ant-walk-forward",
    "--variant",
    "mpc-mpo-bc",
    "--episode-steps",
    "30",
    "--critic-hidden",
    "16,16",
    "--policy-hidden",
    "16,16",
    "--model-hidden",
    "16,16",
    "--batch-size",
    "8",
    "--sequence-length",
    "4",
    "--min-replay",
    "60",
    "--steps-per-update",
    "4",
    "--eval-every",
    "90",
    "--eval-episodes",
    "1",
    "--metrics-every",
    "5",
    "--planner-samples",
    "16",
    "--planner-horizon",
    "3",
    "--model-eval-every",
    "5",
    "--seed",
    "2",
]
TIMING = ("plan_ms", "actor_ms_per_step", "wall_time")


def _records(path):
    """metrics.jsonl without the wall-clock measurements (the rest must be reproducible)."""
    return [
        {k: v for k, v in r.items() if k not in TIMING and not k.startswith("time_")}
        for r in read_metrics(path)
    ]


def _same_logs(a, b):
    ea, eb = list(LogFile(a).episodes()), list(LogFile(b).episodes())
    assert [e.index for e in ea] == [e.index for e in eb]
    for x, y in zip(ea, eb):
        np.testing.assert_array_equal(x.actions, y.actions)
        np.testing.assert_array_equal(x.log_probs, y.log_probs)
        assert x.info["action_sources"] == y.info["action_sources"]


def test_mpc_run_is_reproducible_and_records_its_planner(tmp_path, mbrl):
    a, b = tmp_path / "a", tmp_path / "b"
    code, out, err = mbrl("finetune", *TINY, "--train-proposal", "--steps", "180", "--out", a)
    assert code == 0, err
    assert "180 env steps, 45 learner steps, 6 episodes" in out
    assert mbrl("finetune", *TINY, "--train-proposal", "--steps", "180", "--out", b)[0] == 0
    assert _records(a / "metrics.jsonl") == _records(b / "metrics.jsonl")
    _same_logs(a / "episodes.h5", b / "episodes.h5")

    records = list(read_metrics(a / "metrics.jsonl"))
    episodes = [r for r in records if r["kind"] == "episode"]
    # no model before learning starts (60 transitions): π acts; afterwards about half the steps plan
    assert episodes[0]["planner_steps"] == 0 and episodes[0]["planner_share"] == 0.0
    later = [r for r in episodes if r["learner_steps"] > 0]
    share = np.mean([r["planner_share"] for r in later])
    assert 0.25 < share < 0.75, share
    assert all(
        r["plan_ms"] > 0 and 1 <= r["ess_mean"] <= 16 and r["nonfinite_particles"] == 0
        for r in later
    )
    learner = [r for r in records if r["kind"] == "learner"]
    assert {
        "model_loss",
        "proposal_nll",
        "time_mpo_ms",
        "time_model_ms",
        "bc_loss",
        "critic_loss",
    } <= set(learner[0])
    model = [r for r in records if r["kind"] == "model"]
    assert len(model) >= 3 and all(r["model_error_h1"] > 0 for r in model)
    assert all(r["learner_steps"] >= i * 5 for i, r in enumerate(model))
    # the log records the source of every action
    for episode in LogFile(a / "episodes.h5").episodes():
        sources = episode.info["action_sources"]
        assert (
            len(sources) == episode.length and sources.count("1") == episode.info["planner_steps"]
        )
    run = json.loads((a / "run.json").read_text())
    assert run["p_plan"] == 0.5 and run["config"]["planner_temperature"] == 0.1  # the Ant walking τ
    assert run["config"]["value_bootstrap"] is True  # the paper's walking default (App. E.2)
    # both exports load as proposals (plan-eval --proposal, transfer)
    spec = make_task("ant-walk-forward", episode_steps=30).spec
    policy, _ = load_proposal(a / "policy.pt", spec)
    proposal, meta = load_proposal(a / "proposal.pt", spec)
    assert list(proposal.groups) == [g.name for g in spec.proprio_groups]
    assert meta["parents"][0]["kind"] == "run"
    # model.pt: the learner's model as a dynamics checkpoint, the weights agent.pt holds
    from mbrl_tools.models.loading import load_model

    model, mmeta = load_model(a / "model.pt", spec)
    agent = load_checkpoint(a / "agent.pt", "agent")["state"]["learner"]["model"]["model"]
    for key, value in model.state_dict().items():
        assert torch.equal(value, agent[key]), key
    assert mmeta["parents"][0]["kind"] == "run" and mmeta["finetune"]["env_steps"] == 180
    code, out, err = mbrl(
        "model-eval",
        "--model",
        a / "model.pt",
        "--data",
        a / "episodes.h5",
        "--horizon",
        "3",
        "--baseline-steps",
        "0",
    )
    assert code == 0, err
    code, out, err = mbrl(
        "model-eval",
        "--model",
        a / "model.pt",
        "--data",
        a / "episodes.h5",
        "--horizon",
        "3",
        "--train-data",
        a / "episodes.h5",
    )
    assert code == 2 and "give --baseline-steps N with --train-data" in err
    code, out, err = mbrl(
        "model-eval",
        "--model",
        a / "model.pt",
        "--data",
        a / "episodes.h5",
        "--horizon",
        "3",
        "--train-data",
        a / "episodes.h5",
        "--baseline-steps",
        "2",
        "--json",
    )
    assert code == 0, err
    report = json.loads(out)
    assert report["model_step"] == 45 and report["plain_mlp_baseline"]["steps"] == 2


def test_finetune_planner_mppi_plans_and_is_recorded(tmp_path, mbrl):
    out = tmp_path / "mppi"
    code, _, err = mbrl("finetune", *TINY, "--planner", "mppi", "--steps", "120", "--out", out)
    assert code == 0, err
    run = json.loads((out / "run.json").read_text())
    assert (
        run["config"]["planner"] == "mppi" and run["config"]["planner_temperature"] is None
    )  # MPPI's own λ
    later = [
        r
        for r in read_metrics(out / "metrics.jsonl")
        if r["kind"] == "episode" and r["learner_steps"] > 0
    ]
    assert later and all(r["planner_steps"] > 0 and r["nonfinite_particles"] == 0 for r in later)


def test_model_error_falls_during_a_tiny_run(tmp_path, mbrl):
    held_out = tmp_path / "held-out.h5"  # Gaussian-noise episodes the run never trains on
    assert (
        mbrl(
            "collect",
            "--task",
            "ant-walk-forward",
            "--policy",
            "gaussian:0.5",
            "--episodes",
            "12",
            "--episode-steps",
            "30",
            "--seed",
            "5",
            "--out",
            held_out,
        )[0]
        == 0
    )
    out = tmp_path / "run"
    args = [
        *TINY,
        "--steps-per-update",
        "1",
        "--model-eval-every",
        "30",
        "--model-lr",
        "3e-3",
        "--steps",
        "240",
        "--model-eval-data",
        held_out,
        "--out",
        out,
    ]
    assert mbrl("finetune", *args)[0] == 0
    model = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "model"]
    assert len(model) >= 3
    h1 = [r["model_error_h1"] for r in model]
    assert h1[-1] < 0.9 * h1[0] and min(h1[-2:]) < min(h1[:2]), (
        h1
    )  # (the paper's 1e-4 is too slow to show in a 10 s test)
    fixed = [
        r["fixed_model_error_h1"] for r in model
    ]  # the fixed set: the same 10 episodes every time
    assert all(np.isfinite(r["fixed_model_error_h10"]) for r in model)
    assert fixed[-1] < 0.9 * fixed[0], fixed
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["model_eval_data"] == str(held_out)
    assert any(p["kind"] == "log" and p["path"].endswith("held-out.h5") for p in run["parents"]), (
        run["parents"]
    )


def test_kill_9_then_resume_equals_an_uninterrupted_run(tmp_path, mbrl):
    args = [*TINY, "--value-bootstrap", "--train-proposal", "--steps", "240"]
    full = tmp_path / "full"
    assert mbrl("finetune", *args, "--out", full)[0] == 0
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "cli", "finetune", *args, "--out", str(killed)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            time.sleep(0.02)
            path = killed / "metrics.jsonl"
            if path.exists() and path.read_text().count('"kind": "episode"') >= 4:
                break
        assert proc.poll() is None, "the run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert load_checkpoint(killed / "agent.pt", "agent")["state"]["counters"]["env_steps"] < 240
    resumed = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, env=env)
    assert resumed.returncode == 0, resumed.stderr
    assert _records(killed / "metrics.jsonl") == _records(full / "metrics.jsonl")
    _same_logs(killed / "episodes.h5", full / "episodes.h5")


def _model_checkpoint(path, task):
    """A (random) dynamics checkpoint of `task` in the train-model format."""
    from mbrl_tools.agents.mpc.model_learning import build_agent_model, placeholder_normalizer
    from mbrl_tools.models.structure import ObsLayout

    spec = make_task(task).spec
    stats = placeholder_normalizer(ObsLayout.from_spec(spec), spec.action_size)
    stats.input_std[:] = 2.0  # not the placeholder, to see that it is the checkpoint's
    torch.manual_seed(0)
    model = build_agent_model(spec, (16, 16), stats)
    save_checkpoint(
        path,
        make_metadata(
            "dynamics-model",
            task,
            spec.to_json(),
            architecture=model.architecture(),
            normalizer=stats.to_json(),
        ),
        {"model": model.state_dict()},
    )
    return model


def test_freeze_model_keeps_the_checkpoint_bit_identical(tmp_path, mbrl):
    model = _model_checkpoint(tmp_path / "m.pt", "ant-walk-forward")
    out = tmp_path / "run"
    code, _, err = mbrl(
        "finetune",
        *TINY,
        "--model",
        tmp_path / "m.pt",
        "--freeze-model",
        "--steps",
        "90",
        "--out",
        out,
    )
    assert code == 0, err
    state = load_checkpoint(out / "agent.pt", "agent")["state"]["learner"]["model"]["model"]
    for k, v in model.state_dict().items():
        assert torch.equal(state[k], v), k
    run = json.loads((out / "run.json").read_text())
    assert any(p["kind"] == "dynamics-model" for p in run["parents"])
    first = next(r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "episode")
    assert first["planner_steps"] > 0  # a given model plans from the first step


@pytest.mark.parametrize(
    "args, message",
    [
        (["--p-plan", "1.5"], "--p-plan must be in [0, 1], got 1.5"),
        (["--p-plan", "-0.1"], "--p-plan must be in [0, 1]"),
        (["--p-plan", "nan"], "--p-plan must be a finite number"),
        (["--planner-temperature", "nan"], "--planner-temperature must be a finite number"),
        (["--planner-samples", "0"], "planner samples must be an integer of at least 1"),
        (["--model", "OP3"], "does not fit task 'ant-walk-forward'"),
        (["--model", "missing.pt"], "missing.pt"),
        (["--freeze-model"], "--freeze-model needs a --model checkpoint"),
        (["--proposal-weight", "2"], "--proposal-weight"),
        (["--proposal", "FULL"], "not a task-agnostic proposal"),
        (["--variant", "mpo", "--p-plan", "0.5"], "variant mpo has no planner"),
        (["--variant", "mpo", "--value-bootstrap"], "--value-bootstrap needs an MPC variant"),
        (["--variant", "mpo", "--planner", "mppi"], "--planner needs an MPC variant"),
        (["--planner", "pets"], "--planner must be smc, cem, mppi or random-shooting, got 'pets'"),
        (["--model-eval-data", "missing.pt"], "missing.pt"),
        (["--model-eval-data", "OP3LOG"], "does not fit --model-eval-data"),
        (
            ["--variant", "mpo", "--model-eval-data", "OP3LOG"],
            "--model-eval-data needs an MPC variant",
        ),
        (
            ["--planner", "cem", "--planner-temperature", "0.1"],
            "--planner-temperature: CEM has no temperature",
        ),
        (["--planner", "mppi", "--planner-temperature", "0"], "MPPI temperature must be positive"),
    ],
)
def test_bad_input_is_one_line_error_and_writes_nothing(tmp_path, mbrl, args, message):
    files = {
        "missing.pt": tmp_path / "missing.pt",
        "OP3": tmp_path / "op3.pt",
        "FULL": tmp_path / "full.pt",
        "OP3LOG": tmp_path / "op3.h5",
    }
    if "OP3LOG" in args:
        assert (
            mbrl(
                "collect",
                "--task",
                "op3-walk-forward",
                "--policy",
                "gaussian:0.1",
                "--episodes",
                "1",
                "--episode-steps",
                "3",
                "--out",
                files["OP3LOG"],
            )[0]
            == 0
        )
    if "OP3" in args:
        _model_checkpoint(files["OP3"], "op3-walk-forward")
    if "FULL" in args:
        spec = make_task("ant-walk-forward").spec
        policy = GaussianPolicy.policy(spec, (8,))
        save_checkpoint(
            files["FULL"],
            make_metadata(
                "proposal",
                "ant-walk-forward",
                spec.to_json(),
                embodiment="ant",
                policy=policy.config(),
            ),
            {"policy": policy.state_dict()},
        )
    base = dict(zip(TINY[::2], TINY[1::2]), **{"--steps": "60"})
    flags = [a for a in args if a in ("--freeze-model", "--value-bootstrap")]
    pairs = [a for a in args if a not in flags]
    for key, value in zip(pairs[::2], pairs[1::2]):
        base[key] = str(files.get(value, value))
    out = tmp_path / "run"
    code, stdout, err = mbrl(
        "finetune", *[x for kv in base.items() for x in kv], *flags, "--out", out
    )
    assert code == 2, err
    assert err.startswith("error: ") and message in err and err.count("\n") == 1, err
    assert not out.exists()


# point-mass-reach (a task with a known optimum, mbrl_tools/envs/point/reach.py): tiny networks,
# 2000 env steps (40 episodes of 50 steps), one in-process actor, so each run is a function of its seed.
POINT_MASS = [
    "--task",
    "point-mass-reach",
    "--critic-hidden",
    "32,32",
    "--policy-hidden",
    "32,32",
    "--batch-size",
    "16",
    "--sequence-length",
    "5",
    "--min-replay",
    "200",
    "--steps-per-update",
    "4",
    "--eval-every",
    "500",
    "--eval-episodes",
    "1",
    "--metrics-every",
    "50",
    "--epsilon-mean",
    "0.05",
    "--mpo",
    "num_samples=10",
    "--mpo",
    "target_update_period=10",
    "--mpo",
    "policy_lr=1e-3",
    "--steps",
    "2000",
    "--seed",
    "0",
]
POINT_MASS_MPC = [
    "--variant",
    "mpc-mpo-bc",
    "--bc-weight",
    "1",
    "--model-hidden",
    "32,32",
    "--model-lr",
    "1e-3",
    "--planner-samples",
    "16",
    "--planner-horizon",
    "5",
    "--model-eval-every",
    "100",
    "--no-value-bootstrap",
]  # (with the bootstrap this short run's policy ended at 0.49 of the optimum)


def test_mpc_mpo_bc_learns_faster_than_mpo_and_amortizes_the_planner(tmp_path, mbrl):
    """MPC+MPO+BC vs MPO on point-mass-reach, same seed and env steps (the paper's section 5.2
    findings at a scale a test allows): the MPC actor is far ahead early on, BC brings the
    amortized policy (π's mean, no planning) to the actor's return by the end, the model's
    open-loop error falls, and nothing exceeds the known optimum (the LP's 35.90 over 50 steps,
    with its dual bound).

    Measured with these options, seeds 0-7 (seed: MPO actor mean return over episodes 5-14 |
    MPC actor, same episodes | MPC actor, last 10 episodes | MPC policy, last evaluation):
      0: -3.00 | 18.48 | 24.27 | 22.27     4: -3.49 | 22.47 | 23.45 | 21.00
      1: -4.79 | 21.62 | 23.74 | 25.26     5: -4.88 | 19.82 | 23.40 | 23.11
      2: -1.69 | 23.48 | 23.62 | 23.57     6: -1.98 | 17.19 | 24.84 | 24.46
      3: -6.13 | 20.49 | 22.71 | 22.05     7: -3.75 | 22.19 | 25.15 | 23.13
    so: early gap >= 18.9 (asserted > 10), policy / actor at the end 0.90-1.06 (asserted
    >= 0.8), MPC actor and policy 0.58-0.70 of the optimum (asserted >= 0.5). MPO's policy
    has not started learning by 2000 steps (its evaluations stay within [-4.1, 1.0]); the
    model's h5 error fell 20-200x. About 10 s per run on an idle 2-core machine, 20-40 s
    when it is shared."""
    from mbrl_tools.envs.point.reach import known_optimum

    assert mbrl("finetune", *POINT_MASS, "--variant", "mpo", "--out", tmp_path / "mpo")[0] == 0
    assert mbrl("finetune", *POINT_MASS, *POINT_MASS_MPC, "--out", tmp_path / "mpc")[0] == 0
    optimum = known_optimum(50)

    def records(run, kind):
        return [r for r in read_metrics(tmp_path / run / "metrics.jsonl") if r["kind"] == kind]

    actor = {run: [r["return"] for r in records(run, "episode")] for run in ("mpo", "mpc")}
    policy = {run: [r["return_mean"] for r in records(run, "eval")] for run in ("mpo", "mpc")}
    assert len(actor["mpo"]) == len(actor["mpc"]) == 40 and len(policy["mpc"]) == 5
    early = {
        run: float(np.mean(returns[5:15])) for run, returns in actor.items()
    }  # env steps 300-750
    assert early["mpc"] > early["mpo"] + 10.0, (
        early
    )  # (a): the planner acts well once the model exists
    assert np.mean(actor["mpc"][-10:]) > np.mean(actor["mpo"][-10:]) + 10.0
    final_actor, final_policy = float(np.mean(actor["mpc"][-10:])), policy["mpc"][-1]
    assert final_policy >= 0.8 * final_actor, (final_policy, final_actor)  # (b): amortized
    assert (
        policy["mpc"][-1] > policy["mpc"][1] + 10.0
    )  # the policy learnt it (not there at 500 steps)
    for run in ("mpo", "mpc"):  # (c): nothing beats the optimum; MPC gets within reach of it
        assert max(actor[run] + policy[run]) <= optimum.upper_bound
    assert min(final_actor, final_policy) >= 0.5 * optimum.best_return, (final_actor, final_policy)
    model = [r["model_error_h5"] for r in records("mpc", "model")]
    assert len(model) >= 4 and model[-1] < 0.2 * model[0], model
    episodes = records("mpc", "episode")[5:]
    assert 0.4 < np.mean([e["planner_share"] for e in episodes]) < 0.6  # p_plan 0.5


def test_mpc_actor_processes_plan_with_the_published_model(tmp_path, mbrl):
    out = tmp_path / "run"
    code, _, err = mbrl("finetune", *TINY, "--actors", "2", "--steps", "150", "--out", out)
    assert code == 0, err
    episodes = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "episode"]
    assert {r["actor"] for r in episodes} == {0, 1}
    assert any(r["planner_steps"] > 0 for r in episodes)


def test_gttp_run_trains_the_kinematics_model(tmp_path, mbrl):
    out = tmp_path / "run"
    args = [*TINY, "--steps", "120"]
    args[args.index("ant-walk-forward")] = "ant-gttp"
    code, _, err = mbrl("finetune", *args, "--out", out)
    assert code == 0, err
    learner = [r for r in read_metrics(out / "metrics.jsonl") if r["kind"] == "learner"]
    assert learner and all(np.isfinite(r["kinematics_loss"]) for r in learner)
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["planner_temperature"] == 0.01  # τ off the Ant walking tasks
    assert run["config"]["value_bootstrap"] is False  # no bootstrap on GTTP (App. E.2)


def test_a_pretrained_proposal_is_mixed_in_with_a_scheduled_weight(tmp_path, mbrl):
    spec = make_task("ant-walk-forward").spec
    proposal = GaussianPolicy.proposal(spec, (8,))
    save_checkpoint(
        tmp_path / "rho.pt",
        make_metadata(
            "proposal",
            "ant-walk-forward",
            spec.to_json(),
            embodiment="ant",
            policy=proposal.config(),
        ),
        {"policy": proposal.state_dict()},
    )
    out = tmp_path / "run"
    code, _, err = mbrl(
        "finetune",
        *TINY,
        "--proposal",
        tmp_path / "rho.pt",
        "--proposal-weight",
        "linear:1,0,20",
        "--steps",
        "150",
        "--out",
        out,
    )
    assert code == 0, err
    records = list(read_metrics(out / "metrics.jsonl"))
    weights = [r["proposal_weight"] for r in records if r["kind"] == "episode"]
    assert weights[0] == 1.0 and weights[-1] == 0.0 and weights == sorted(weights, reverse=True)
    run = json.loads((out / "run.json").read_text())
    assert any(p["kind"] == "proposal" and p["path"].endswith("rho.pt") for p in run["parents"])
    assert run["config"]["proposal_weight"] == "linear:1,0,20"


def test_value_bootstrap_defaults_per_task_and_a_resume_keeps_the_runs_own(tmp_path, mbrl):
    from mbrl_tools.stages.finetune import FinetuneConfig

    assert (
        FinetuneConfig("ant-walk-backward", variant="mpc-mpo-bc").resolved().value_bootstrap is True
    )
    assert FinetuneConfig("ant-gttp", variant="mpc-mpo-bc").resolved().value_bootstrap is False
    assert (
        FinetuneConfig("op3-walk-forward", variant="mpc-mpo-bc").resolved().value_bootstrap is True
    )
    # the Control Suite: the paper's presented results are without the bootstrap
    assert FinetuneConfig("walker-walk", variant="mpc-mpo-bc").resolved().value_bootstrap is False
    assert FinetuneConfig("ant-walk-backward", variant="mpo-bc").resolved().value_bootstrap is False
    assert (
        FinetuneConfig("ant-walk-backward", variant="mpc-mpo", value_bootstrap=False)
        .resolved()
        .value_bootstrap
        is False
    )
    out = (
        tmp_path / "run"
    )  # a run made without the bootstrap (as runs were before it was the default)
    assert mbrl("finetune", *TINY, "--no-value-bootstrap", "--steps", "60", "--out", out)[0] == 0
    code, _, err = mbrl("finetune", *TINY, "--steps", "90", "--out", out, "--resume")
    assert code == 0, err
    assert json.loads((out / "run.json").read_text())["config"]["value_bootstrap"] is False
    code, _, err = mbrl(
        "finetune", *TINY, "--value-bootstrap", "--steps", "120", "--out", out, "--resume"
    )
    assert code == 2 and "cannot resume with value_bootstrap=True; the run used False" in err, err
