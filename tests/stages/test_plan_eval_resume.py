"""`mbrl plan-eval --resume`: finished rows kept (by content, not path), the others run."""

import json
import shutil

from mbrl_tools.stages.plan_eval.reuse import check_comparable

POINT = ["plan-eval", "--task", "point-mass-reach", "--model", "ground-truth"]
SMALL = ["--proposal", "gaussian:0.5", "--episodes", "2", "--episode-steps", "10", "--seed", "5"]
SMALL += ["--samples", "8", "--horizon", "3", "--precision", "fp32"]
SENTINEL = 12345.0


def _plant_sentinel(path):
    """Mark every row of a results file so that a row run again is told from a kept one."""
    doc = json.loads(path.read_text())
    for row in doc["rows"]:
        row["return"]["mean"] = SENTINEL
    path.write_text(json.dumps(doc))


def test_resume_keeps_finished_rows_and_runs_the_new_ones(tmp_path, mbrl):
    out = tmp_path / "r"
    code, _, err = mbrl(*POINT, *SMALL, "--planner", "smc", "--out", out)
    assert code == 0, err
    first = json.loads((out / "results.json").read_text())["rows"][0]
    _plant_sentinel(out / "results.json")
    code, stdout, err = mbrl(*POINT, *SMALL, "--planner", "smc,cem", "--resume", "--out", out)
    assert code == 0, err
    assert "1 of 2 rows kept" in stdout + err
    doc = json.loads((out / "results.json").read_text())
    smc, cem = doc["rows"]
    assert smc["planner"] == "smc" and smc["return"]["mean"] == SENTINEL  # kept, not run again
    assert smc["per_episode"] == first["per_episode"]
    assert smc["reused"]["created"] and "reused" not in cem
    assert cem["planner"] == "cem" and cem["return"]["mean"] != SENTINEL
    assert doc["best_row"] == 0 and smc["best_of_label"] and cem["best_of_label"]
    assert "Rows kept from earlier runs (`--resume`): 1 made" in (out / "results.md").read_text()
    # a row whose planner configuration differs is run again
    code, _, err = mbrl(
        *POINT, *SMALL[:-4], "--horizon", "4", "--precision", "fp32", "--planner", "smc",
        "--resume", "--out", out,
    )  # fmt: skip
    assert code == 0, err
    (row,) = json.loads((out / "results.json").read_text())["rows"]
    assert row["horizon"] == 4 and "reused" not in row and row["return"]["mean"] != SENTINEL
    # the two rows it leaves out are named, in one line, before its episodes
    (warning,) = [line for line in err.splitlines() if line.startswith("warning:")]
    assert (
        "--resume: 2 row(s) of" in warning and "will be left out of the rewritten files" in warning
    )
    assert (
        "ground truth + SMC, Gaussian proposal (planner:smc," in warning and "horizon=3" in warning
    )
    assert "ground truth + CEM, Gaussian proposal (planner:cem," in warning


def test_resume_matches_checkpoints_by_content_not_path(tmp_path, mbrl):
    shipped = "checkpoints/ant-walk/proposal-forward.pt"
    copy = tmp_path / "copied-proposal.pt"
    shutil.copy(shipped, copy)
    args = ["plan-eval", "--task", "ant-walk-forward", "--planner", "none", "--episodes", "1"]
    args += ["--episode-steps", "3", "--out", tmp_path / "r"]
    code, _, err = mbrl(*args, "--proposal", shipped)
    assert code == 0, err
    _plant_sentinel(tmp_path / "r" / "results.json")
    code, _, err = mbrl(*args, "--proposal", copy, "--resume")
    assert code == 0, err
    (row,) = json.loads((tmp_path / "r" / "results.json").read_text())["rows"]
    assert row["return"]["mean"] == SENTINEL and row["proposal"] == str(copy)
    code, _, err = mbrl(
        *args, "--proposal", "checkpoints/ant-walk/proposal-backward.pt", "--resume"
    )
    assert code == 0, err
    (row,) = json.loads((tmp_path / "r" / "results.json").read_text())["rows"]
    assert row["return"]["mean"] != SENTINEL and "reused" not in row


def test_resume_refuses_results_of_another_evaluation(tmp_path, mbrl):
    out = tmp_path / "r"
    code, _, err = mbrl(*POINT, *SMALL, "--planner", "smc", "--resume", "--out", out)
    assert code == 2 and f"--resume: no results at {out / 'results.json'} to resume" in err
    code, _, err = mbrl(*POINT, *SMALL, "--planner", "smc", "--out", out)
    assert code == 0, err
    before = (out / "results.json").read_text()
    for extra, message in (
        (["--episodes", "1"], "was made with --episodes 2, this run has 1"),
        (["--seed", "6"], "was made with --seed 5, this run has 6"),
        (["--episode-steps", "11"], "was made with --episode-steps 10, this run has 11"),
        (["--force"], "--resume and --force exclude each other"),
    ):
        code, _, err = mbrl(*POINT, *SMALL, "--planner", "smc", "--resume", *extra, "--out", out)
        assert code == 2 and message in err, (extra, err)
        assert len(err.strip().splitlines()) == 1
    assert (out / "results.json").read_text() == before  # nothing lost
    (out / "results.json").write_text("{not json")
    code, _, err = mbrl(*POINT, *SMALL, "--planner", "smc", "--resume", "--out", out)
    assert code == 2 and "is not a results file" in err


def test_another_task_config_is_refused():
    spec = {"name": "t", "episode_steps": 10, "config": {"a": 1}}
    previous = {
        "task": "t",
        "task_spec": spec,
        "episodes_per_row": 2,
        "seed": 0,
        "episode_steps": 10,
    }
    check_comparable(previous, "p", task_spec=spec, episodes=2, seed=0)
    other = {**spec, "config": {"a": 2}}
    try:
        check_comparable(previous, "p", task_spec=other, episodes=2, seed=0)
    except Exception as e:  # MbrlError
        assert "holds rows of another task or task config" in str(e)
    else:
        raise AssertionError("a different task config was accepted")


def test_an_auto_precision_row_is_kept_only_where_auto_resolves_as_it_did(tmp_path, monkeypatch):
    """precision=auto resolves per CPU: a learned-model row whose episodes ran at bf16 is kept on a
    machine where auto is bf16 and run again (its reason named) where auto is fp32; ground-truth
    rows (no network) and rows at an explicit precision are not affected."""
    from mbrl_tools.agents.policy_specs import PlannerSpec
    from mbrl_tools.core.artifacts import file_sha256
    from mbrl_tools.stages.plan_eval import reuse
    from mbrl_tools.stages.plan_eval.rows import Row

    model = tmp_path / "model.pt"
    model.write_bytes(b"weights")
    learned = Row("learned", PlannerSpec(model=str(model), proposal="gaussian:0.5"))
    truth = Row("truth", PlannerSpec(proposal="gaussian:0.5"))
    fixed = Row("fixed", PlannerSpec(model=str(model), proposal="gaussian:0.5", precision="bf16"))
    precision_of = {"learned": "bf16", "truth": "fp32", "fixed": "bf16"}
    previous = {
        "rows": [
            {
                **row.describe(),
                "per_episode": [
                    {"episode": i, "precision": precision_of[row.label]} for i in range(2)
                ],
            }
            for row in (learned, truth, fixed)
        ],
        "metadata": {"parents": [{"path": str(model), "sha256": file_sha256(model)}]},
    }
    monkeypatch.setattr(reuse, "resolve_precision", lambda precision, device: "bf16")
    kept, dropped = reuse.reused_rows(previous, [learned, truth, fixed])
    assert sorted(kept) == [0, 1, 2] and dropped == []
    monkeypatch.setattr(reuse, "resolve_precision", lambda precision, device: "fp32")
    kept, dropped = reuse.reused_rows(previous, [learned, truth, fixed])
    assert sorted(kept) == [1, 2]
    (line,) = dropped
    assert line.startswith("learned (planner:smc,model=")
    assert line.endswith(
        ": run again, its episodes ran at precision bf16, auto is fp32 on this machine"
    )


def test_resume_with_more_episodes_adds_them_to_the_kept_rows(tmp_path, mbrl):
    """2 episodes, then --resume --episodes 4: the kept rows' two episodes stay (their records
    untouched), episodes 2-3 run, and the rows equal a 4-episode run's (episode i's seed is (seed, i))."""
    out, fresh = tmp_path / "r", tmp_path / "fresh"
    code, _, err = mbrl(*POINT, *SMALL, "--planner", "smc,cem", "--out", out)
    assert code == 0, err
    doc = json.loads((out / "results.json").read_text())
    for row in doc["rows"]:
        for rec in row["per_episode"]:
            rec["kept_marker"] = True
    (out / "results.json").write_text(json.dumps(doc))
    more = [*SMALL[:2], "--episodes", "4", *SMALL[4:]]
    code, stdout, err = mbrl(*POINT, *more, "--planner", "smc,cem", "--resume", "--out", out)
    assert code == 0, err
    said = " ".join((stdout + err).split())  # the console wraps long lines
    assert "2 of 2 rows kept" in said and "(2 of them extended to 4 episodes), 2 to run" in said
    code, _, err = mbrl(*POINT, *more, "--planner", "smc,cem", "--out", fresh)
    assert code == 0, err
    grown = json.loads((out / "results.json").read_text())
    direct = json.loads((fresh / "results.json").read_text())
    assert grown["episodes_per_row"] == 4
    for row, other in zip(grown["rows"], direct["rows"]):
        assert row["episodes"] == 4 and [r["episode"] for r in row["per_episode"]] == [0, 1, 2, 3]
        assert [r.get("kept_marker") for r in row["per_episode"]] == [True, True, None, None]
        assert [r["return"] for r in row["per_episode"]] == [
            r["return"] for r in other["per_episode"]
        ]
        assert row["return"] == other["return"] and row["reused"]["episodes"] == 2
    assert "their first 2 episodes (the rest run later)" in (out / "results.md").read_text()
    # a third resume at 4 keeps the rows whole and runs nothing
    code, stdout, err = mbrl(*POINT, *more, "--planner", "smc,cem", "--resume", "--out", out)
    said = " ".join((stdout + err).split())
    assert (
        code == 0 and "2 of 2 rows kept" in said and "extended" not in said and "0 to run" in said
    )
