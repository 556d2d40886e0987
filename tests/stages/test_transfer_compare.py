"""`mbrl transfer-compare`: the paper's rows as commands, refusals, a tiny real comparison, resume."""

import json

import pytest

from mbrl_tools.core.artifacts import load_checkpoint

TINY = [
    "--critic-hidden",
    "16,16",
    "--policy-hidden",
    "16,16",
    "--model-hidden",
    "16,16",
    "--batch-size",
    "8",
    "--sequence-length",
    "4",
    "--min-replay",
    "50",
    "--steps-per-update",
    "4",
    "--eval-every",
    "100",
    "--eval-episodes",
    "1",
    "--metrics-every",
    "5",
    "--planner-samples",
    "8",
    "--planner-horizon",
    "3",
    "--model-eval-every",
    "5",
]
TASK = "point-mass-reach"


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A tiny MPC run with a trained task-agnostic proposal (model and proposal to transfer)."""
    from cli.main import main

    out = tmp_path_factory.mktemp("source") / "src"
    assert (
        main(
            [
                "finetune",
                "--task",
                TASK,
                "--variant",
                "mpc-mpo-bc",
                "--train-proposal",
                *TINY,
                "--steps",
                "100",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def _lines(stdout):
    return [line for line in stdout.splitlines() if line.startswith("mbrl ")]


def test_dry_run_prints_every_row_for_every_seed_and_writes_nothing(tmp_path, source, mbrl):
    out = tmp_path / "cmp"
    code, stdout, err = mbrl(
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--steps",
        "300",
        "--seeds",
        "0,1",
        "--out",
        out,
        "--anneal-steps",
        "20",
        "--dry-run",
        "--",
        *TINY,
        "--value-bootstrap",
        "--planner",
        "smc",
        f"--model-eval-data={source}/episodes.h5",
    )
    assert code == 0, err
    lines = _lines(stdout)
    assert len(lines) == 16 and not out.exists()
    by_out = {line.split("--out ")[1].split()[0].split("/runs/")[1]: line for line in lines}
    assert sorted(by_out) == sorted(
        f"{row}/seed{s}"
        for row in (
            "mpo-bc",
            "mpo-bc+proposal",
            "mpc-mpo-bc",
            "mpc-mpo-bc+proposal",
            "finetune",
            "finetune+proposal",
            "frozen",
            "frozen+proposal",
        )
        for s in (0, 1)
    )
    expect = {
        "mpo-bc": ("mbrl finetune ", "--variant mpo-bc", None),
        "mpo-bc+proposal": (
            "mbrl transfer ",
            "--variant mpo-bc",
            f"--proposal {source}/proposal.pt --anneal-steps 20",
        ),
        "mpc-mpo-bc": ("mbrl finetune ", "--variant mpc-mpo-bc", None),
        "mpc-mpo-bc+proposal": (
            "mbrl transfer ",
            "--variant mpc-mpo-bc",
            f"--proposal {source}/proposal.pt",
        ),
        "finetune": ("mbrl transfer ", f"--from {source} --no-proposal --finetune", None),
        "finetune+proposal": (
            "mbrl transfer ",
            f"--from {source} --finetune --anneal-steps 20",
            None,
        ),
        "frozen": ("mbrl transfer ", f"--from {source} --no-proposal --frozen", None),
        "frozen+proposal": ("mbrl transfer ", f"--from {source} --frozen --anneal-steps 20", None),
    }
    for row, (command, a, b) in expect.items():
        for seed in (0, 1):
            line = by_out[f"{row}/seed{seed}"]
            assert line.startswith(command) and a in line and (b is None or b in line), line
            assert f"--seed {seed} --steps 300" in line and "--critic-hidden 16,16" in line
            assert ("--anneal-steps" in line) == ("proposal" in row)
            # plain `finetune --variant mpo-bc` refuses MPC-only options: left out of that row only
            for option in ("--value-bootstrap", "--planner smc", "--model-eval-data="):
                assert (option in line) == (row != "mpo-bc"), line


@pytest.mark.parametrize(
    "args, message",
    [
        (["--", "--seed", "3"], "--seed after --: transfer-compare sets it itself"),
        (["--rows", "mpo-bc,jump"], "--rows: unknown or repeated rows ['jump']"),
        (["--seeds", "0,0"], "--seeds must be distinct"),
        (["--seeds", "a"], "--seeds expects comma-separated integers"),
        (["--jobs", "0"], "--jobs must be at least 1"),
        (["--final-episodes", "0"], "--final-episodes must be at least 1"),
        (["--", "--config-file", "f.yaml"], "--config-file after --: transfer-compare sets it"),
    ],
)
def test_bad_options_are_one_line(tmp_path, source, mbrl, args, message):
    code, _, err = mbrl(
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--steps",
        "100",
        "--out",
        tmp_path / "cmp",
        *args,
    )
    assert code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "cmp").exists()


def test_rows_whose_source_is_missing_are_refused(tmp_path, source, mbrl):
    model_only = ["--task", TASK, "--steps", "100", "--out", tmp_path / "cmp"]
    code, _, err = mbrl("transfer-compare", *model_only, "--proposal", source / "proposal.pt")
    assert (
        code == 2
        and "rows finetune, finetune+proposal, frozen, frozen+proposal transfer a model" in err
    ), err
    code, _, err = mbrl(
        "transfer-compare",
        *model_only,
        "--proposal",
        source / "proposal.pt",
        "--rows",
        "mpo-bc,mpo-bc+proposal",
        "--dry-run",
    )
    assert code == 0, err
    mpo = tmp_path / "mpo"
    assert (
        mbrl("finetune", "--task", TASK, "--variant", "mpo", *TINY, "--steps", "50", "--out", mpo)[
            0
        ]
        == 0
    )
    code, _, err = mbrl("transfer-compare", *model_only, "--source", mpo)
    assert code == 2 and "has no model" in err, err


def test_a_tiny_comparison_writes_the_table_and_resumes(tmp_path, source, mbrl):
    out = tmp_path / "cmp"
    base = [
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--seeds",
        "0",
        "--out",
        out,
        "--rows",
        "mpc-mpo-bc,frozen+proposal",
        "--anneal-steps",
        "20",
        "--jobs",
        "2",
    ]
    code, stdout, err = mbrl(*base, "--steps", "100", "--", *TINY)
    assert code == 0, err
    assert "mpc-mpo-bc seed 0: finished" in err and "frozen+proposal seed 0: finished" in err
    table = json.loads((out / "table.json").read_text())
    assert [r["label"] for r in table["rows"]] == ["mpc-mpo-bc", "mpc-mpo-bc +frozen +proposal"]
    assert all(r["env_steps"] == 100 and r["seeds"] == [0] for r in table["rows"])
    assert table["metadata"]["rows"] == ["mpc-mpo-bc", "frozen+proposal"]
    assert "| mpc-mpo-bc +frozen +proposal | 1 of 1 | 100 |" in stdout
    assert (out / "curves.png").exists() and (out / "table.md").exists()
    run = json.loads((out / "runs" / "frozen+proposal" / "seed0" / "run.json").read_text())
    assert run["transfer"]["mode"] == "frozen" and run["transfer"]["anneal_steps"] == 20
    manifest = json.loads((out / "compare.json").read_text())
    assert [r["state"] for r in manifest["rows"]] == ["done", "done"]

    code, _, err = mbrl(
        *base, "--steps", "100", "--", *TINY
    )  # an existing comparison needs --resume
    assert code == 2 and "pass --resume" in err
    code, _, err = mbrl(
        *base, "--steps", "150", "--resume", "--", *TINY
    )  # more steps: both runs resume
    assert code == 0, err
    assert "mpc-mpo-bc seed 0: started (resumed)" in err
    for row in ("mpc-mpo-bc", "frozen+proposal"):
        agent = load_checkpoint(out / "runs" / row / "seed0" / "agent.pt", "agent")
        assert agent["metadata"]["env_steps"] >= 150
        run = json.loads((out / "runs" / row / "seed0" / "run.json").read_text())
        assert len(run["resumes"]) == 1
    log = (out / "logs" / "mpc-mpo-bc-seed0.log").read_text()
    assert log.count("$ mbrl finetune") == 2 and "--resume" in log
    code, _, err = mbrl(*base, "--steps", "150", "--resume", "--", *TINY)  # all finished: skipped
    assert code == 0, err
    assert "mpc-mpo-bc seed 0: done, skipped" in err and "started" not in err
    assert (out / "logs" / "mpc-mpo-bc-seed0.log").read_text() == log


def test_a_failing_row_stops_the_comparison_with_its_log(tmp_path, source, mbrl):
    out = tmp_path / "cmp"
    code, _, err = mbrl(
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--seeds",
        "0",
        "--out",
        out,
        "--rows",
        "mpo-bc,mpc-mpo-bc",
        "--steps",
        "100",
        "--",
        "--epsilon",
        "-1",
    )
    assert code == 2, err
    assert "row mpo-bc seed 0 failed (exit 2): error: --epsilon must be positive" in err, err
    assert "mpc-mpo-bc seed 0: started" not in err  # nothing new is launched after a failure
    assert not (out / "table.json").exists()


def _bad_proposal(source, path):
    """The source's proposal.pt with a 3-D action spec: same embodiment, actions that do not fit."""
    import torch

    from mbrl_tools.core.artifacts import save_checkpoint

    blob = torch.load(source / "proposal.pt", weights_only=False)
    meta = json.loads(json.dumps(blob["metadata"]))
    meta["task_spec"]["action_shape"] = [3]
    save_checkpoint(path, meta, blob["state"])
    return path


def test_a_source_that_does_not_fit_the_target_is_refused_before_any_row_starts(
    tmp_path, source, mbrl
):
    """transfer's own checks, with transfer's one-line error, before the first (from-scratch) row runs."""
    bad = _bad_proposal(source, tmp_path / "bad-proposal.pt")
    cases = [  # (transfer-compare options, the `mbrl transfer` of the row that would fail)
        (
            [
                "--task",
                "ant-walk-forward",
                "--source",
                source,
                "--rows",
                "mpo-bc,frozen",
            ],  # another embodiment
            ["--task", "ant-walk-forward", "--from", source, "--no-proposal", "--frozen"],
        ),
        (
            [
                "--task",
                TASK,
                "--proposal",
                bad,
                "--rows",
                "mpo-bc,mpo-bc+proposal",
            ],  # other actions
            ["--task", TASK, "--variant", "mpo-bc", "--proposal", bad],
        ),
        (
            [
                "--task",
                TASK,
                "--source",
                source,
                "--proposal",
                bad,
                "--rows",
                "mpc-mpo-bc,finetune+proposal",
            ],
            ["--task", TASK, "--from", source, "--proposal", bad, "--finetune"],
        ),
    ]
    for compare_args, transfer_args in cases:
        out = tmp_path / "cmp"
        code, _, err = mbrl(
            "transfer-compare",
            *compare_args,
            "--seeds",
            "0",
            "--steps",
            "60",
            "--out",
            out,
            "--",
            *TINY,
            "--episode-steps",
            "20",
        )
        expected = mbrl(
            "transfer",
            *transfer_args,
            *TINY,
            "--episode-steps",
            "20",
            "--steps",
            "60",
            "--out",
            tmp_path / "t",
        )
        assert expected[0] == 2 and (
            "embodiment" in expected[2] or "action shape" in expected[2]
        ), expected
        assert (code, err) == (2, expected[2]), (compare_args, err)
        assert not out.exists() and not (tmp_path / "t").exists()  # no row ran, nothing written
        code, _, err = mbrl(
            "transfer-compare", *compare_args, "--steps", "60", "--out", out, "--dry-run"
        )
        assert (code, err) == (2, expected[2])


def test_the_targets_config_options_reach_the_check(tmp_path, source, mbrl):
    code, _, err = mbrl(
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--steps",
        "60",
        "--out",
        tmp_path / "cmp",
        "--dry-run",
        "--",
        "--config",
        "no_such_option=1",
    )
    assert (
        code == 2 and err.startswith("error: ") and "no_such_option" in err and err.count("\n") == 1
    ), err


def test_a_comparison_being_run_by_another_process_is_refused(tmp_path, source, mbrl):
    """One writer per --out (issue 30): while another holds its lock, no run starts and nothing is written."""
    from mbrl_tools.core.outputs import OutputLock

    out = tmp_path / "cmp"
    with OutputLock(out):
        code, _, err = mbrl(
            "transfer-compare",
            "--task",
            TASK,
            "--source",
            source,
            "--seeds",
            "0",
            "--out",
            out,
            "--rows",
            "mpc-mpo-bc",
            "--steps",
            "100",
            "--",
            *TINY,
        )
    assert code == 2 and "another mbrl process is writing it" in err and err.count("\n") == 1, err
    assert not out.exists()
