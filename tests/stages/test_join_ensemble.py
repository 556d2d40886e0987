"""`mbrl join-ensemble`: separately trained members as one TS-infinity ensemble."""

from __future__ import annotations

import pytest
import torch

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.models.ensemble import Ensemble
from mbrl_tools.models.loading import load_model

TINY = ["--hidden", "16", "--batch-size", "16", "--seq-len", "4", "--eval-every", "5",
        "--validation-fraction", "0.34"]  # fmt: skip


@pytest.fixture(scope="module")
def members(tmp_path_factory):
    """Two stochastic members (seeds 0 and 1), a deterministic model and a 2-member ensemble."""
    from cli.main import main
    from mbrl_tools.stages.collect import collect

    root = tmp_path_factory.mktemp("members")
    log = root / "ant.h5"
    collect("ant-walk-forward", "gaussian:1.0", 6, log, seed=0, task_config={"episode_steps": 25})
    made = {}
    for name, extra in {
        "s0": ["--stochastic", "--seed", "0"],
        "s1": ["--stochastic", "--seed", "1"],
        "det": ["--seed", "2"],
        "ens": ["--stochastic", "--ensemble", "2", "--seed", "3"],
    }.items():
        made[name] = root / f"{name}.pt"
        args = ["train-model", "--task", "ant-walk-forward", "--data", log, "--out", made[name]]
        assert main([str(a) for a in [*args, "--steps", "10", *TINY, *extra]]) == 0
    return made


def test_each_particle_steps_exactly_as_its_own_member(mbrl, members, tmp_path):
    out = tmp_path / "joined.pt"
    code, stdout, err = mbrl("join-ensemble", members["s0"], members["s1"], "--out", out)
    assert code == 0, err
    assert "an ensemble of 2 ant-walk-forward models (stochastic: True" in stdout
    joined, meta = load_model(out)
    assert isinstance(joined, Ensemble) and joined.size == 2
    assert meta["architecture"]["class"] == "Ensemble" and meta["architecture"]["ensemble"] == 2
    assert [p["path"] for p in meta["parents"]] == [str(members["s0"]), str(members["s1"])]
    assert [p["kind"] for p in meta["parents"]] == ["dynamics-model"] * 2
    assert [m["seed"] for m in meta["members"]] == [0, 1]
    singles = [load_model(members[k])[0].members[0] for k in ("s0", "s1")]  # Ensembles of one
    # each member keeps its own normaliser (its own validation split made another fit)
    assert not torch.equal(singles[0].input_mean, singles[1].input_mean)
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(6, joined.layout.size, generator=gen)
    action = torch.rand(6, 8, generator=gen) * 2 - 1
    assign = torch.tensor([1, 0, 1, 1, 0, 0])
    with torch.no_grad():
        got = joined.step(obs, action, sample=False, members=assign)
        for k, single in enumerate(singles):
            rows = assign == k
            assert torch.equal(got[rows], single.step(obs[rows], action[rows], sample=False))


def test_refusals_are_one_line_and_write_nothing(mbrl, members, tmp_path):
    out = tmp_path / "joined.pt"
    cases = [
        ([members["s0"]], "needs at least 2 member checkpoints, got 1"),
        ([members["s0"], members["det"]], "has stochastic False where"),
        ([members["s0"], members["ens"]], "is already an ensemble of 2; join single models"),
        ([members["s0"], members["s0"]], "the same checkpoint twice"),
        ([members["s0"], tmp_path / "nope.pt"], "no such checkpoint"),
    ]
    for given, message in cases:
        code, _, err = mbrl("join-ensemble", *given, "--out", out)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (given, err)
        assert not out.exists()
    out.write_bytes(b"keep")
    code, _, err = mbrl("join-ensemble", members["s0"], members["s1"], "--out", out)
    assert code == 2 and "--force" in err and out.read_bytes() == b"keep"
    code, _, err = mbrl("join-ensemble", members["s0"], members["s1"], "--out", members["s1"])
    assert code == 2 and load_checkpoint(members["s1"])["metadata"]["architecture"]["ensemble"] == 1
    assert mbrl("join-ensemble", members["s0"], members["s1"], "--out", out, "--force")[0] == 0


def test_two_files_of_one_training_are_refused(mbrl, members, tmp_path):
    """A copy re-saved with other metadata has another file hash but the same weights."""
    from mbrl_tools.core.artifacts import save_checkpoint

    blob = load_checkpoint(members["s0"])
    copy = tmp_path / "s0-again.pt"
    save_checkpoint(copy, {**blob["metadata"], "created": "another day"}, blob["state"])
    out = tmp_path / "joined.pt"
    code, _, err = mbrl("join-ensemble", members["s0"], members["s1"], copy, "--out", out)
    assert code == 2 and len(err.strip().splitlines()) == 1 and not out.exists()
    assert f"{members['s0']} and {copy} hold the same weights" in err


def test_non_finite_member_weights_are_refused(mbrl, members, tmp_path):
    blob = load_checkpoint(members["s1"])
    first = next(iter(blob["state"]["model"]))
    blob["state"]["model"][first] = blob["state"]["model"][first] * float("nan")
    bad = tmp_path / "bad.pt"
    torch.save(blob, bad)
    code, _, err = mbrl("join-ensemble", members["s0"], bad, "--out", tmp_path / "o.pt")
    assert code == 2 and "non-finite values in state/model" in err
