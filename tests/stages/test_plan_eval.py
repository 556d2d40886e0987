"""Planner behaviour policies and `mbrl plan-eval`: spec parsing, rows, results, tables."""

import json

import numpy as np
import pytest

from mbrl_tools.data.logs import LogFile
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.plan_eval import sweep_rows, table_rows
from mbrl_tools.agents.builder import PlannerSpec


def test_planner_spec_round_trip_and_errors():
    spec = PlannerSpec.parse("smc,model=ground-truth,proposal=gaussian:0.5,samples=64,horizon=4,temperature=0.01")
    cfg = spec.config
    assert (spec.planner, spec.proposal, cfg.samples, cfg.horizon, cfg.temperature) == ("smc", "gaussian:0.5", 64, 4, 0.01)
    assert PlannerSpec.parse(str(spec).partition(":")[2]) == spec
    # the default discount keeps the canonical string as it was; another one is serialised
    assert "discount" not in str(spec)
    cem = PlannerSpec.parse("cem,discount=0.9,sigma=1")
    assert cem.config.discount == 0.9 and "discount=0.9" in str(cem) and "sigma=1.0" in str(cem)
    assert PlannerSpec.parse(str(cem).partition(":")[2]) == cem
    for text, message in [("mppi", "must start with one of smc, cem, none"),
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
                          ("smc,value=critic.pt", "value function cannot be loaded from a spec")]:
        with pytest.raises(MbrlError, match=message):
            PlannerSpec.parse(text)


def test_sweeps_are_cartesian_and_proposal_rows_are_not_repeated():
    rows = sweep_rows(PlannerSpec(), {"planner": ["smc", "none"], "horizon": [5, 10], "samples": [50]})
    labels = [r.label for r in rows]
    assert labels.count("ground truth + SMC, Gaussian proposal") == 2
    assert labels.count("Gaussian proposal alone") == 1  # horizon does not change it
    with pytest.raises(MbrlError, match="cannot sweep 'depth'"):
        sweep_rows(PlannerSpec(), {"depth": [1]})


def test_table_has_the_papers_ten_rows():
    rows = table_rows(PlannerSpec(), "model.pt", "proposal.pt", "gaussian:1.0")
    assert [r.label for r in rows] == [
        "Gaussian proposal alone",
        "ground truth + CEM, Gaussian proposal", "ground truth + SMC, Gaussian proposal",
        "learned model + CEM, Gaussian proposal", "learned model + SMC, Gaussian proposal",
        "pre-trained proposal alone",
        "ground truth + CEM, pre-trained proposal", "ground truth + SMC, pre-trained proposal",
        "learned model + CEM, pre-trained proposal", "learned model + SMC, pre-trained proposal"]
    with pytest.raises(MbrlError, match="--table needs a learned --model CKPT"):
        table_rows(PlannerSpec(), "ground-truth", "proposal.pt", "gaussian:1.0")


def test_ground_truth_smc_beats_the_gaussian_proposal_and_logs_its_proposal_log_prob(tmp_path, mbrl):
    path = tmp_path / "smc.h5"
    code, _, err = mbrl("collect", "--task", "ant-walk-forward", "--episodes", "1", "--episode-steps", "25",
                        "--policy", "planner:smc,model=ground-truth,proposal=gaussian:1.0,samples=64,horizon=5",
                        "--out", path)
    assert code == 0, err
    episode = LogFile(path).episode(0)
    assert episode.info["planning_ms_per_action"] > 0 and episode.info["nonfinite_particles"] == 0
    expected = (-0.5 * episode.actions.astype(np.float64) ** 2 - 0.5 * np.log(2 * np.pi)).sum(-1)
    np.testing.assert_allclose(episode.log_probs, expected, rtol=1e-5)
    out = tmp_path / "results"
    code, stdout, err = mbrl("plan-eval", "--task", "ant-walk-forward", "--planner", "smc,none", "--episodes", "2",
                             "--episode-steps", "25", "--samples", "64", "--horizon", "5", "--workers", "2",
                             "--out", out)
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
    assert "| ground truth + SMC, Gaussian proposal **(best)** | S=64 H=5 τ=0.1 |" in markdown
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
            model, env, observation, torch.Generator().manual_seed(0))
        assert action.shape == (8,) and np.all(np.isfinite(action)) and info["nonfinite"] == 0


def test_planner_config_refuses_non_finite_numbers():
    from mbrl_tools.planners.config import PlannerConfig

    for bad in ({"temperature": float("nan")}, {"elite": float("inf")}, {"discount": float("-inf")},
                {"samples": 2.5}, {"horizon": True}):
        with pytest.raises(MbrlError):
            PlannerConfig(**bad)


def test_learned_model_refuses_task_reward_that_needs_simulator_state(tmp_path):
    from mbrl_tools.agents.builder import make_policy
    from mbrl_tools.envs.registry import make_task

    fake = tmp_path / "model.pt"
    fake.write_bytes(b"")  # refused before it is read
    with pytest.raises(MbrlError, match="reward=task: the task reward of ant-gttp needs simulator state"):
        make_policy(f"planner:smc,model={fake},reward=task", make_task("ant-gttp"))
