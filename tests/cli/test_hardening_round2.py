"""Issue 30 (hardening, second round): outputs that are inputs, messages that name the file
and the key, bounds checked before work. (The one-writer-per-run-directory cases are in
tests/stages/test_finetune.py, test_transfer.py, test_transfer_compare.py, test_runs_table.py.)"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from mbrl_tools.core.artifacts import file_sha256

ROOT = Path(__file__).resolve().parents[2]
PROPOSAL = ROOT / "checkpoints" / "ant-walk" / "proposal-forward.pt"


def _one_line(result) -> str:
    code, out, err = result
    assert code == 2, (code, out, err)
    assert err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in out + err, err
    return err


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory):
    from mbrl_tools.stages.collect import collect

    path = tmp_path_factory.mktemp("logs") / "ant.h5"
    collect("ant-walk-forward", "gaussian:1.0", 2, path, seed=0, task_config={"episode_steps": 10})
    return path


def _aliases(tmp_path: Path, source: Path, suffix: str) -> dict[str, Path]:
    """A copy of `source` and three names for it: itself, a symlink, a hard link."""
    copy = tmp_path / f"input{suffix}"
    shutil.copyfile(source, copy)
    os.symlink(copy, tmp_path / f"symlink{suffix}")
    os.link(copy, tmp_path / f"hardlink{suffix}")
    return {"same path": copy, "symlink": tmp_path / f"symlink{suffix}", "hard link": tmp_path / f"hardlink{suffix}"}


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
@pytest.mark.parametrize("command", ["train-model", "train-proposal"])
def test_a_training_output_that_is_its_data_is_refused(tmp_path, mbrl, tiny_log, command, how):
    """Issue 30 case 4: `train-model --data in.h5 --out in.h5 --force` replaced its input."""
    names = _aliases(tmp_path, tiny_log, ".h5")
    before = file_sha256(names["same path"])
    err = _one_line(mbrl(command, "--task", "ant-walk-forward", "--data", names["same path"], "--out", names[how],
                         "--steps", "2", "--hidden", "8", "--batch-size", "4", "--device", "cpu", "--force"))
    assert f"--out {names[how]} is the same file as --data {names['same path']}" in err, err
    assert file_sha256(names["same path"]) == before and os.path.exists(names[how])


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
def test_an_export_onto_its_policy_is_refused(tmp_path, mbrl, how):
    """Issue 30 case 4: `export --policy p.pt --out p.pt --force` replaced the policy, and its
    sidecar named itself as its parent."""
    names = _aliases(tmp_path, PROPOSAL, ".pt")
    err = _one_line(mbrl("export", "--policy", names["same path"], "--format", "torchscript", "--out", names[how],
                         "--force"))
    assert "is the same file as --policy" in err, err
    assert file_sha256(names["same path"]) == file_sha256(PROPOSAL)
    assert not (tmp_path / f"{names[how].name}.json").exists()


@pytest.mark.parametrize("how", ["same path", "hard link"])
def test_collect_resume_onto_the_checkpoint_its_policy_reads_is_refused(tmp_path, mbrl, how):
    names = _aliases(tmp_path, PROPOSAL, ".pt")
    err = _one_line(mbrl("collect", "--task", "ant-walk-forward", "--policy", f"checkpoint:{names['same path']}",
                         "--episodes", "1", "--episode-steps", "3", "--out", names[how], "--resume"))
    assert f"--out {names[how]} is the same file as --policy" in err, err
    assert file_sha256(names["same path"]) == file_sha256(PROPOSAL)


def test_plan_eval_results_onto_its_proposal_are_refused(tmp_path, mbrl):
    link = tmp_path / "results.json"
    os.link(shutil.copyfile(PROPOSAL, tmp_path / "p.pt"), link)
    err = _one_line(mbrl("plan-eval", "--task", "ant-walk-forward", "--planner", "none", "--proposal", tmp_path / "p.pt",
                         "--episodes", "1", "--episode-steps", "3", "--out", link, "--force"))
    assert f"--out {link} is the same file as --proposal {tmp_path / 'p.pt'}" in err, err
    assert file_sha256(link) == file_sha256(PROPOSAL)


def test_model_eval_plot_onto_its_model_is_refused(tmp_path):
    from mbrl_tools.core.errors import MbrlError
    from mbrl_tools.core.outputs import check_not_inputs

    model = shutil.copyfile(PROPOSAL, tmp_path / "m.pt")
    os.link(model, tmp_path / "plot.png")
    with pytest.raises(MbrlError, match="--plot .*plot.png is the same file as --model .*m.pt"):
        check_not_inputs({"--plot": tmp_path / "plot.png"}, {"--model": model, "--data": [], "--train-data": None})
    check_not_inputs({"--plot": tmp_path / "other.png"}, {"--model": model})  # a new file: fine


def test_the_same_log_twice_through_a_hard_link_is_refused(tmp_path, mbrl, tiny_log):
    names = _aliases(tmp_path, tiny_log, ".h5")
    for how in ("symlink", "hard link"):
        err = _one_line(mbrl("train-model", "--task", "ant-walk-forward", "--data", names["same path"], names[how],
                             "--out", tmp_path / "m.pt", "--steps", "2"))
        assert "given twice" in err, (how, err)
