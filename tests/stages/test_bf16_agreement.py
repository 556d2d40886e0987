"""The evidence issue 25 asks for before `--precision auto` (bf16 where it measured faster) becomes the
default: plan-eval's learned-model rows in bf16 agree with the same rows in fp32, on the same episode
seeds, within their standard errors.

The shipped Ant model and forward proposal (checkpoints/ant-walk) plan `ant-walk-forward` with SMC
(and, in the slow test, CEM and the Gaussian proposal too) at the cheap budget (S 250, H 10). bf16
rounding makes the two runs' trajectories part after a few steps, so the rows are two samples of one
return distribution: |mean_bf16 - mean_fp32| must stay within K combined standard errors
(sqrt(se_fp32^2 + se_bf16^2)). Where the CPU has no native bf16 (emulated: tens of times slower) the
tests skip: what they check is numerics, and elsewhere `auto` picks fp32 anyway.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "checkpoints/ant-walk/model.pt"
PROPOSAL = ROOT / "checkpoints/ant-walk/proposal-forward.pt"
K = 3.0  # combined standard errors allowed (two independent samples: ~0.3 % false alarms at 3)


def _native_bf16() -> bool:
    from mbrl_tools.core.precision import cpu_has_native_bf16

    return cpu_has_native_bf16()


needs_native_bf16 = pytest.mark.skipif(
    not _native_bf16(), reason="bf16 is emulated on this CPU (auto picks fp32)"
)


def _rows(mbrl, out: Path, precision: str, *args: str) -> dict[str, dict]:
    """plan-eval's rows at `precision`, by label."""
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--model",
        str(MODEL),
        "--precision",
        precision,
        "--budget",
        "cheap",
        "--out",
        str(out / precision),
        *args,
    )
    assert code == 0, err
    rows = json.loads((out / precision / "results.json").read_text())["rows"]
    return {row["label"]: row for row in rows}


def agreement(fp32: dict[str, dict], bf16: dict[str, dict]) -> dict[str, dict[str, float]]:
    """Per row: the two means, their standard errors, the difference in combined standard errors, and the
    planning ms per action of each (bf16's speed-up)."""
    assert fp32.keys() == bf16.keys()
    table = {}
    for label, row in fp32.items():
        other = bf16[label]
        assert [e["seed"] for e in row["per_episode"]] == [e["seed"] for e in other["per_episode"]]
        se = math.hypot(row["return"]["stderr"], other["return"]["stderr"])
        table[label] = {
            "fp32": row["return"]["mean"],
            "fp32_se": row["return"]["stderr"],
            "bf16": other["return"]["mean"],
            "bf16_se": other["return"]["stderr"],
            "diff_in_se": (other["return"]["mean"] - row["return"]["mean"]) / se,
            "fp32_ms": row["planning_ms_per_action"]["mean"],
            "bf16_ms": other["planning_ms_per_action"]["mean"],
        }
    return table


def _report(table: dict[str, dict[str, float]]) -> None:
    for label, r in table.items():
        print(
            f"{label}: fp32 {r['fp32']:.2f} ± {r['fp32_se']:.2f}, bf16 {r['bf16']:.2f} ± {r['bf16_se']:.2f}, "
            f"diff {r['diff_in_se']:+.2f} s.e.; ms/action fp32 {r['fp32_ms']:.1f}, bf16 {r['bf16_ms']:.1f}"
        )


@needs_native_bf16
def test_bf16_smc_rows_agree_with_fp32_small(mbrl, tmp_path):
    """Fast: learned-model SMC with the proposal, 4 episodes of 25 steps."""
    args = (
        "--planner",
        "smc",
        "--proposal",
        str(PROPOSAL),
        "--episodes",
        "4",
        "--episode-steps",
        "25",
        "--workers",
        "1",
        "--seed",
        "3",
    )
    table = agreement(_rows(mbrl, tmp_path, "fp32", *args), _rows(mbrl, tmp_path, "bf16", *args))
    _report(table)
    for label, r in table.items():
        assert abs(r["diff_in_se"]) <= K, (label, r)


@pytest.mark.slow
@needs_native_bf16
def test_bf16_learned_model_rows_agree_with_fp32(mbrl, tmp_path):
    """The learned-model rows of Table 1's shape: SMC and CEM, each with the Gaussian and the pre-trained
    proposal, 10 episodes of 30 steps (about 150 s of CPU)."""
    args = (
        "--planner",
        "smc,cem",
        "--proposal",
        f"gaussian:1.0,{PROPOSAL}",
        "--episodes",
        "10",
        "--episode-steps",
        "30",
        "--workers",
        "2",
    )
    table = agreement(_rows(mbrl, tmp_path, "fp32", *args), _rows(mbrl, tmp_path, "bf16", *args))
    _report(table)
    (tmp_path / "agreement.json").write_text(json.dumps(table, indent=1))
    for label, r in table.items():
        assert abs(r["diff_in_se"]) <= K, (label, r)


TRAIN = (
    "--hidden",
    "64,64",
    "--batch-size",
    "32",
    "--seq-len",
    "5",
    "--steps",
    "300",
    "--eval-every",
    "100",
    "--lr",
    "1e-3",
    "--validation-fraction",
    "0.25",
    "--device",
    "cpu",
)
HORIZONS = (1, 5, 10)


@pytest.fixture(scope="module")
def ant_logs(tmp_path_factory):
    """Gaussian-policy Ant logs: 8 training episodes and 4 held-out ones (another seed), 50 steps each."""
    from mbrl_tools.stages.collect import collect

    folder = tmp_path_factory.mktemp("bf16-logs")
    collect(
        "ant-walk-forward",
        "gaussian:1.0",
        8,
        folder / "train.h5",
        seed=0,
        task_config={"episode_steps": 50},
    )
    collect(
        "ant-walk-forward",
        "gaussian:1.0",
        4,
        folder / "held.h5",
        seed=1,
        task_config={"episode_steps": 50},
    )
    return folder / "train.h5", folder / "held.h5"


def model_errors(mbrl, logs, out: Path, precision: str, seed: int) -> dict[int, float]:
    """Held-out open-loop normalised MSE at HORIZONS of a model trained at `precision` (evaluated in fp32)."""
    from mbrl_tools.stages.model_eval import model_eval

    path = out / f"{precision}-{seed}.pt"
    code, _, err = mbrl(
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        str(logs[0]),
        "--out",
        str(path),
        "--precision",
        precision,
        "--seed",
        str(seed),
        *TRAIN,
    )
    assert code == 0, err
    nmse = next(
        iter(
            model_eval(path, [logs[1]], horizon=max(HORIZONS), baseline_steps=0)["models"].values()
        )
    )["nmse"]
    return {h: nmse[h - 1] for h in HORIZONS}


@pytest.mark.slow
@needs_native_bf16
def test_bf16_trained_models_agree_with_fp32(mbrl, ant_logs, tmp_path):
    """train-model in bf16 (autocast) against fp32, 3 seeds each (seed = init, split and batches, paired):
    the held-out errors at horizons 1/5/10 agree within K combined standard errors over seeds (about 25 s
    of CPU: 6 small models of 300 steps)."""
    seeds = (0, 1, 2)
    runs = {
        p: [model_errors(mbrl, ant_logs, tmp_path, p, s) for s in seeds] for p in ("fp32", "bf16")
    }
    for h in HORIZONS:
        values = {p: [run[h] for run in runs[p]] for p in runs}
        mean = {p: sum(v) / len(v) for p, v in values.items()}
        se = {
            p: (sum((x - mean[p]) ** 2 for x in v) / (len(v) - 1) / len(v)) ** 0.5
            for p, v in values.items()
        }
        diff_in_se = (mean["bf16"] - mean["fp32"]) / math.hypot(se["fp32"], se["bf16"])
        print(
            f"h {h}: nmse fp32 {mean['fp32']:.4f} ± {se['fp32']:.4f}, bf16 {mean['bf16']:.4f} ± {se['bf16']:.4f}, "
            f"diff {diff_in_se:+.2f} s.e.; per seed fp32 {values['fp32']}, bf16 {values['bf16']}"
        )
        assert abs(diff_in_se) <= K, (h, values)
