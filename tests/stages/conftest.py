"""Synthetic artifacts for the picture stages: run directories, plan-eval and model-eval files."""

import json
from pathlib import Path

import numpy as np
import pytest


def write_run(
    root: Path,
    task: str,
    variant: str,
    seed: int,
    *,
    episodes: int = 30,
    evals: int = 6,
    episode_steps: int = 100,
    slope: float = 0.05,
    extra_lines: list[str] = (),
) -> Path:
    """A finetune-like run directory in the metrics.jsonl / run.json format of PLAN.md."""
    run = root / f"{task}-{variant}-{seed}"
    run.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    lines = []
    for i in range(episodes):
        steps = (i + 1) * episode_steps
        lines.append(
            {
                "kind": "episode",
                "env_steps": steps,
                "learner_steps": steps // 8,
                "return": slope * steps + rng.normal(),
                "length": episode_steps,
                "wall_time": float(i),
            }
        )
        lines.append(
            {
                "kind": "learner",
                "learner_steps": steps // 8,
                "env_steps": steps,
                "critic_loss": 1.0 / (i + 1),
            }
        )
        if (i + 1) % (episodes // evals) == 0:
            returns = list(0.8 * slope * steps + rng.normal(size=3))
            lines.append(
                {
                    "kind": "eval",
                    "env_steps": steps,
                    "learner_steps": steps // 8,
                    "return_mean": float(np.mean(returns)),
                    "return_stderr": float(np.std(returns) / 3**0.5),
                    "returns": returns,
                    "wall_time": float(i),
                }
            )
    text = (
        "\n".join(json.dumps(line) for line in lines)
        + "\n"
        + "".join(x + "\n" for x in extra_lines)
    )
    (run / "metrics.jsonl").write_text(text)
    (run / "run.json").write_text(
        json.dumps(
            {
                "kind": "run",
                "task": task,
                "variant": variant,
                "seed": seed,
                "config": {},
                "parents": [],
                "command": f"mbrl finetune --seed {seed}",
                "created": "2026-01-01T00:00:00+00:00",
            }
        )
    )
    return run


@pytest.fixture
def runs(tmp_path):
    """2 tasks x 2 variants x 2 seeds."""
    out = []
    for task in ("ant-walk-forward", "op3-walk-forward"):
        for variant, slope in (("mpo", 0.03), ("mpc-mpo-bc", 0.06)):
            for seed in (0, 1):
                out.append(write_run(tmp_path / "runs", task, variant, seed, slope=slope))
    return out


def plan_eval_doc(task: str = "ant-walk-forward") -> dict:
    rows = []
    for i, (label, proposal) in enumerate(
        [
            ("Gaussian proposal alone", "gaussian:1.0"),
            ("ground truth + SMC, Gaussian proposal", "gaussian:1.0"),
            ("pre-trained proposal alone", "p.pt"),
        ]
    ):
        planner = "none" if "alone" in label else "smc"
        rows.append(
            {
                "label": label,
                "policy_spec": f"planner:{planner}",
                "planner": planner,
                "model": "ground-truth",
                "proposal": proposal,
                "samples": 50,
                "horizon": 5,
                "temperature": 0.1,
                "episodes": 3,
                "return": {"mean": 5.0 * i - 1, "stderr": 0.5},
                "length": {"mean": 40.0, "stderr": 0.0},
                "planning_ms_per_action": {"mean": 1.0, "stderr": 0.1},
                "best_of_label": True,
                "per_episode": [],
            }
        )
    return {
        "task": task,
        "task_spec": {},
        "episodes_per_row": 3,
        "seed": 0,
        "rows": rows,
        "best_row": 1,
        "metadata": {
            "kind": "plan-eval results",
            "parents": [],
            "command": "mbrl plan-eval --task " + task,
        },
    }


@pytest.fixture
def results_file(tmp_path):
    path = tmp_path / "results.json"
    path.write_text(json.dumps(plan_eval_doc()))
    return path


@pytest.fixture
def model_eval_file(tmp_path):
    h = 12
    models = {
        name: {
            "nmse": list(np.linspace(0.01, 1, h) * k),
            "nmse_proprio": list(np.linspace(0.01, 1, h) * k),
            "nmse_task": list(np.linspace(0.02, 1, h) * k),
            "rmse": {},
        }
        for name, k in (("structured", 0.3), ("no-change", 1.0))
    }
    path = tmp_path / "model-eval.json"
    path.write_text(
        json.dumps(
            {
                "horizon": h,
                "windows": 10,
                "episodes": 2,
                "task": "ant-gttp",
                "groups": {},
                "models": models,
            }
        )
    )
    return path


CHEAP_BUDGET = {
    "name": "cheap",
    "samples": [250],
    "horizon": [10],
    "temperature": [0.1],
    "gaussian_std": [1.0],
    "overridden": [],
}


@pytest.fixture
def table_results_file(tmp_path):
    """A `plan-eval --table` results file: its budget and a near-optimal row from an agent run."""
    doc = plan_eval_doc()
    doc.update(
        episode_steps=40,
        budget=CHEAP_BUDGET,
        near_optimal={
            "agents": [
                {
                    "run": "runs/fwd-agent",
                    "env_steps": 50000,
                    "episode_steps": 1000,
                    "episodes": 5,
                    "return": {"mean": 12.34, "stderr": 0.56},
                }
            ],
            "text": None,
        },
    )
    path = tmp_path / "table" / "results.json"
    path.parent.mkdir()
    path.write_text(json.dumps(doc))
    return path


@pytest.fixture
def no_agent_results_file(tmp_path):
    """A `plan-eval --table` results file whose lineage has no agent run (paper budget)."""
    doc = plan_eval_doc("op3-walk-forward")
    doc.update(
        episode_steps=40,
        budget={
            "name": "paper",
            "samples": [2000],
            "horizon": [30],
            "temperature": [0.001, 0.01, 0.1],
            "gaussian_std": [0.5, 1.0, 2.0],
            "overridden": [],
        },
        near_optimal={"agents": [], "text": "n/a (no agent run in lineage)"},
    )
    path = tmp_path / "no-agent" / "results.json"
    path.parent.mkdir()
    path.write_text(json.dumps(doc))
    return path
