"""`mbrl transfer-compare` over sittings: a study's runs are spread over sittings (and machines),
each sitting runs only the missing ones, and the table is rebuilt from the committed files
(run.json + metrics.jsonl of each finished run), each row's seeds counted against those asked."""

import json
import shutil

import pytest

from tests.stages.test_transfer_compare import TASK, TINY, source  # noqa: F401 (the module's source run)

ROWS = "mpc-mpo-bc,frozen"


def _commit_only(src, dst):
    """What git holds of a comparison: compare.json, the table files and, per run, run.json and
    metrics.jsonl (agent.pt, episodes.h5, policy.pt, logs and locks are not committed)."""
    dst.mkdir(parents=True)
    for name in ("compare.json", "table.json", "table.md", "curves.png", "curves.png.json"):
        if (src / name).exists():
            shutil.copy(src / name, dst / name)
    for run in sorted((src / "runs").glob("*/seed*")):
        if run.is_dir():
            target = dst / run.relative_to(src)
            target.mkdir(parents=True)
            for name in ("run.json", "metrics.jsonl"):
                shutil.copy(run / name, target / name)
    return dst


def _rows(out):
    return {r["label"]: r for r in json.loads((out / "table.json").read_text())["rows"]}


@pytest.fixture(scope="module")
def first_sitting(tmp_path_factory, source):  # noqa: F811
    """Sitting 1 of a 2-row x 2-seed study: seed 0 of both rows only; then only its committed files."""
    from cli.main import main

    work = tmp_path_factory.mktemp("sitting1") / "cmp"
    assert (
        main(
            [
                "transfer-compare",
                "--task",
                TASK,
                "--source",
                str(source),
                "--rows",
                ROWS,
                "--seeds",
                "0,1",
                "--only-seeds",
                "0",
                "--steps",
                "100",
                "--jobs",
                "2",
                "--out",
                str(work),
                "--",
                *TINY,
            ]
        )
        == 0
    )
    return work


def test_a_sitting_marks_the_rows_it_left_short(first_sitting):
    out = first_sitting
    rows = _rows(out)
    assert list(rows) == ["mpc-mpo-bc", "mpc-mpo-bc +frozen"]
    for row in rows.values():
        assert row["seeds"] == [0] and row["seeds_asked"] == [0, 1] and row["missing_seeds"] == [1]
        assert row["complete"] is False
    md = (out / "table.md").read_text()
    assert "| point-mass-reach | mpc-mpo-bc | 1 of 2, incomplete | 100 |" in md
    assert (
        "Incomplete rows, their statistics over the seeds they have: mpc-mpo-bc (missing seed 1); "
        "frozen (missing seed 1)." in md
    )
    plot = json.loads((out / "curves.png.json").read_text())
    assert [g["seeds"] for g in plot["groups"]] == [[0], [0]]
    manifest = json.loads((out / "compare.json").read_text())
    assert manifest["seeds"] == [0, 1] and manifest["row_names"] == ["mpc-mpo-bc", "frozen"]
    assert [sorted(s["launched"]) for s in manifest["sittings"]] == [
        ["frozen/seed0", "mpc-mpo-bc/seed0"]
    ]  # --jobs 2
    # (--jobs 2 records the runs in the order they finished)
    assert sorted(manifest["sittings"][0]["finished"]) == ["frozen/seed0", "mpc-mpo-bc/seed0"]
    assert not (out / "runs" / "mpc-mpo-bc" / "seed1").exists()


def test_a_second_sitting_from_committed_files_runs_only_the_missing_seeds(
    tmp_path, first_sitting, source, mbrl
):
    out = _commit_only(
        first_sitting, tmp_path / "clone" / "cmp"
    )  # another machine: a clone of the repository
    seed0 = {
        row: (out / "runs" / row / "seed0" / "metrics.jsonl").read_bytes()
        for row in ("mpc-mpo-bc", "frozen")
    }
    before = _rows(out)
    base = [
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--steps",
        "100",
        "--out",
        out,
        "--jobs",
        "2",
    ]

    code, stdout, err = mbrl(
        *base, "--resume", "--dry-run", "--", *TINY
    )  # the study comes from compare.json
    assert code == 0, err
    notes = [line.split("  # ")[-1] if "  # " in line else "" for line in stdout.splitlines()]
    assert notes == ["done: skipped", "", "done: skipped", ""], stdout

    code, stdout, err = mbrl(*base, "--resume", "--", *TINY)
    assert code == 0, err
    for row in ("mpc-mpo-bc", "frozen"):
        assert f"{row} seed 0: done, skipped" in err and f"{row} seed 1: finished" in err, err
        assert f"{row} seed 0: started" not in err
        assert (out / "runs" / row / "seed0" / "metrics.jsonl").read_bytes() == seed0[
            row
        ]  # never rerun
        assert not (out / "runs" / row / "seed0" / "agent.pt").exists()
        assert f"{row}: 2 of 2 seeds\n" in err
    rows = _rows(out)
    for label, row in rows.items():
        assert row["seeds"] == [0, 1] and row["complete"] is True and row["missing_seeds"] == []
        same = lambda run: {k: v for k, v in run.items() if k != "run"}  # noqa: E731 (the clone's path)
        assert same(row["runs"][0]) == same(
            before[label]["runs"][0]
        )  # seed 0: from its committed metrics
        assert row["actor_final"]["n"] == 2 and row["actor_final"]["stderr"] is not None
    assert "| point-mass-reach | mpc-mpo-bc +frozen | 2 of 2 | 100 |" in stdout
    md = (out / "table.md").read_text()
    assert ", incomplete |" not in md and "Incomplete rows" not in md and "Not run yet" not in md
    manifest = json.loads((out / "compare.json").read_text())
    assert [sorted(s["launched"]) for s in manifest["sittings"]] == [
        ["frozen/seed0", "mpc-mpo-bc/seed0"],
        ["frozen/seed1", "mpc-mpo-bc/seed1"],
    ]
    assert [r["state"] for r in manifest["rows"]] == ["done"] * 4

    # --table-only rebuilds the same table from the committed files alone: no source, nothing launched
    committed = _commit_only(out, tmp_path / "clone2" / "cmp")
    md = (committed / "table.md").read_text()
    (committed / "table.md").unlink()
    code, stdout, err = mbrl(
        "transfer-compare", "--task", TASK, "--steps", "100", "--out", committed, "--table-only"
    )
    assert code == 0, err
    assert (committed / "table.md").read_text() == md and "started" not in err
    assert not (committed / "logs").exists()


def test_an_unfinished_run_without_agent_pt_is_refused_until_forced(
    tmp_path, first_sitting, source, mbrl
):
    out = _commit_only(first_sitting, tmp_path / "cmp")
    base = [
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--out",
        out,
        "--resume",
        "--steps",
        "150",
    ]
    code, _, err = mbrl(
        *base, "--", *TINY
    )  # seed 0 ran to 100 of now 150 steps, its agent.pt was not committed
    assert code == 2 and err.count("\n") == 1, err
    assert (
        f"{out}/runs/mpc-mpo-bc/seed0: unfinished (evaluated to env step 100, --steps 150) and no agent.pt "
        "to resume from (1 more: frozen/seed0); pass --force" in err
    ), err
    assert (
        "--only-rows mpc-mpo-bc --only-seeds 0 for this one alone), or delete the directory" in err
    )
    assert not (out / "logs").exists() and not (out / "runs" / "mpc-mpo-bc" / "seed1").exists()

    code, stdout, _ = mbrl(*base, "--dry-run", "--", *TINY)
    assert code == 0 and "# unfinished and no agent.pt: refused without --force" in stdout

    # a sitting that leaves them out is not blocked by them; --force starts the chosen one over
    code, _, err = mbrl(
        *base, "--only-rows", "mpc-mpo-bc", "--only-seeds", "0", "--force", "--", *TINY
    )
    assert code == 0, err
    assert (
        "mpc-mpo-bc seed 0: started over (--force)" in err
        and "frozen seed 0: not in this sitting" in err
    )
    run = json.loads((out / "runs" / "mpc-mpo-bc" / "seed0" / "run.json").read_text())
    assert (
        run["config"]["steps"] == 150 and run["resumes"] == []
    )  # a fresh run, not the old one continued
    rows = _rows(out)
    assert list(rows) == ["mpc-mpo-bc"] and rows["mpc-mpo-bc"]["env_steps"] == 150
    assert rows["mpc-mpo-bc"]["missing_seeds"] == [1]
    md = (out / "table.md").read_text()
    assert "Not run yet (0 of 2 seeds): frozen." in md and "1 of 2, incomplete" in md


def test_a_later_sitting_keeps_the_study_and_its_settings(tmp_path, first_sitting, source, mbrl):  # noqa: F811
    out = _commit_only(first_sitting, tmp_path / "cmp")
    base = [
        "transfer-compare",
        "--task",
        TASK,
        "--source",
        source,
        "--out",
        out,
        "--resume",
        "--steps",
        "100",
    ]
    cases = [
        (["--seeds", "1", "--", *TINY], "--seeds leaves out 0 of the comparison in"),
        (["--rows", "frozen", "--", *TINY], "--rows leaves out mpc-mpo-bc of the comparison"),
        (
            ["--only-seeds", "2", "--", *TINY],
            "--only-seeds: 2 not among the comparison's seeds (0,1)",
        ),
        (
            ["--only-rows", "finetune", "--", *TINY],
            "--only-rows: finetune not among the comparison's rows",
        ),
        (["--", *TINY[:-2]], "cannot resume with finetune options after --"),
        (
            ["--steps", "50", "--", *TINY],
            "cannot resume with --steps 50, fewer than the comparison's 100",
        ),
        (["--table-only", "--only-seeds", "1"], "--table-only launches nothing"),
    ]
    for args, message in cases:
        code, _, err = mbrl(*base, *args)
        assert code == 2 and message in err and err.count("\n") == 1, (args, err)
    assert not (out / "logs").exists()
    code, _, err = mbrl(
        "transfer-compare", "--task", TASK, "--steps", "50", "--out", out, "--table-only"
    )
    assert code == 2 and "is a comparison of 100-step runs; a table at --steps 50" in err, err

    # a run directory that holds another seed's run is not counted as this seed
    shutil.copytree(out / "runs" / "frozen" / "seed0", out / "runs" / "frozen" / "seed1")
    code, _, err = mbrl(
        "transfer-compare", "--task", TASK, "--steps", "100", "--out", out, "--table-only"
    )
    assert code == 2 and "runs/frozen/seed1: its run.json is of seed 0, not 1" in err, err


def test_table_only_needs_a_finished_run(tmp_path, mbrl):
    (tmp_path / "cmp" / "runs").mkdir(parents=True)
    code, _, err = mbrl(
        "transfer-compare",
        "--task",
        TASK,
        "--steps",
        "100",
        "--out",
        tmp_path / "cmp",
        "--table-only",
    )
    assert code == 2 and "no finished run of the comparison yet" in err, err
    code, _, err = mbrl(
        "transfer-compare",
        "--task",
        TASK,
        "--steps",
        "100",
        "--out",
        tmp_path / "none",
        "--table-only",
    )
    assert code == 2 and "no runs/ to make a table of" in err, err


def test_a_comparison_made_before_sittings_keeps_its_study(tmp_path):
    """compare.json of the earlier layout (no row_names, no sittings): its rows come from its runs."""
    from mbrl_tools.stages.transfer_compare import CompareConfig, recorded_study, study

    out = tmp_path / "cmp"
    out.mkdir()
    old = {
        "task": TASK,
        "seeds": [0, 1],
        "steps": 100,
        "source": {"run": "src", "model": None, "proposal": None},
        "anneal_steps": None,
        "extra": [],
        "rows": [
            {"name": n, "seed": s, "state": "done"}
            for n in ("mpc-mpo-bc", "frozen")
            for s in (0, 1)
        ],
    }
    (out / "compare.json").write_text(json.dumps(old))
    assert recorded_study(out) == (("mpc-mpo-bc", "frozen"), (0, 1))
    filled = study(CompareConfig(task=TASK, seeds=None, steps=100, out=str(out)))
    assert (filled.rows, filled.seeds) == (("mpc-mpo-bc", "frozen"), (0, 1))
    grown = study(CompareConfig(task=TASK, seeds=(0, 1, 2), steps=100, out=str(out)))
    assert grown.seeds == (0, 1, 2)


def test_a_run_of_several_actors_is_finished_only_with_its_finished_record(tmp_path):
    """An evaluation at --steps finishes a one-actor run; a run of several actors can evaluate
    there with episodes still out (killed then, it is not finished) and needs the loop's last
    "finished" record."""
    from mbrl_tools.stages.transfer_compare.run_state import finished

    def run(name, actors, lines):
        out = tmp_path / name
        out.mkdir()
        config = {"steps": 100, "actors": actors, "ray": None}
        (out / "run.json").write_text(json.dumps({"kind": "run", "config": config}))
        (out / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
        return out

    evals = [{"kind": "eval", "env_steps": 0}, {"kind": "eval", "env_steps": 100}]
    end = {"kind": "finished", "env_steps": 120, "episodes": 6}
    assert finished(run("one", 1, evals), 100)
    assert not finished(run("one-short", 1, evals[:1]), 100)
    assert not finished(run("four-killed", 4, evals), 100)
    assert finished(run("four", 4, [*evals, end]), 100)
    stale = {"kind": "finished", "env_steps": 50}  # from before a resume that went on past it
    assert not finished(run("four-resumed", 4, [evals[0], stale, evals[1]]), 100)
