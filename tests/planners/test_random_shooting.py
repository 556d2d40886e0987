"""Random shooting: it acts with the first action of the best sampled rollout, and it is
listed wherever planners are (spec strings, --help, plan-eval rows and tables).

The point-mass battery of `test_planners.py` (goal, closed loop, NaN particles, fallback,
determinism, fallen particles) runs it too."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.planners.random_shooting import RandomShootingConfig, RandomShootingPlanner
from test_planners import PROPOSAL, PointMass, RecordingPointMass, obs


@pytest.mark.parametrize("discount", [1.0, 0.8])
def test_acts_with_the_first_action_of_the_rollout_with_the_highest_model_return(discount):
    model = RecordingPointMass(goal=0.5)
    planner = RandomShootingPlanner(
        PROPOSAL, RandomShootingConfig(samples=64, horizon=5, discount=discount)
    )
    action, info = planner.act(model, None, obs(0.0, 0.0), 11)
    assert model.calls == 5  # one batched model call per horizon step
    rewards = torch.stack(model.rewards, 1).double()  # [S, H]
    returns = (rewards * discount ** torch.arange(5, dtype=torch.float64)).sum(1)
    best = int(torch.argmax(returns))
    assert action[0] == pytest.approx(float(model.actions[0][best, 0]))
    assert info["best_return"] == pytest.approx(float(returns[best]))
    assert info["nonfinite"] == 0 and not info["fallback"]
    # the S first actions were drawn from the proposal (std 1, clipped): spread, and the best is one of them
    assert (
        float(model.actions[0].std()) > 0.3 and float(action[0]) in model.actions[0][:, 0].tolist()
    )


def test_the_terminal_value_counts():
    # a value that rewards ending far on the negative side overrides the reward's goal at +1
    planner = RandomShootingPlanner(
        PROPOSAL,
        RandomShootingConfig(samples=200, horizon=5),
        value=lambda o: -100.0 * o["position"][:, 0],
    )
    actions = [planner.act(PointMass(1.0), None, obs(0.0, 0.0), s)[0][0] for s in range(3)]
    assert np.mean(actions) < -0.5


def test_its_config_has_only_the_shared_parameters_and_refuses_bad_ones():
    from mbrl_tools.core.errors import MbrlError

    assert RandomShootingConfig().keys() == ["samples", "horizon"]
    assert PlannerConfig("random-shooting", samples=8, horizon=3, discount=0.9).keys() == [
        "samples",
        "horizon",
        "discount",
    ]
    for bad, message in (
        ({"samples": 0}, "samples must be an integer of at least 1"),
        ({"discount": 1.5}, "discount must be in"),
        ({"terminated": "never"}, "keep or drop"),
    ):
        with pytest.raises(MbrlError, match=message):
            RandomShootingConfig(**bad)


def test_fused_learned_model_step_gives_the_unfused_plan():
    """On a learned model's fused step (planners/fused.py) random shooting draws the same numbers."""
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.models.fused_step import FusedStep
    from mbrl_tools.models.learned import LearnedModel
    from mbrl_tools.policies.bc_learner import load_proposal
    from trajectories import walking_like_start

    task = make_task("ant-walk-forward")
    _, timestep = walking_like_start(task)
    proposal = load_proposal("checkpoints/ant-walk/proposal-forward.pt", task.spec, "cpu")[0].eval()
    exact = LearnedModel("checkpoints/ant-walk/model.pt", task.spec)
    fused = LearnedModel("checkpoints/ant-walk/model.pt", task.spec)
    fused._fused = FusedStep(fused.net, fused.reward_fn, "fp32")
    config = RandomShootingConfig(samples=32, horizon=4)
    for seed in range(2):
        a, info = RandomShootingPlanner(proposal, config).act(
            fused, None, timestep.observation, seed
        )
        b, ref = RandomShootingPlanner(proposal, config).act(
            exact, None, timestep.observation, seed
        )
        assert info["fused"] and "fused" not in ref
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4)
        assert info["best_return"] == pytest.approx(ref["best_return"], abs=1e-3)


def test_spec_strings_carry_it():
    from mbrl_tools.agents.policy_specs import PlannerPolicy, PlannerSpec
    from mbrl_tools.envs.registry import make_task

    spec = PlannerSpec.parse(
        "random-shooting,model=ground-truth,proposal=gaussian:0.5,samples=12,horizon=3"
    )
    assert str(spec) == (
        "planner:random-shooting,model=ground-truth,proposal=gaussian:0.5,reward=task,samples=12,"
        "horizon=3"
    )
    assert PlannerSpec.parse(str(spec).partition(":")[2]) == spec and spec.uses_model
    policy = PlannerPolicy(make_task("point-mass-reach", episode_steps=5), spec)
    assert isinstance(policy.planner, RandomShootingPlanner) and policy.planner.config.samples == 12


# -- the command line lists it and plan-eval runs it ------------------------------------------


def test_help_lists_it(mbrl):
    for command in ("plan-eval", "finetune"):
        code, out, _ = mbrl(command, "--help")
        assert code == 0 and "random-shooting" in " ".join(out.split()).replace("│", ""), command


def test_plan_eval_rows_and_tables_name_it(mbrl, tmp_path):
    code, out, err = mbrl(
        "plan-eval",
        "--task",
        "point-mass-reach",
        "--planner",
        "random-shooting,smc",
        "--episodes",
        "2",
        "--episode-steps",
        "10",
        "--samples",
        "16",
        "--horizon",
        "3",
        "--seed",
        "2",
        "--discount",
        "0.9",
        "--out",
        tmp_path,
    )
    assert code == 0, err
    results = json.loads((tmp_path / "results.json").read_text())
    rows = {r["label"]: r for r in results["rows"]}
    row = rows["ground truth + random shooting, Gaussian proposal"]
    assert row["planner"] == "random-shooting" and row["episodes"] == 2 and row["samples"] == 16
    assert (
        row["policy_spec"].startswith("planner:random-shooting,")
        and "discount=0.9" in row["policy_spec"]
    )
    table = (tmp_path / "results.md").read_text()
    line = next(
        t
        for t in table.splitlines()
        if t.startswith("| ground truth + random shooting, Gaussian proposal")
    )
    assert line.split(" | ")[1] == "S=16 H=3 γ=0.9 std=1", line  # the parameters with their symbols
    # on the point mass (a known optimum) the best of 16 rollouts beats the Gaussian proposal's draws
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "point-mass-reach",
        "--planner",
        "none",
        "--episodes",
        "2",
        "--episode-steps",
        "10",
        "--seed",
        "2",
        "--out",
        tmp_path / "alone",
    )
    alone = json.loads((tmp_path / "alone" / "results.json").read_text())["rows"][0]
    assert code == 0 and row["return"]["mean"] > alone["return"]["mean"], (
        row["return"],
        alone["return"],
    )


def test_table_planners_accept_it():
    from mbrl_tools.agents.policy_specs import PlannerSpec
    from mbrl_tools.stages.plan_eval import MODEL_PLANNERS, table_rows

    assert "random-shooting" in MODEL_PLANNERS and "none" not in MODEL_PLANNERS
    rows = table_rows(
        PlannerSpec(), "model.pt", "proposal.pt", "gaussian:1", planners=["random-shooting"]
    )
    assert {r.label for r in rows} >= {
        "learned model + random shooting, pre-trained proposal",
        "ground truth + random shooting, Gaussian proposal",
    }
