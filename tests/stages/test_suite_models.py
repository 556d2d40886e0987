"""The Control Suite on the learned-model paths: train-model, model-eval, learned-model
plan-eval and an mpc-mpo-bc run on walker-walk, and `mbrl tasks` saying what each task has."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def walker_log(tmp_path_factory):
    from cli.main import main

    out = tmp_path_factory.mktemp("suite") / "walker.h5"
    assert (
        main(
            [
                "collect",
                "--task",
                "walker-walk",
                "--policy",
                "gaussian:0.5",
                "--episodes",
                "4",
                "--episode-steps",
                "40",
                "--seed",
                "3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def test_walker_model_trains_and_plans(tmp_path, mbrl, walker_log):
    model = tmp_path / "walker-model.pt"
    code, _, err = mbrl(
        "train-model",
        "--task",
        "walker-walk",
        "--data",
        walker_log,
        "--steps",
        "30",
        "--hidden",
        "32,32",
        "--out",
        model,
    )
    assert code == 0, err
    code, out, err = mbrl("model-eval", "--model", model, "--data", walker_log, "--json")
    assert code == 0, err
    # a model without the joint-angle equation: one rate per group, integrated as is
    from mbrl_tools.models.loading import load_model

    net = load_model(model)[0]
    assert net.q_index.numel() == 0 and net.qd_index.numel() == 0
    obs, act = torch.randn(5, net.layout.size), torch.rand(5, 6) * 2 - 1
    rate, _ = net.rate_distribution(obs, act)
    expected = obs + (rate * net.output_std + net.output_mean) * net.dt
    torch.testing.assert_close(net.integrate(obs, rate), expected)
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "walker-walk",
        "--planner",
        "smc",
        "--model",
        model,
        "--proposal",
        "gaussian:0.5",
        "--episodes",
        "1",
        "--episode-steps",
        "5",
        "--samples",
        "8",
        "--horizon",
        "3",
        "--out",
        tmp_path / "pe",
    )
    assert (
        code == 2 and "use reward=planner" in err
    )  # walker-walk's reward needs the centre of mass
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "walker-walk",
        "--planner",
        "smc",
        "--model",
        model,
        "--proposal",
        "gaussian:0.5",
        "--episodes",
        "1",
        "--episode-steps",
        "5",
        "--samples",
        "8",
        "--horizon",
        "3",
        "--reward",
        "planner",
        "--out",
        tmp_path / "pe",
    )
    assert code == 0, err
    rows = json.loads((tmp_path / "pe" / "results.json").read_text())["rows"]
    assert len(rows) == 1 and np.isfinite(rows[0]["return"]["mean"])


def test_walker_mpc_run(tmp_path, mbrl):
    out = tmp_path / "run"
    code, _, err = mbrl(
        "finetune",
        "--task",
        "walker-walk",
        "--variant",
        "mpc-mpo-bc",
        "--steps",
        "120",
        "--episode-steps",
        "40",
        "--min-replay",
        "60",
        "--batch-size",
        "8",
        "--sequence-length",
        "4",
        "--steps-per-update",
        "4",
        "--critic-hidden",
        "16,16",
        "--policy-hidden",
        "16,16",
        "--model-hidden",
        "16,16",
        "--planner-samples",
        "8",
        "--planner-horizon",
        "3",
        "--eval-every",
        "120",
        "--eval-episodes",
        "1",
        "--metrics-every",
        "5",
        "--out",
        out,
    )
    assert code == 0, err
    assert (out / "model.pt").is_file()
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert any(r["kind"] == "learner" and np.isfinite(r.get("model_loss", np.nan)) for r in lines)


def test_tasks_says_which_model_and_reward(mbrl):
    code, out, _ = mbrl("tasks", "--json")
    assert code == 0
    tasks = {t["name"]: t for t in json.loads(out)["tasks"]}
    assert {
        n: tasks[n]["learned_model"]
        for n in ("ant-walk-forward", "ant-gttp", "walker-walk", "humanoid-run")
    } == {
        "ant-walk-forward": "structured",
        "ant-gttp": "structured + kinematics",
        "walker-walk": "plain per-group",
        "humanoid-run": "plain per-group",
    }
    assert {
        n: tasks[n]["learned_model_reward"]
        for n in ("ant-walk-forward", "ant-gttp", "walker-stand", "walker-walk")
    } == {
        "ant-walk-forward": "task",
        "ant-gttp": "stand-in",
        "walker-stand": "task",
        "walker-walk": "stand-in",
    }
    assert all(t["learned_model_paths"] for t in tasks.values())


def test_tasks_table_fits_80_columns(mbrl, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    code, out, _ = mbrl("tasks")
    assert code == 0
    assert max(len(line) for line in out.splitlines()) <= 80
    rows = [
        line.split()[0]
        for line in out.splitlines()
        if line.strip().startswith(("ant-", "walker-", "humanoid-"))
    ]
    assert "ant-walk-backward" in rows and "humanoid-stand" in rows  # names whole, one line each
    assert len(out.splitlines()) < 30
