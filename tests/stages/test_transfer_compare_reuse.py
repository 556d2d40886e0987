"""`mbrl transfer-compare --reuse-from`: another comparison's finished scratch runs on the same
target are copied in (never rerun) when they were made by the command this comparison would
launch; every other run is launched as usual, and bad --reuse-from values are one line."""

import json

from mbrl_tools.core.artifacts import file_sha256
from tests.stages.test_transfer_compare import TASK, TINY, source  # noqa: F401 (the module's source run)
from tests.stages.test_transfer_compare_sittings import _commit_only, _rows, first_sitting  # noqa: F401


def _base(out, source, *more):  # noqa: F811
    return [
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--rows",
        "mpc-mpo-bc,frozen",
        "--seeds",
        "0,1",
        "--steps",
        "100",
        "--out",
        out,
        *more,
    ]


def test_a_scratch_run_of_another_comparison_is_copied_not_rerun(
    tmp_path,
    first_sitting,
    source,
    mbrl,  # noqa: F811
):
    other = _commit_only(first_sitting, tmp_path / "clone" / "other")  # only its committed files
    out = tmp_path / "cmp"
    base = _base(out, source, "--only-seeds", "0", "--reuse-from", other)

    code, stdout, err = mbrl(*base, "--dry-run", "--", *TINY)
    assert code == 0, err
    lines = stdout.splitlines()
    assert lines[0].endswith(f"# copied from {other}/runs/mpc-mpo-bc/seed0 (--reuse-from)"), stdout
    assert lines[1].endswith("# not in this sitting"), stdout
    assert lines[2].endswith("--model-eval-every 5"), stdout  # frozen takes the source's model
    assert not out.exists()

    code, stdout, err = mbrl(*base, "--only-rows", "mpc-mpo-bc", "--", *TINY)
    assert code == 0, err
    mine, theirs = out / "runs" / "mpc-mpo-bc" / "seed0", other / "runs" / "mpc-mpo-bc" / "seed0"
    assert f"mpc-mpo-bc seed 0: finished run copied from {theirs}" in err, err
    assert "started" not in err and not (out / "logs" / "mpc-mpo-bc-seed0.log").exists()
    for name in ("run.json", "metrics.jsonl"):
        assert (mine / name).read_bytes() == (theirs / name).read_bytes()
    assert sorted(p.name for p in mine.iterdir()) == ["metrics.jsonl", "run.json"]
    assert _rows(out)["mpc-mpo-bc"]["seeds"] == [0]
    (sitting,) = json.loads((out / "compare.json").read_text())["sittings"]
    assert sitting["launched"] == [] and sitting["reused"] == [
        {
            "run": "mpc-mpo-bc/seed0",
            "from": str(theirs),
            "run_json_sha256": file_sha256(theirs / "run.json"),
        }
    ]

    # a later sitting finds it done here: skipped, not copied again
    code, _, err = mbrl(*base, "--resume", "--only-rows", "mpc-mpo-bc", "--", *TINY)
    assert code == 0 and "mpc-mpo-bc seed 0: done, skipped" in err, err
    assert len(json.loads((out / "compare.json").read_text())["sittings"]) == 1


def test_a_run_made_with_other_options_is_not_reused(tmp_path, first_sitting, source, mbrl):  # noqa: F811
    other = _commit_only(first_sitting, tmp_path / "clone" / "other")
    changed = [*TINY[:-1], "6"]  # --model-eval-every 6, not 5
    code, stdout, err = mbrl(
        *_base(tmp_path / "cmp", source, "--reuse-from", other, "--dry-run"), "--", *changed
    )
    assert code == 0, err
    assert stdout.splitlines()[0].endswith(
        f"# not reused: {other}/runs/mpc-mpo-bc/seed0 was made by another command (its "
        "'--model-eval-every 5' where this comparison has '--model-eval-every 6')"
    ), stdout


def test_a_run_resumed_with_other_options_is_not_reused(tmp_path, first_sitting, source, mbrl):  # noqa: F811
    """A run begun with this comparison's command but resumed with more --steps (or other
    options) is another run: not copied in as done."""
    other = _commit_only(first_sitting, tmp_path / "clone" / "other")
    run_json = other / "runs" / "mpc-mpo-bc" / "seed0" / "run.json"
    meta = json.loads(run_json.read_text())
    assert " --steps 100 " in meta["command"]
    resumed = meta["command"].replace(" --steps 100 ", " --steps 200 ") + " --resume"
    meta["resumes"] = [*meta.get("resumes", []), {"command": resumed}]
    run_json.write_text(json.dumps(meta))
    code, stdout, err = mbrl(
        *_base(tmp_path / "cmp", source, "--reuse-from", other, "--dry-run"), "--", *TINY
    )
    assert code == 0, err
    assert stdout.splitlines()[0].endswith(
        f"# not reused: {other}/runs/mpc-mpo-bc/seed0 was resumed (resume 1) by another command "
        "(its '--steps 200' where this comparison has '--steps 100')"
    ), stdout


def test_bad_reuse_from_is_one_line(tmp_path, first_sitting, source, mbrl):  # noqa: F811
    (tmp_path / "empty").mkdir()
    for where, message in (
        (
            tmp_path / "empty",
            f"--reuse-from {tmp_path / 'empty'}: not a comparison directory (no runs/ in it)",
        ),
        (first_sitting, f"--reuse-from {first_sitting}: is this comparison's --out"),
    ):
        code, _, err = mbrl(
            *_base(first_sitting, source, "--resume", "--reuse-from", where, "--dry-run"),
            "--",
            *TINY,
        )
        assert code == 2 and message in err and err.count("\n") == 1, err
    manifest = json.loads((first_sitting / "compare.json").read_text())
    other = _commit_only(first_sitting, tmp_path / "clone" / "other")
    (other / "compare.json").write_text(json.dumps({**manifest, "task": "ant-gttp"}))
    code, _, err = mbrl(*_base(tmp_path / "cmp", source, "--reuse-from", other), "--", *TINY)
    assert code == 2 and not (tmp_path / "cmp").exists()
    assert f"a comparison on 'ant-gttp', not on --task '{TASK}'" in err, err
    code, _, err = mbrl(
        "transfer-compare",
        "--task",
        TASK,
        "--steps",
        "100",
        "--out",
        first_sitting,
        "--table-only",
        "--reuse-from",
        other,
    )
    assert (
        code == 2
        and "not with --dry-run, --force, --only-rows, --only-seeds or --reuse-from" in err
    )
