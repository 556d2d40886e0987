"""`finetune --snapshot-every`: small products that outlive a run directory, and the
policy's std in every evaluation record."""

import pytest
import torch

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.data.logs import LogFile
from mbrl_tools.stages.finetune import SPREAD_KEYS, read_metrics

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
    "1",
    "--metrics-every",
    "5",
    "--seed",
    "3",
]


def test_snapshots_name_their_env_step_and_log_with_collect(tmp_path, mbrl):
    run = tmp_path / "run"
    code, _, err = mbrl(
        "finetune", *TINY, "--steps", "400", "--snapshot-every", "200", "--out", run
    )
    assert code == 0, err
    names = sorted(p.name for p in (run / "snapshots").iterdir())
    assert names == ["policy-00000000.pt", "policy-00000200.pt", "policy-00000400.pt"]
    meta = load_checkpoint(run / "snapshots" / "policy-00000200.pt", "proposal")["metadata"]
    assert meta["finetune"]["env_steps"] == 200 and meta["finetune"]["learner_steps"] == 200 // 8
    # the last snapshot is the run's final policy.pt, bit for bit
    final = load_checkpoint(run / "policy.pt", "proposal")["state"]
    last = load_checkpoint(run / "snapshots" / "policy-00000400.pt", "proposal")["state"]
    assert all(torch.equal(final["policy"][k], last["policy"][k]) for k in final["policy"])
    log = tmp_path / "snap.h5"
    code, _, err = mbrl(
        "collect",
        "--task",
        "walker-walk",
        "--episode-steps",
        "20",
        "--episodes",
        "2",
        "--policy",
        f"checkpoint:{run / 'snapshots' / 'policy-00000200.pt'}",
        "--out",
        log,
    )
    assert code == 0, err
    assert len(LogFile(log)) == 2

    evals = [r for r in read_metrics(run / "metrics.jsonl") if r["kind"] == "eval"]
    assert not set(SPREAD_KEYS) & set(evals[0])  # env 0: no learner step yet
    for r in evals[1:]:
        assert set(SPREAD_KEYS) <= set(r)
        assert 0 < r["policy_std_min"] <= r["policy_std_mean"]
        # entropy of a diagonal Gaussian of 6 dims at std ~ softplus(0): 6 (log 0.69 + 1.42)
        assert r["policy_entropy"] == pytest.approx(
            6 * (0.5 * (1 + 1.8378770664) + torch.log(torch.tensor(r["policy_std_mean"])).item()),
            abs=0.3,
        )


@pytest.mark.parametrize("every", ["150", "-100"])
def test_snapshot_every_not_a_multiple_of_eval_every_is_refused(tmp_path, mbrl, every):
    code, _, err = mbrl(
        "finetune", *TINY, "--steps", "200", "--snapshot-every", every, "--out", tmp_path / "r"
    )
    assert (
        code == 2
        and err.count("\n") == 1
        and "--snapshot-every must be 0 or a positive multiple" in err
    )
    assert not (tmp_path / "r").exists()


def test_steps_below_min_replay_warns_that_nothing_will_be_learned(tmp_path, mbrl):
    code, out, err = mbrl("finetune", *TINY, "--steps", "40", "--out", tmp_path / "r")
    assert code == 0, err
    assert "warning: --steps 40 is below --min-replay 100" in err and "0 learner steps" in out
    code, _, err = mbrl("finetune", *TINY, "--steps", "100", "--out", tmp_path / "s")
    assert code == 0 and "warning" not in err
