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
    return {
        "same path": copy,
        "symlink": tmp_path / f"symlink{suffix}",
        "hard link": tmp_path / f"hardlink{suffix}",
    }


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
@pytest.mark.parametrize("command", ["train-model", "train-proposal"])
def test_a_training_output_that_is_its_data_is_refused(tmp_path, mbrl, tiny_log, command, how):
    """Issue 30 case 4: `train-model --data in.h5 --out in.h5 --force` replaced its input."""
    names = _aliases(tmp_path, tiny_log, ".h5")
    before = file_sha256(names["same path"])
    err = _one_line(
        mbrl(
            command,
            "--task",
            "ant-walk-forward",
            "--data",
            names["same path"],
            "--out",
            names[how],
            "--steps",
            "2",
            "--hidden",
            "8",
            "--batch-size",
            "4",
            "--device",
            "cpu",
            "--force",
        )
    )
    assert f"--out {names[how]} is the same file as --data {names['same path']}" in err, err
    assert file_sha256(names["same path"]) == before and os.path.exists(names[how])


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
def test_an_export_onto_its_policy_is_refused(tmp_path, mbrl, how):
    """Issue 30 case 4: `export --policy p.pt --out p.pt --force` replaced the policy, and its
    sidecar named itself as its parent."""
    names = _aliases(tmp_path, PROPOSAL, ".pt")
    err = _one_line(
        mbrl(
            "export",
            "--policy",
            names["same path"],
            "--format",
            "torchscript",
            "--out",
            names[how],
            "--force",
        )
    )
    assert "is the same file as --policy" in err, err
    assert file_sha256(names["same path"]) == file_sha256(PROPOSAL)
    assert not (tmp_path / f"{names[how].name}.json").exists()


@pytest.mark.parametrize("how", ["same path", "hard link"])
def test_collect_resume_onto_the_checkpoint_its_policy_reads_is_refused(tmp_path, mbrl, how):
    names = _aliases(tmp_path, PROPOSAL, ".pt")
    err = _one_line(
        mbrl(
            "collect",
            "--task",
            "ant-walk-forward",
            "--policy",
            f"checkpoint:{names['same path']}",
            "--episodes",
            "1",
            "--episode-steps",
            "3",
            "--out",
            names[how],
            "--resume",
        )
    )
    assert f"--out {names[how]} is the same file as --policy" in err, err
    assert file_sha256(names["same path"]) == file_sha256(PROPOSAL)


def test_plan_eval_results_onto_its_proposal_are_refused(tmp_path, mbrl):
    link = tmp_path / "results.json"
    os.link(shutil.copyfile(PROPOSAL, tmp_path / "p.pt"), link)
    err = _one_line(
        mbrl(
            "plan-eval",
            "--task",
            "ant-walk-forward",
            "--planner",
            "none",
            "--proposal",
            tmp_path / "p.pt",
            "--episodes",
            "1",
            "--episode-steps",
            "3",
            "--out",
            link,
            "--force",
        )
    )
    assert f"--out {link} is the same file as --proposal {tmp_path / 'p.pt'}" in err, err
    assert file_sha256(link) == file_sha256(PROPOSAL)


def test_model_eval_plot_onto_its_model_is_refused(tmp_path):
    from mbrl_tools.core.errors import MbrlError
    from mbrl_tools.core.outputs import check_not_inputs

    model = shutil.copyfile(PROPOSAL, tmp_path / "m.pt")
    os.link(model, tmp_path / "plot.png")
    with pytest.raises(MbrlError, match="--plot .*plot.png is the same file as --model .*m.pt"):
        check_not_inputs(
            {"--plot": tmp_path / "plot.png"},
            {"--model": model, "--data": [], "--train-data": None},
        )
    check_not_inputs({"--plot": tmp_path / "other.png"}, {"--model": model})  # a new file: fine


def test_the_same_log_twice_through_a_hard_link_is_refused(tmp_path, mbrl, tiny_log):
    names = _aliases(tmp_path, tiny_log, ".h5")
    for how in ("symlink", "hard link"):
        err = _one_line(
            mbrl(
                "train-model",
                "--task",
                "ant-walk-forward",
                "--data",
                names["same path"],
                names[how],
                "--out",
                tmp_path / "m.pt",
                "--steps",
                "2",
            )
        )
        assert "given twice" in err, (how, err)


# -- bounds checked before work (issue 30 cases 7 and 15) ---------------------------


@pytest.mark.parametrize(
    "args, message",
    [
        (
            [
                "plan-eval",
                "--task",
                "ant-walk-forward",
                "--samples",
                "100000000",
                "--episodes",
                "1",
            ],
            "planner samples x horizon (--samples x --horizon, or samples= x horizon= in a spec) = 100000000 x 10",
        ),
        (
            [
                "collect",
                "--task",
                "ant-walk-forward",
                "--policy",
                "planner:smc,samples=99999999999999999999",
                "--episodes",
                "1",
            ],
            "= 99999999999999999999 x 10 = 1e+21 planned steps: at most 4,194,304",
        ),
        (
            [
                "collect",
                "--task",
                "ant-walk-forward",
                "--policy",
                "planner:cem,samples=5000,horizon=1000",
                "--episodes",
                "1",
            ],
            "= 5000 x 1000 = 5e+06 planned steps: at most 4,194,304",
        ),
        (
            [
                "finetune",
                "--task",
                "ant-walk-forward",
                "--variant",
                "mpc-mpo-bc",
                "--planner-samples",
                "10000000",
                "--steps",
                "10",
            ],
            "--planner-samples x --planner-horizon = 10000000 x 10",
        ),
        (
            [
                "collect",
                "--task",
                "ant-walk-forward",
                "--policy",
                "uniform",
                "--episodes",
                "10000000",
            ],
            "--episodes 10000000 is more than 1,000,000",
        ),
        (
            [
                "collect",
                "--task",
                "ant-walk-forward",
                "--policy",
                "uniform",
                "--episodes",
                "1",
                "--episode-steps",
                "100000000",
            ],
            "--episode-steps 100000000 is more than 1,000,000 steps",
        ),
        (
            [
                "collect",
                "--task",
                "ant-walk-forward",
                "--policy",
                "uniform",
                "--episodes",
                "1",
                "--config",
                "episode_steps=1e23",
            ],
            "--config episode_steps must be an integer of at least 1, got 1e+23",
        ),
        (
            [
                "collect",
                "--task",
                "ant-walk-forward",
                "--policy",
                "uniform",
                "--episodes",
                "1",
                "--config",
                "episode_steps=2000000",
            ],
            "--config episode_steps 2000000 is more than 1,000,000 steps",
        ),
        (
            ["poses", "build", "--embodiment", "ant", "--count", "100000000"],
            "--count 100000000 is more than 1,000,000",
        ),
    ],
)
def test_sizes_beyond_what_the_machine_holds_are_refused_before_work(tmp_path, mbrl, args, message):
    out = tmp_path / (
        "run" if args[0] == "finetune" else "out.json" if args[0] == "plan-eval" else "out.h5"
    )
    err = _one_line(mbrl(*args, "--out", out))
    assert message in err, err
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "command, each", [("train-model", "window"), ("train-proposal", "(observation, action) pair")]
)
def test_a_batch_beyond_half_the_memory_is_refused_naming_the_limit(
    tmp_path, mbrl, tiny_log, command, each
):
    err = _one_line(
        mbrl(
            command,
            "--task",
            "ant-walk-forward",
            "--data",
            tiny_log,
            "--out",
            tmp_path / "m.pt",
            "--batch-size",
            "100000000",
            "--device",
            "cpu",
        )
    )
    assert (
        "--batch-size 100000000: about" in err
        and f"bytes a {each}), more than half of this machine's" in err
    )
    limit = int(err.split("at most ")[1].split(" fits")[0].replace(",", ""))
    assert 256 < limit < 100000000
    assert not (tmp_path / "m.pt").exists()


def test_workers_are_capped_by_the_usable_cores_with_a_warning(monkeypatch, capsys):
    from cli.common import capped_workers

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1})
    assert capped_workers(1000) == 2
    assert (
        capsys.readouterr().err
        == "warning: --workers 1000 is more than this machine's 2 usable cores; using 2\n"
    )
    assert capped_workers(2) == 2 and capped_workers(None) is None
    assert (
        capped_workers(1000, ray="auto") == 1000
    )  # Ray's --workers: tasks in flight on the cluster
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["plan-eval", "--task", "ant-walk-forward", "--samples", "4,8", "--episodes", "600000"],
            "--episodes 600000 x 2 rows = 1,200,000 episodes: at most 1,000,000",
        ),
        (
            ["finetune", "--task", "walker-walk", "--episode-steps", "100000000"],
            "--episode-steps 100000000 is more than",
        ),
        (
            [
                "finetune",
                "--task",
                "walker-walk",
                "--batch-size",
                "1000000",
                "--sequence-length",
                "10",
            ],
            "--batch-size x --sequence-length = 1000000 x 10 = 1e+07 steps per learner batch: at most 1,048,576",
        ),
        (
            [
                "transfer",
                "--task",
                "ant-walk-backward",
                "--proposal",
                str(PROPOSAL),
                "--episode-steps",
                "100000000",
            ],
            "--episode-steps 100000000 is more than",
        ),
    ],
)
def test_episode_and_batch_sizes_of_the_other_commands(tmp_path, mbrl, args, message):
    out = tmp_path / ("out.json" if args[0] == "plan-eval" else "run")
    err = _one_line(mbrl(*args, "--out", out))
    assert message in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["plot", "report", "video", "poses"])
def test_the_picture_and_pose_commands_never_write_onto_an_input(tmp_path, mbrl, tiny_log, command):
    results = tmp_path / "results.json"
    results.write_text("{}")
    source, out, args = {
        "plot": (results, tmp_path / "r.png", ["plot", results]),
        "report": (results, tmp_path / "r.html", ["report", results]),
        "video": (
            PROPOSAL,
            tmp_path / "v.mp4",
            ["video", "--task", "ant-walk-forward", "--policy", f"checkpoint:{tmp_path / 'v.mp4'}"],
        ),
        "poses": (
            tiny_log,
            tmp_path / "poses.h5",
            [
                "poses",
                "build",
                "--embodiment",
                "ant",
                "--count",
                "3",
                "--from-log",
                tmp_path / "poses.h5",
            ],
        ),
    }[command]
    shutil.copyfile(
        source, out
    )  # the input, named as the output (and given as the input by that name)
    if command in ("plot", "report"):
        os.unlink(out)
        os.link(results, out)  # a hard link of the input
    before = file_sha256(out)
    err = _one_line(mbrl(*args, "--out", out, "--force"))
    assert f"--out {out} is the same file as" in err, err
    assert file_sha256(out) == before


def test_a_lock_taken_on_a_lock_file_its_holder_just_unlinked_is_taken_again(tmp_path, monkeypatch):
    """The holder unlinks `.F.lock` as it leaves: a writer that opened the file just before and
    then locks it would hold an orphan, while a third writer locks a new file. OutputLock
    re-checks that its lock is the file at the path, and takes that one."""
    import fcntl

    from mbrl_tools.core.errors import MbrlError
    from mbrl_tools.core.outputs import OutputLock

    target = tmp_path / "m.pt"
    real = fcntl.flock
    calls = []

    def holder_leaves_first(fd, op):
        if not calls:  # between our open and our flock, the previous holder unlinks its file
            os.unlink(tmp_path / ".m.pt.lock")
        calls.append(fd)
        return real(fd, op)

    monkeypatch.setattr(fcntl, "flock", holder_leaves_first)
    with OutputLock(target) as lock:
        assert len(calls) == 2  # the orphan was dropped and the file at the path locked
        assert os.fstat(lock._fd).st_ino == os.stat(tmp_path / ".m.pt.lock").st_ino
        with pytest.raises(MbrlError, match="another mbrl process is writing it"):
            with OutputLock(target):
                pass
