"""Planner behaviour policies and `mbrl plan-eval`: spec parsing, rows, results, tables."""

import json
import re

import numpy as np
import pytest
from checkpoint_copies import without_lineage

from mbrl_tools.data.logs import LogFile
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.plan_eval import sweep_rows, table_rows
from mbrl_tools.agents.policy_specs import PlannerSpec


def test_planner_spec_round_trip_and_errors():
    spec = PlannerSpec.parse(
        "smc,model=ground-truth,proposal=gaussian:0.5,samples=64,horizon=4,temperature=0.01"
    )
    cfg = spec.config
    assert (spec.planner, spec.proposal, cfg.samples, cfg.horizon, cfg.temperature) == (
        "smc",
        "gaussian:0.5",
        64,
        4,
        0.01,
    )
    assert PlannerSpec.parse(str(spec).partition(":")[2]) == spec
    # the default discount keeps the canonical string as it was; another one is serialised
    assert "discount" not in str(spec)
    cem = PlannerSpec.parse("cem,discount=0.9,sigma=1")
    assert cem.config.discount == 0.9 and "discount=0.9" in str(cem) and "sigma=1.0" in str(cem)
    assert PlannerSpec.parse(str(cem).partition(":")[2]) == cem
    for text, message in [
        ("xyz", "must start with one of smc, cem, mppi, random-shooting, none"),
        ("smc,samples=many", "not a number"),
        ("smc,depth=3", "unknown planner spec option 'depth'"),
        ("cem,elite=1.5", "elite fraction"),
        ("smc,temperature=0", "temperature must be positive"),
        ("smc,horizon", "not KEY=VALUE"),
        ("smc,temperature=nan", "temperature must be a finite number"),
        ("cem,sigma=inf", "sigma must be a finite number"),
        ("cem,discount=1.5", "discount must be in"),
        ("smc,samples=0", "samples must be an integer of at least 1"),
        ("smc,reward=best", "reward must be task or planner"),
        ("smc,value=critic.pt", "value function cannot be loaded from a spec"),
    ]:
        with pytest.raises(MbrlError, match=message):
            PlannerSpec.parse(text)


def test_sweeps_are_cartesian_and_proposal_rows_are_not_repeated():
    rows = sweep_rows(
        PlannerSpec(), {"planner": ["smc", "none"], "horizon": [5, 10], "samples": [50]}
    )
    labels = [r.label for r in rows]
    assert labels.count("ground truth + SMC, Gaussian proposal") == 2
    assert labels.count("Gaussian proposal alone") == 1  # horizon does not change it
    # nor does the model: one proposal-alone row for two models, recorded as the simulator's
    rows = sweep_rows(
        PlannerSpec(), {"planner": ["none", "smc"], "model": ["ground-truth", "m.pt"]}
    )
    assert [(r.spec.planner, r.spec.model) for r in rows] == [
        ("none", "ground-truth"),
        ("smc", "ground-truth"),
        ("smc", "m.pt"),
    ]
    assert [
        r.spec.model for r in sweep_rows(PlannerSpec(), {"planner": ["none"], "model": ["m.pt"]})
    ] == ["ground-truth"]
    with pytest.raises(MbrlError, match="cannot sweep 'depth'"):
        sweep_rows(PlannerSpec(), {"depth": [1]})


def test_table_planners_given_twice_give_each_row_once():
    """Rows are told apart by their spec: a repeated planner would have run one row's episodes
    twice and left its twin empty."""
    once = table_rows(PlannerSpec(), "model.pt", "proposal.pt", "gaussian:1.0", planners=["smc"])
    twice = table_rows(
        PlannerSpec(), "model.pt", "proposal.pt", "gaussian:1.0", planners=["smc", "smc"]
    )
    assert [str(r.spec) for r in twice] == [str(r.spec) for r in once] and len(once) == 6


def test_table_has_the_papers_ten_rows():
    rows = table_rows(PlannerSpec(), "model.pt", "proposal.pt", "gaussian:1.0")
    assert [r.label for r in rows] == [
        "Gaussian proposal alone",
        "ground truth + CEM, Gaussian proposal",
        "ground truth + SMC, Gaussian proposal",
        "learned model + CEM, Gaussian proposal",
        "learned model + SMC, Gaussian proposal",
        "pre-trained proposal alone",
        "ground truth + CEM, pre-trained proposal",
        "ground truth + SMC, pre-trained proposal",
        "learned model + CEM, pre-trained proposal",
        "learned model + SMC, pre-trained proposal",
    ]
    with pytest.raises(MbrlError, match="--table needs a learned --model CKPT"):
        table_rows(PlannerSpec(), "ground-truth", "proposal.pt", "gaussian:1.0")


def test_ground_truth_smc_beats_the_gaussian_proposal_and_logs_its_proposal_log_prob(
    tmp_path, mbrl
):
    path = tmp_path / "smc.h5"
    code, _, err = mbrl(
        "collect",
        "--task",
        "ant-walk-forward",
        "--episodes",
        "1",
        "--episode-steps",
        "25",
        "--policy",
        "planner:smc,model=ground-truth,proposal=gaussian:1.0,samples=64,horizon=5",
        "--out",
        path,
    )
    assert code == 0, err
    episode = LogFile(path).episode(0)
    assert episode.info["planning_ms_per_action"] > 0 and episode.info["nonfinite_particles"] == 0
    expected = (-0.5 * episode.actions.astype(np.float64) ** 2 - 0.5 * np.log(2 * np.pi)).sum(-1)
    np.testing.assert_allclose(episode.log_probs, expected, rtol=1e-5)
    out = tmp_path / "results"
    code, stdout, err = mbrl(
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--planner",
        "smc,none",
        "--episodes",
        "2",
        "--episode-steps",
        "25",
        "--samples",
        "64",
        "--horizon",
        "5",
        "--workers",
        "2",
        "--out",
        out,
    )
    assert code == 0, err
    results = json.loads((out / "results.json").read_text())
    rows = {r["label"]: r for r in results["rows"]}
    smc, alone = rows["ground truth + SMC, Gaussian proposal"], rows["Gaussian proposal alone"]
    assert smc["episodes"] == alone["episodes"] == 2
    assert [e["seed"] for e in smc["per_episode"]] == [e["seed"] for e in alone["per_episode"]]
    assert smc["return"]["mean"] > alone["return"]["mean"] + 5.0  # planning walks; noise does not
    assert smc["planning_ms_per_action"]["mean"] > alone["planning_ms_per_action"]["mean"]
    assert results["rows"][results["best_row"]]["label"] == "ground truth + SMC, Gaussian proposal"
    markdown = (out / "results.md").read_text()
    assert "| ground truth + SMC, Gaussian proposal **(best)** | S=64 H=5 τ=0.1 std=1 |" in markdown
    assert markdown in stdout


def test_plan_eval_refuses_bad_input(tmp_path, mbrl):
    base = ["plan-eval", "--task", "ant-walk-forward", "--episodes", "1", "--out", tmp_path / "r"]
    code, _, err = mbrl(*base, "--horizon", "ten")
    assert code == 2 and "--horizon expects comma-separated int values" in err
    code, _, err = mbrl(*base, "--model", tmp_path / "missing.pt")
    assert code == 2 and "no such checkpoint" in err
    code, _, err = mbrl(*base, "--planner", "none", "--proposal", tmp_path / "missing.pt")
    assert code == 2 and "no such checkpoint" in err
    code, _, err = mbrl(*base, "--table")
    assert code == 2 and "--table needs a learned --model CKPT" in err
    code, _, err = mbrl(*base, "--agent-run", tmp_path)
    assert code == 2 and "--agent-run names the near-optimal row of --table" in err


def test_plan_eval_agent_run_joins_the_tables_lineage_or_is_refused(tmp_path):
    """--agent-run: a finetune run directory of the table's task, added to the lineage the
    near-optimal row is read from; anything else is refused in one line before any episode."""
    from mbrl_tools.stages.plan_eval import plan_rows

    from tests.stages.conftest import write_run

    model = "checkpoints/ant-walk/model.pt"
    proposal = "checkpoints/ant-walk/proposal-forward.pt"

    def plan(*runs):
        return plan_rows(
            "ant-walk-forward", table=True, episodes=1, budget="cheap", model=model,
            proposal=proposal, planners=None, table_planners=["smc"], gaussian_std=None,
            sweeps={"samples": None, "horizon": None, "temperature": None},
            reward="task", ground_truth_reward=None, precision="fp32", compile=False,
            device="cpu", outputs=[tmp_path / "r.json"], agent_runs=runs,
        )  # fmt: skip

    run = write_run(tmp_path, "ant-walk-forward", "mpo-bc", 0)
    assert plan(str(run)).lineage == [model, proposal, str(run)]
    other = write_run(tmp_path, "ant-walk-backward", "mpo-bc", 0)
    for bad, message in [
        (tmp_path / "nothing", "not a finetune run directory (no run.json and metrics.jsonl)"),
        (other, "a run of task 'ant-walk-backward', not 'ant-walk-forward'"),
    ]:
        with pytest.raises(MbrlError, match=re.escape(f"--agent-run {bad}: {message}")):
            plan(str(bad))


def test_shipped_default_checkpoints_fit_both_walking_tasks_and_plan():
    """The README's main command depends on these files."""
    from pathlib import Path

    import torch

    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.models.learned import LearnedModel
    from mbrl_tools.planners.config import PlannerConfig
    from mbrl_tools.planners.smc import SMCPlanner
    from mbrl_tools.policies.bc_learner import load_proposal

    root = Path(__file__).resolve().parents[2] / "checkpoints" / "ant-walk"
    for direction in ("forward", "backward"):
        task = make_task(f"ant-walk-{direction}", episode_steps=5)
        model = LearnedModel(root / "model.pt", task.spec)
        proposal, meta = load_proposal(root / f"proposal-{direction}.pt", task.spec)
        assert meta["parents"] and meta["command"].startswith("mbrl train-proposal")
        env = task.make_env(0)
        observation = env.reset(seed=0).observation
        action, info = SMCPlanner(proposal, PlannerConfig("smc", samples=32, horizon=3)).act(
            model, env, observation, torch.Generator().manual_seed(0)
        )
        assert action.shape == (8,) and np.all(np.isfinite(action)) and info["nonfinite"] == 0


def test_planner_config_refuses_non_finite_numbers():
    from mbrl_tools.planners.config import PlannerConfig

    for bad in (
        {"temperature": float("nan")},
        {"elite": float("inf")},
        {"discount": float("-inf")},
        {"samples": 2.5},
        {"horizon": True},
    ):
        with pytest.raises(MbrlError):
            PlannerConfig(**bad)


def test_learned_model_refuses_task_reward_that_needs_simulator_state(tmp_path):
    from mbrl_tools.agents.policy_specs import policy_from_spec
    from mbrl_tools.envs.registry import make_task

    fake = tmp_path / "model.pt"
    fake.write_bytes(b"")  # refused before it is read
    with pytest.raises(
        MbrlError, match="reward=task: the task reward of ant-gttp needs simulator state"
    ):
        policy_from_spec(f"planner:smc,model={fake},reward=task", make_task("ant-gttp"))


# -- budgets, the near-optimal row, the table's open choices ---------------------------------


def test_budget_presets_resolve_to_the_learning_runs_and_the_papers_settings():
    from mbrl_tools.stages.plan_eval import describe_budget, resolve_budget

    cheap = resolve_budget("cheap", "ant-walk-forward", table=True)
    assert cheap == {
        "name": "cheap",
        "samples": [250],
        "horizon": [10],
        "temperature": [0.1],
        "gaussian_std": [1.0],
        "overridden": [],
    }
    assert resolve_budget("cheap", "op3-walk-forward", table=True)["temperature"] == [
        0.01
    ]  # the task's τ
    assert resolve_budget("cheap", "ant-gttp", table=False)["temperature"] == [0.01]
    paper = resolve_budget("paper", "op3-walk-forward", table=True)
    assert paper == {
        "name": "paper",
        "samples": [2000],
        "horizon": [30],
        "temperature": [0.001, 0.01, 0.1],
        "gaussian_std": [0.5, 1.0, 2.0],
        "overridden": [],
    }
    # outside --table the paper budget sweeps nothing: one τ, the task's; no Gaussian rows
    assert resolve_budget("paper", "ant-walk-backward", table=False) == {
        "name": "paper",
        "samples": [2000],
        "horizon": [30],
        "temperature": [0.1],
        "overridden": [],
    }
    mixed = resolve_budget(
        "paper", "ant-walk-forward", table=True, samples=[500], horizon=[30], gaussian_std=[1.0]
    )
    assert mixed["samples"] == [500] and mixed["horizon"] == [30] and mixed["gaussian_std"] == [1.0]
    assert mixed["overridden"] == ["samples", "gaussian_std"]  # H 30 is the preset's own value
    assert describe_budget(mixed) == (
        "paper (S 500, H 30, τ 0.001/0.01/0.1, Gaussian std 1; overridden: samples, gaussian_std)"
    )
    with pytest.raises(MbrlError, match="--budget must be one of cheap, paper"):
        resolve_budget("huge", "ant-walk-forward", table=True)


def test_default_planner_temperature_per_task():
    from mbrl_tools.envs.registry import TASKS, default_planner_temperature
    from mbrl_tools.stages.finetune import FinetuneConfig

    assert {
        name: default_planner_temperature(name) for name in TASKS if name.startswith(("ant", "op3"))
    } == {
        "ant-walk-forward": 0.1,
        "ant-walk-backward": 0.1,
        "ant-gttp": 0.01,
        "op3-walk-forward": 0.01,
        "op3-walk-backward": 0.01,
        "op3-gttp": 0.01,
    }
    assert default_planner_temperature("walker-walk") == 0.01
    assert FinetuneConfig("ant-walk-forward").resolved().planner_temperature == 0.1
    assert FinetuneConfig("op3-gttp").resolved().planner_temperature == 0.01


def test_paper_table_sweeps_tau_and_gaussian_std_with_best_per_row():
    from mbrl_tools.stages.plan_eval import resolve_budget

    budget = resolve_budget("paper", "ant-walk-forward", table=True)
    sweeps = {k: budget[k] for k in ("samples", "horizon", "temperature")}
    rows = table_rows(
        PlannerSpec(),
        "model.pt",
        "proposal.pt",
        [f"gaussian:{s}" for s in budget["gaussian_std"]],
        sweeps,
        planners=("cem", "smc", "mppi"),
    )
    count = {}
    for row in rows:
        count[row.label] = count.get(row.label, 0) + 1
        if row.spec.planner != "none":
            assert row.spec.config.samples == 2000 and row.spec.config.horizon == 30
    assert count == {
        "Gaussian proposal alone": 3,
        "ground truth + CEM, Gaussian proposal": 3,
        "ground truth + SMC, Gaussian proposal": 9,
        "ground truth + MPPI, Gaussian proposal": 3,
        "learned model + CEM, Gaussian proposal": 3,
        "learned model + SMC, Gaussian proposal": 9,
        "learned model + MPPI, Gaussian proposal": 3,
        "pre-trained proposal alone": 1,
        "ground truth + CEM, pre-trained proposal": 1,
        "ground truth + SMC, pre-trained proposal": 3,
        "ground truth + MPPI, pre-trained proposal": 1,
        "learned model + CEM, pre-trained proposal": 1,
        "learned model + SMC, pre-trained proposal": 3,
        "learned model + MPPI, pre-trained proposal": 1,
    }
    smc = {
        (r.spec.proposal, r.spec.config.temperature)
        for r in rows
        if r.label == "ground truth + SMC, Gaussian proposal"
    }
    assert smc == {(f"gaussian:{s}", t) for s in (0.5, 1.0, 2.0) for t in (0.001, 0.01, 0.1)}
    with pytest.raises(MbrlError, match="--table-planners: 'pets' is not one of smc, cem, mppi"):
        table_rows(
            PlannerSpec(), "model.pt", "proposal.pt", "gaussian:1.0", planners=("smc", "pets")
        )


def test_ground_truth_reward_changes_only_the_simulator_rows():
    rows = table_rows(
        PlannerSpec(reward="planner"),
        "model.pt",
        "proposal.pt",
        "gaussian:1.0",
        ground_truth_reward="task",
    )
    for row in rows:
        if row.spec.planner != "none":
            assert row.spec.reward == ("task" if row.spec.model == "ground-truth" else "planner"), (
                row
            )
    default = table_rows(PlannerSpec(reward="planner"), "model.pt", "proposal.pt", "gaussian:1.0")
    assert {r.spec.reward for r in default} == {"planner"}  # the default: --reward's, every row


def test_new_planner_spec_keys_round_trip_and_old_strings_stay_the_same():
    old = "planner:smc,model=ground-truth,proposal=gaussian:1.0,reward=task,samples=250,horizon=10,temperature=0.1"
    assert (
        str(PlannerSpec.parse(old.partition(":")[2])) == old
    )  # the canonical string of earlier artifacts
    for text in (
        "mppi,mppi_temperature=0.5,mppi_noise=0.3,mppi_iterations=2,mppi_proposal=0.25,discount=0.99",
        "smc,terminated=drop",
        "cem,terminated=drop",
        "none,proposal_mode=mean",
    ):
        spec = PlannerSpec.parse(text)
        assert PlannerSpec.parse(str(spec).partition(":")[2]) == spec
        for item in text.split(",")[1:]:
            key, _, value = item.partition("=")
            assert f"{key}=" in str(spec) and getattr(spec.config, key) == type(
                getattr(spec.config, key)
            )(value)
    assert "mppi_noise" not in str(
        PlannerSpec.parse("smc,mppi_noise=0.2")
    )  # not SMC's: not in its string
    for text, message in [
        ("mppi,mppi_temperature=0", "MPPI temperature must be positive"),
        ("mppi,mppi_noise=-1", "MPPI noise must be positive"),
        ("mppi,mppi_proposal=1.5", "MPPI proposal fraction must be in"),
        ("mppi,mppi_iterations=0", "mppi_iterations must be an integer of at least 1"),
        ("smc,terminated=maybe", "terminated must be keep or drop"),
        ("none,proposal_mode=median", "proposal_mode must be sample or mean"),
    ]:
        with pytest.raises(MbrlError, match=message):
            PlannerSpec.parse(text)


def _proposal_with_parents(path, parents):
    from mbrl_tools.core.artifacts import make_metadata, save_checkpoint

    save_checkpoint(
        path, make_metadata("proposal", "ant-walk-forward", {}, parents=parents), {"policy": {}}
    )
    return str(path)


def test_near_optimal_row_follows_the_lineage_to_an_agent_run(tmp_path):
    from mbrl_tools.core.artifacts import make_metadata
    from mbrl_tools.data.logs import LogWriter
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.stages.plan_eval import NO_AGENT, near_optimal

    from tests.stages.conftest import write_run

    run = write_run(tmp_path / "runs", "ant-walk-forward", "mpc-mpo-bc", 0)
    last = [
        json.loads(line)
        for line in (run / "metrics.jsonl").read_text().splitlines()
        if json.loads(line)["kind"] == "eval"
    ][-1]
    # a proposal exported by the run itself, and one trained on a log that names the run
    direct = _proposal_with_parents(
        tmp_path / "direct.pt", [{"path": str(run / "run.json"), "kind": "run"}]
    )
    spec = make_task("ant-walk-forward", episode_steps=5).spec.to_json()
    log = tmp_path / "data" / "agent.h5"
    log.parent.mkdir()
    LogWriter(
        log,
        make_metadata(
            "log",
            "ant-walk-forward",
            spec,
            parents=[{"path": str(run / "run.json")}],
            finetune_run=str(run),
        ),
    ).create()  # the header alone
    via_log = _proposal_with_parents(tmp_path / "via-log.pt", [{"path": str(log), "kind": "log"}])
    for checkpoint in (direct, via_log):
        near = near_optimal([checkpoint])
        assert near["text"] is None and len(near["agents"]) == 1
        agent = near["agents"][0]
        assert agent["run"] == str(run) and agent["env_steps"] == last["env_steps"]
        assert (
            agent["return"]["mean"] == pytest.approx(last["return_mean"]) and agent["episodes"] == 3
        )
    assert len(near_optimal([direct, via_log])["agents"]) == 1  # one run, named once
    # a model trained on both walking directions names both agents; a table keeps its task's
    other = write_run(tmp_path / "runs", "ant-walk-backward", "mpo-bc", 0)
    both = _proposal_with_parents(
        tmp_path / "both.pt",
        [{"path": str(r / "run.json"), "kind": "run"} for r in (run, other)],
    )
    assert len(near_optimal([both])["agents"]) == 2
    for task, kept in (("ant-walk-forward", run), ("ant-walk-backward", other)):
        assert [a["run"] for a in near_optimal([both], task=task)["agents"]] == [str(kept)]
    assert near_optimal([both], task="ant-gttp")["text"] == NO_AGENT
    orphan = _proposal_with_parents(
        tmp_path / "orphan.pt", [{"path": str(tmp_path / "gone.h5"), "kind": "log"}]
    )
    assert near_optimal([orphan])["text"] == NO_AGENT


def test_near_optimal_agent_runs_the_rows_episodes_with_its_policy(tmp_path, mbrl):
    """The agent's own evaluations use its episode length and seeds; plan-eval also runs the
    policy that made its last evaluation (its snapshot at that env step, acting with the mean as
    evaluations do) on the table's episodes, equal to running that policy there directly, and
    the table, the bars and the report show that number. Without a snapshot or policy.pt the
    row is the last evaluation, as before."""
    from mbrl_tools.runners.episode import EpisodeJob, run_episode
    from mbrl_tools.stages.plan_eval import evaluate, to_markdown
    from mbrl_tools.stages.plots.bars import _bars

    run = tmp_path / "agent"
    code, _, err = mbrl(
        "finetune", "--task", "point-mass-reach", "--variant", "mpo", "--steps", "200",
        "--eval-every", "100", "--eval-episodes", "1", "--snapshot-every", "100",
        "--critic-hidden", "16,16", "--policy-hidden", "16,16", "--batch-size", "8",
        "--sequence-length", "3", "--min-replay", "50", "--seed", "2", "--out", run,
    )  # fmt: skip
    assert code == 0, err
    lineage = [_proposal_with_parents(tmp_path / "p.pt", [{"path": str(run / "run.json")}])]
    rows = sweep_rows(PlannerSpec(), {"planner": ["none"]})
    announced, seen = [], []  # the progress callbacks: the agent's episodes counted and followed
    doc = evaluate(
        "point-mass-reach",
        rows,
        3,
        seed=5,
        lineage=lineage,
        task_config={"episode_steps": 20},
        on_episode=lambda r, episode: seen.append((r, episode.episode_return)),
        on_agent_episodes=announced.append,
    )
    assert announced == [3] and [r for r, _ in seen] == [0, 0, 0, None, None, None]
    (agent,) = doc["near_optimal"]["agents"]
    snapshot = run / "snapshots" / "policy-00000200.pt"
    assert agent["env_steps"] == 200 and agent["policy"] == str(snapshot)
    here = agent["these_episodes"]
    direct = [
        run_episode(EpisodeJob("point-mass-reach", {"episode_steps": 20}, f"run:{snapshot}", 5, i))
        for i in range(3)
    ]
    assert [rec["return"] for rec in here["per_episode"]] == [e.episode_return for e in direct]
    assert sorted(ret for r, ret in seen if r is None) == sorted(e.episode_return for e in direct)
    assert here["episodes"] == 3 and here["length"]["mean"] == 20
    assert here["return"]["mean"] == pytest.approx(np.mean([e.episode_return for e in direct]))
    line = next(x for x in to_markdown(doc).splitlines() if x.startswith("| near-optimal"))
    assert "its policy at 200 env steps on these episodes" in line
    assert f"| {here['return']['mean']:.1f} ± {here['return']['stderr']:.1f} | 20 ± 0 |" in line
    assert _bars(doc)[0]["return"] == here["return"]
    # no policy kept: the agent's own last evaluation, on its own episodes
    for path in [*(run / "snapshots").iterdir(), run / "policy.pt"]:
        path.unlink()
    doc = evaluate("point-mass-reach", rows, 1, lineage=lineage, task_config={"episode_steps": 20})
    (agent,) = doc["near_optimal"]["agents"]
    assert agent["policy"] is None and "these_episodes" not in agent
    assert _bars(doc)[0]["return"] == agent["return"]


def test_near_optimal_reads_the_agent_metrics_as_every_reader_does(tmp_path):
    """The agent's metrics.jsonl is read by `runs.metrics.read_metrics`: a half-written last line
    (a run still writing) is skipped, a bad line before it is refused in one line naming it, and
    `evaluate` refuses that before the first episode instead of after the last."""
    from mbrl_tools.agents.policy_specs import PlannerSpec
    from mbrl_tools.core.errors import MbrlError
    from mbrl_tools.stages.plan_eval import evaluate, near_optimal

    from tests.stages.conftest import write_run

    run = write_run(tmp_path / "runs", "ant-walk-forward", "mpc-mpo-bc", 0)
    checkpoint = _proposal_with_parents(
        tmp_path / "p.pt", [{"path": str(run / "run.json"), "kind": "run"}]
    )
    metrics = run / "metrics.jsonl"
    (agent,) = near_optimal([checkpoint])["agents"]
    metrics.write_text(metrics.read_text() + '{"kind": "eval", "env_steps": 99999, "return_mean"')
    assert near_optimal([checkpoint])["agents"] == [agent]
    first, *rest = metrics.read_text().splitlines(keepends=True)
    metrics.write_text(first + "{not json\n" + "".join(rest))
    with pytest.raises(MbrlError, match=r"metrics\.jsonl:2: not a JSON object"):
        near_optimal([checkpoint])
    episodes = []
    with pytest.raises(MbrlError, match=r"metrics\.jsonl:2: not a JSON object"):
        evaluate(
            "point-mass-reach",
            sweep_rows(PlannerSpec(), {"planner": ["none"]}),
            1,
            lineage=[checkpoint],
            on_episode=lambda row, episode: episodes.append(episode),
        )
    assert episodes == []


def test_markdown_states_the_budget_episode_length_and_near_optimal_row():
    from mbrl_tools.stages.plan_eval import NO_AGENT, to_markdown

    from tests.stages.conftest import plan_eval_doc

    doc = plan_eval_doc()
    doc.update(
        episode_steps=40,
        budget={
            "name": "cheap",
            "samples": [250],
            "horizon": [10],
            "temperature": [0.1],
            "gaussian_std": [1.0],
            "overridden": [],
        },
        near_optimal={"agents": [], "text": NO_AGENT},
    )
    text = to_markdown(doc)
    assert text.splitlines()[0] == (
        "**ant-walk-forward**: mean ± standard error over 3 episodes per row of at most 40 "
        "steps; budget cheap (S 250, H 10, τ 0.1, Gaussian std 1)"
    )
    assert "| near-optimal | n/a (no agent run in lineage) | - | - | - |" in text
    doc["near_optimal"] = {
        "agents": [
            {
                "run": "runs/a",
                "env_steps": 1000,
                "episode_steps": 1000,
                "episodes": 5,
                "return": {"mean": 1500.0, "stderr": 12.0},
            }
        ],
        "text": None,
    }
    assert (
        "| near-optimal | agent runs/a, last evaluation at 1000 env steps | 1500.0 ± 12.0 | 1000 | - |"
        in to_markdown(doc)
    )


def test_plan_eval_paper_budget_table_records_budget_and_best_per_row(tmp_path, mbrl):
    """--budget paper inside --table: the τ and std sweeps run (S and H overridden to stay tiny)."""
    out = tmp_path / "table"
    model = without_lineage("checkpoints/ant-walk/model.pt", "dynamics-model", tmp_path / "m.pt")
    proposal = without_lineage(
        "checkpoints/ant-walk/proposal-forward.pt", "proposal", tmp_path / "p.pt"
    )
    code, stdout, err = mbrl(
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--table",
        "--budget",
        "paper",
        "--model",
        model,
        "--proposal",
        proposal,
        "--samples",
        "4",
        "--horizon",
        "2",
        "--gaussian-std",
        "0.5,2",
        "--table-planners",
        "smc",
        "--episodes",
        "1",
        "--episode-steps",
        "2",
        "--out",
        out,
    )
    assert code == 0, err
    results = json.loads((out / "results.json").read_text())
    assert results["budget"] == {
        "name": "paper",
        "samples": [4],
        "horizon": [2],
        "temperature": [0.001, 0.01, 0.1],
        "gaussian_std": [0.5, 2.0],
        "overridden": ["samples", "horizon", "gaussian_std"],
    }
    assert (
        results["episode_steps"] == 2
        and results["near_optimal"]["text"] == "n/a (no agent run in lineage)"
    )
    labels = [r["label"] for r in results["rows"]]
    assert labels.count("ground truth + SMC, Gaussian proposal") == 6 and len(labels) == 21
    assert {r["temperature"] for r in results["rows"] if r["planner"] == "smc"} == {
        0.001,
        0.01,
        0.1,
    }
    best = [r for r in results["rows"] if r["best_of_label"]]
    assert sorted(r["label"] for r in best) == sorted(set(labels))  # one winner per row label
    markdown = (out / "results.md").read_text()
    assert (
        markdown.count(
            "budget paper (S 4, H 2, τ 0.001/0.01/0.1, Gaussian std 0.5/2; overridden: samples, "
            "horizon, gaussian_std)"
        )
        == 2
    )  # the full table and the best-per-row table
    assert markdown.count("| near-optimal | n/a (no agent run in lineage) |") == 2
    assert markdown in stdout


def test_plan_eval_mppi_and_the_open_choices_reach_the_rows(tmp_path, mbrl):
    out = tmp_path / "r.json"
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--planner",
        "mppi,smc,none",
        "--episodes",
        "1",
        "--episode-steps",
        "3",
        "--samples",
        "8",
        "--horizon",
        "3",
        "--mppi-noise",
        "0.3",
        "--mppi-temperature",
        "0.5,2",
        "--terminated",
        "drop",
        "--proposal-mode",
        "mean",
        "--ground-truth-reward",
        "planner",
        "--out",
        out,
    )
    assert code == 0, err
    results = json.loads(out.read_text())
    assert results["budget"]["name"] == "cheap" and results["budget"]["overridden"] == [
        "samples",
        "horizon",
    ]
    rows = {r["policy_spec"]: r for r in results["rows"]}
    mppi = [r for r in results["rows"] if r["planner"] == "mppi"]
    assert sorted(r["mppi_temperature"] for r in mppi) == [0.5, 2.0] and all(
        r["mppi_noise"] == 0.3 for r in mppi
    )
    for spec, row in rows.items():
        if row["planner"] == "none":
            assert "proposal_mode=mean" in spec and row["proposal_mode"] == "mean"
            assert all(r["return"] == row["per_episode"][0]["return"] for r in row["per_episode"])
        else:
            assert "terminated=drop" in spec and "reward=planner" in spec, spec
            assert np.isfinite(row["return"]["mean"]) and row["nonfinite_particles"] == 0
    markdown = out.with_suffix(".md").read_text()
    assert "λ=0.5 σ=0.3 I=1 proposal share=0.1 fallen dropped std=1 planner reward" in markdown
    assert "| Gaussian proposal alone | proposal mean std=1 |" in markdown


def test_a_non_finite_return_gives_no_mean_ranks_last_and_is_warned_under_the_table():
    """NaN never passes silently: no mean is made of it, a row without one is never the best,
    and results.md names it (results.json, where NaN is written as null, agrees)."""
    from mbrl_tools.stages.plan_eval.evaluate import _stats, mark_best
    from mbrl_tools.stages.plan_eval.markdown import results_markdown

    bad = _stats([float("nan"), 1.0])
    assert bad == {"mean": None, "stderr": None, "nonfinite": 1}
    assert _stats([1.0, 3.0]) == {"mean": 2.0, "stderr": 1.0}
    assert _stats([float("inf")])["nonfinite"] == 1
    rows = [
        {**row.describe(), "episodes": 2, "return": ret}
        for row, ret in zip(
            sweep_rows(PlannerSpec(), {"planner": ["smc"], "horizon": [5, 10]}),
            (bad, _stats([-5.0, -6.0])),
        )
    ]
    for row in rows:
        row |= {"length": _stats([2, 2]), "planning_ms_per_action": _stats([1.0, 1.0])}
    assert mark_best(rows) == 1  # the finite row, below zero, beats the row with no mean
    assert [r["best_of_label"] for r in rows] == [False, True]
    doc = {"task": "t", "episodes_per_row": 2, "episode_steps": 2, "rows": rows, "best_row": 1}
    text = results_markdown(doc)
    assert "| not finite (1 episodes) |" in text
    assert "**Warning**: returns that are not finite (NaN or inf)" in text
    assert (
        "- ground truth + SMC, Gaussian proposal (S=" in text and "1 of 2 episode returns" in text
    )


def _learned_row(model: str, label: str = "learned model + SMC, pre-trained proposal") -> dict:
    from tests.stages.conftest import plan_eval_doc

    row = dict(plan_eval_doc()["rows"][1], label=label, model=model, proposal="p.pt")
    return row


def test_markdown_names_the_learned_model_only_where_rows_use_several():
    from mbrl_tools.stages.plan_eval import to_markdown

    from tests.stages.conftest import plan_eval_doc

    one = plan_eval_doc()
    one["rows"].append(_learned_row("runs/a/model.pt"))
    assert "model=" not in to_markdown(one)

    two = plan_eval_doc()
    two["rows"] += [_learned_row("runs/a/member.pt"), _learned_row("runs/b/ensemble.pt")]
    lines = to_markdown(two).splitlines()
    assert any("| model=member.pt S=50 H=5" in line for line in lines)
    assert any("| model=ensemble.pt S=50 H=5" in line for line in lines)
    # the simulator and proposal-alone rows name no model
    assert sum("model=" in line for line in lines) == 2

    same_name = plan_eval_doc()
    same_name["rows"] += [_learned_row("runs/a/model.pt"), _learned_row("runs/b/model.pt")]
    text = to_markdown(same_name)
    assert "model=runs/a/model.pt" in text and "model=runs/b/model.pt" in text
