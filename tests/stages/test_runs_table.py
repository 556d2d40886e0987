"""`mbrl runs-table`: final and AUC returns with standard errors, on hand-computed numbers."""

import json
import math

import pytest

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.stages.runs_table import curve_auc, mean_stderr, summarize


def _run(root, name, variant, seed, episodes, evals, transfer=None, task="point-mass-reach"):
    run = root / name
    run.mkdir(parents=True)
    lines = [{"kind": "episode", "env_steps": x, "return": y} for x, y in episodes]
    lines += [{"kind": "learner", "env_steps": 100, "learner_steps": 10, "critic_loss": 1.0}]
    lines += [{"kind": "eval", "env_steps": x, "return_mean": y, "returns": [y]} for x, y in evals]
    (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    meta = {
        "kind": "run",
        "task": task,
        "variant": variant,
        "seed": seed,
        "config": {},
        "parents": [],
    }
    if transfer is not None:
        meta["transfer"] = transfer
    (run / "run.json").write_text(json.dumps(meta))
    return run


@pytest.fixture
def two_seeds(tmp_path):
    a = _run(
        tmp_path,
        "a0",
        "mpc-mpo-bc",
        0,
        [(100, 1.0), (200, 3.0), (300, 2.0)],
        [(0, 0.0), (300, 4.0)],
    )
    b = _run(
        tmp_path,
        "a1",
        "mpc-mpo-bc",
        1,
        [(100, 3.0), (200, 5.0), (300, 4.0)],
        [(0, 2.0), (300, 2.0)],
    )
    return a, b


def test_auc_and_standard_error_by_hand():
    assert curve_auc([[100, 1.0], [200, 3.0], [300, 2.0]]) == pytest.approx(
        (100 * 2 + 100 * 2.5) / 200
    )  # 2.25
    assert curve_auc([[0, 0.0], [300, 4.0]]) == pytest.approx(2.0)
    assert curve_auc([[50, 7.0]]) == 7.0 and curve_auc([]) is None
    stats = mean_stderr([2.5, 4.5])
    assert stats == {"mean": 3.5, "stderr": pytest.approx(1.0), "n": 2}
    three = mean_stderr([1.0, 2.0, 6.0])  # std (ddof 1) = sqrt(7), / sqrt(3)
    assert three["stderr"] == pytest.approx(math.sqrt(7.0) / math.sqrt(3.0))
    assert mean_stderr([5.0]) == {"mean": 5.0, "stderr": None, "n": 1}
    assert mean_stderr([None, float("nan")])["mean"] is None


def test_a_group_of_seeds(two_seeds):
    table = summarize(two_seeds, final_episodes=2)
    (row,) = table["rows"]
    assert row["label"] == "mpc-mpo-bc" and row["seeds"] == [0, 1] and row["env_steps"] == 300
    per_run = [
        (v["actor_final"], v["actor_auc"], v["policy_final"], v["policy_auc"]) for v in row["runs"]
    ]
    assert per_run == [(2.5, 2.25, 4.0, 2.0), (4.5, 4.25, 2.0, 2.0)]
    assert row["actor_final"] == {"mean": 3.5, "stderr": pytest.approx(1.0), "n": 2}
    assert row["actor_auc"] == {"mean": 3.25, "stderr": pytest.approx(1.0), "n": 2}
    assert row["policy_final"] == {"mean": 3.0, "stderr": pytest.approx(1.0), "n": 2}
    assert row["policy_auc"] == {"mean": 2.0, "stderr": 0.0, "n": 2}


def test_max_env_steps_cuts_every_run_there(two_seeds):
    """--max-env-steps 200: episodes and evaluations after 200 env steps are left out."""
    (row,) = summarize(two_seeds, final_episodes=2, max_env_steps=200)["rows"]
    assert row["env_steps"] == 200
    per_run = [(v["actor_final"], v["actor_auc"], v["policy_final"]) for v in row["runs"]]
    assert per_run == [
        (2.0, 2.0, 0.0),
        (4.0, 4.0, 2.0),
    ]  # (1+3)/2, trapezoid 100..200, eval at 0 only
    with pytest.raises(MbrlError, match="--max-env-steps must be at least 1"):
        summarize(two_seeds, max_env_steps=0)


def test_groups_keep_input_order_and_name_transfer_rows(tmp_path, two_seeds):
    frozen = _run(
        tmp_path,
        "f0",
        "mpc-mpo-bc",
        0,
        [(100, 9.0)],
        [],
        transfer={"mode": "frozen", "variant": "mpc-mpo-bc", "proposal": {"path": "p.pt"}},
    )
    mpo = _run(tmp_path, "m0", "mpo", 0, [(100, -1.0), (300, 1.0)], [(0, 0.0)])
    table = summarize([frozen, *two_seeds, mpo])
    assert [r["label"] for r in table["rows"]] == [
        "mpc-mpo-bc +frozen +proposal",
        "mpc-mpo-bc",
        "mpo",
    ]
    first = table["rows"][0]
    assert first["actor_final"] == {"mean": 9.0, "stderr": None, "n": 1}
    assert first["policy_final"]["mean"] is None  # no evaluation yet
    assert (
        table["rows"][2]["actor_final"]["mean"] == 0.0
    )  # fewer episodes than final_episodes: all of them


def test_bad_inputs_are_one_line(tmp_path, two_seeds):
    with pytest.raises(MbrlError, match="given twice"):
        summarize([two_seeds[0], two_seeds[0]])
    with pytest.raises(MbrlError, match="not a run directory"):
        summarize([tmp_path])
    with pytest.raises(MbrlError, match="final-episodes"):
        summarize(two_seeds, final_episodes=0)


def test_cli_writes_the_table_and_plot_and_never_overwrites_silently(tmp_path, two_seeds, mbrl):
    out = tmp_path / "table"
    code, stdout, err = mbrl("runs-table", *two_seeds, "--out", out, "--final-episodes", "2")
    assert code == 0, err
    assert (
        "| point-mass-reach | mpc-mpo-bc | 2 | 300 | 3.50 ± 1.00 | 3.25 ± 1.00 | 3.00 ± 1.00 | 2.00 ± 0.00 |"
        in stdout
    )
    doc = json.loads((out / "table.json").read_text())
    assert doc["rows"][0]["actor_auc"]["mean"] == 3.25
    assert {p["path"].split("/")[-1] for p in doc["metadata"]["parents"]} == {
        "run.json",
        "metrics.jsonl",
    }
    assert (out / "table.md").read_text() in stdout
    assert (out / "curves.png").stat().st_size > 0 and (out / "curves.png.json").exists()
    code, _, err = mbrl("runs-table", *two_seeds, "--out", out)
    assert code == 2 and "exists" in err and "--force" in err
    assert mbrl("runs-table", *two_seeds, "--out", out, "--force")[0] == 0


def test_a_table_being_written_by_another_process_is_refused(tmp_path, two_seeds, mbrl):
    """One writer per output directory (issue 30): while another holds --out's lock, nothing is written."""
    from mbrl_tools.core.outputs import OutputLock

    out = tmp_path / "table"
    with OutputLock(out):
        code, _, err = mbrl("runs-table", *two_seeds, "--out", out)
    assert code == 2 and "another mbrl process is writing it" in err and err.count("\n") == 1, err
    assert not out.exists()
    assert mbrl("runs-table", *two_seeds, "--out", out)[0] == 0  # released


def test_gttp_runs_get_targets_reached_columns(tmp_path):
    """Episode records with targets_reached (GTTP): final and AUC of targets per episode, by hand;
    runs of other tasks keep the four return columns only."""
    from mbrl_tools.stages.runs_table import markdown

    run = _run(
        tmp_path,
        "g0",
        "mpo-bc",
        0,
        [(100, 1.0), (200, 3.0), (300, 2.0)],
        [(0, 0.0)],
        task="ant-gttp",
    )
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    for line, reached in zip([r for r in lines if r["kind"] == "episode"], (0, 2, 4)):
        line["targets_reached"] = reached
    (run / "metrics.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    table = summarize([run], final_episodes=2)
    (row,) = table["rows"]
    assert row["runs"][0]["targets_final"] == 3.0  # last two episodes: 2, 4
    assert row["runs"][0]["targets_auc"] == pytest.approx((100 * 1 + 100 * 3) / 200)
    assert "targets final" in markdown(table) and "3.00" in markdown(table)
    other = _run(tmp_path, "p0", "mpo", 0, [(100, 1.0)], [(0, 0.0)])
    assert "targets" not in markdown(summarize([other]))


def test_two_runs_of_one_seed_in_a_row_are_refused_naming_what_differs(tmp_path):
    a = _run(tmp_path, "b64", "mpo", 0, [(100, 1.0)], [(0, 0.0)])
    b = _run(tmp_path, "b256", "mpo", 0, [(100, 2.0)], [(0, 0.0)])
    for run, batch in ((a, 64), (b, 256)):
        meta = json.loads((run / "run.json").read_text())
        meta["config"] = {"batch_size": batch, "seed": 0}
        (run / "run.json").write_text(json.dumps(meta))
    with pytest.raises(
        MbrlError, match="both seed 0 of point-mass-reach mpo .they differ in batch_size"
    ) as info:
        summarize([a, b])
    assert "\n" not in str(info.value)


def test_seeds_asked_mark_a_row_short_of_seeds(tmp_path):
    """transfer-compare's rows are asked for the same seeds: a row with fewer is counted "n of N" and
    marked incomplete (its statistics over the seeds it has); without seeds_asked, nothing changes."""
    from mbrl_tools.stages.runs_table import markdown
    from tests.stages.conftest import write_run

    runs = [write_run(tmp_path, "ant-walk-forward", "mpo", s) for s in (0, 1)]
    runs.append(write_run(tmp_path, "ant-walk-forward", "mpc-mpo-bc", 0))
    plain = summarize(runs)
    assert "seeds_asked" not in plain and all("complete" not in row for row in plain["rows"])
    assert "| ant-walk-forward | mpo | 2 | 3000 |" in markdown(plain)
    table = summarize(runs, seeds_asked=[0, 1])
    mpo, mpc = table["rows"]
    assert (mpo["complete"], mpo["missing_seeds"]) == (True, [])
    assert (mpc["complete"], mpc["missing_seeds"], mpc["actor_final"]["n"]) == (False, [1], 1)
    text = markdown(table)
    assert "| ant-walk-forward | mpo | 2 of 2 | 3000 |" in text
    assert "| ant-walk-forward | mpc-mpo-bc | 1 of 2, incomplete | 3000 |" in text
    assert "seeds: finished of the 2 asked (0, 1)" in text


def test_a_statistic_over_fewer_seeds_than_its_row_says_so(tmp_path):
    """A seed with no evaluations (or a non-finite value) leaves the policy columns over the other
    seed: the cell names "1 of 2 seeds", never a bare mean read as the row's."""
    from mbrl_tools.stages.runs_table import markdown

    a = _run(tmp_path, "a0", "mpc-mpo-bc", 0, [(100, 1.0), (200, 3.0)], [(200, 4.0)])
    b = _run(tmp_path, "a1", "mpc-mpo-bc", 1, [(100, 3.0), (200, 5.0)], [])
    table = summarize([a, b], final_episodes=2)
    (row,) = table["rows"]
    assert row["actor_final"]["n"] == 2
    assert row["policy_final"] == {"mean": 4.0, "stderr": None, "n": 1}
    (line,) = [x for x in markdown(table).splitlines() if x.startswith("| point-mass-reach |")]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[4] == "3.00 ± 1.00"  # actor final: both seeds
    assert cells[6] == "4.00 (1 of 2 seeds)" and cells[7] == "4.00 (1 of 2 seeds)"
