"""`mbrl rerun RUN --out NEW` (cli/rerun.py): a run re-made from its run.json gives the same
metrics.jsonl (wall times aside) at --precision fp32, with the --config-file text it recorded."""

import json

from mbrl_tools.core.artifacts import file_sha256
from mbrl_tools.stages.finetune import read_metrics

# tests/stages/test_finetune.py's tiny walker run, half of it from a config file
FILE = {
    "task": "walker-walk",
    "variant": "mpo",
    "episode-steps": 50,
    "critic-hidden": "32,32",
    "policy-hidden": "32,32",
    "batch-size": 16,
    "sequence-length": 5,
    "min-replay": 100,
}
ARGS = [
    "--eval-every",
    "100",
    "--eval-episodes",
    "2",
    "--metrics-every",
    "5",
    "--seed",
    "3",
    "--precision",
    "fp32",
    "--steps",
    "150",
]


def _without_wall_times(path):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in read_metrics(path)]


def test_a_rerun_finetune_gives_the_same_metrics(mbrl, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.json").write_text(json.dumps(FILE))
    code, _, err = mbrl("finetune", "--config-file", "tiny.json", *ARGS, "--out", "a")
    assert code == 0, err
    original = json.loads((tmp_path / "a" / "run.json").read_text())
    assert (
        original["command"]
        == "mbrl finetune --config-file tiny.json " + " ".join(ARGS) + " --out a"
    )
    assert original["config_file"]["options"] == FILE and original["config"]["batch_size"] == 16

    # the file changes after the run: the re-made run uses the text the run recorded
    (tmp_path / "tiny.json").write_text(json.dumps({**FILE, "batch-size": 32}))
    code, _, err = mbrl("rerun", "a", "--out", "b")
    assert code == 0, err
    assert "re-running a/run.json: mbrl finetune --config-file " in err
    records = _without_wall_times(tmp_path / "a" / "metrics.jsonl")
    assert len(records) == 10 and [r["kind"] for r in records].count("learner") == 3  # + "finished"
    assert _without_wall_times(tmp_path / "b" / "metrics.jsonl") == records
    remade = json.loads((tmp_path / "b" / "run.json").read_text())
    assert {k: v for k, v in remade["config"].items() if k != "out"} == {
        k: v for k, v in original["config"].items() if k != "out"
    }
    assert remade["config_file"]["text"] == original["config_file"]["text"]
    assert remade["rerun_of"] == {
        "path": "a/run.json",
        "kind": "run",
        "sha256": file_sha256(tmp_path / "a" / "run.json"),
    }
    assert remade["command"].endswith(" ".join(ARGS) + " --out b")

    # b exists now: refused in one line; --dry-run prints the command and runs nothing
    code, out, err = mbrl("rerun", "a", "--out", "b")
    assert (code, out, err) == (2, "", "error: --out b exists; pass --force to replace it\n")
    (tmp_path / "tiny.json").write_text(
        json.dumps(FILE)
    )  # the recorded text again: the file itself is used
    code, out, _ = mbrl("rerun", "a", "--out", "c", "--dry-run")
    assert (
        code == 0
        and out == "mbrl finetune --config-file tiny.json " + " ".join(ARGS) + " --out c\n"
    )
    assert not (tmp_path / "c").exists()


def test_records_that_cannot_be_rerun_are_refused_in_one_line(mbrl, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = mbrl("rerun", "nowhere", "--out", "b")
    assert code == 2 and err == (
        "error: nowhere: no run.json (give a run directory of finetune / transfer, "
        "or its run.json)\n"
    )
    (tmp_path / "r").mkdir()
    for content, message in [
        ("{", "r/run.json: unreadable ("),
        ('{"kind": "run"}', "r/run.json: records no command to run again"),
        (
            '{"command": "python train.py --out x"}',
            "r/run.json: its command 'python train.py --out x' is not an mbrl stage command",
        ),
        (
            '{"command": "mbrl finetune --task point-mass-reach"}',
            "r/run.json: its command has no --out to replace",
        ),
        (
            '{"command": "mbrl finetune --config-file c.yaml --out r"}',
            "r/run.json: its command read --config-file "
            "c.yaml but the record lacks the file's text",
        ),
    ]:
        (tmp_path / "r" / "run.json").write_text(content)
        code, out, err = mbrl("rerun", "r", "--out", "b")
        assert (
            code == 2 and out == "" and err.startswith("error: " + message) and err.count("\n") == 1
        ), err
    code, _, err = mbrl("rerun", "r", "--out", "r")
    assert code == 2 and "--out r exists" in err
    code, _, err = mbrl("rerun", "r", "--out", "r", "--force")
    assert code == 2 and err == "error: --out r is the run being re-made; give another directory\n"


def _record(tmp_path, command, **extra):
    (tmp_path / "r").mkdir(exist_ok=True)
    (tmp_path / "r" / "run.json").write_text(json.dumps({"command": command, **extra}))


def test_a_recorded_tensorboard_dir_is_dropped_unless_one_is_given(mbrl, tmp_path, monkeypatch):
    """The original run's --tensorboard DIR holds its event files: a re-made run must not write
    (or, with --force, delete) them; it writes events only where the rerun is told to."""
    monkeypatch.chdir(tmp_path)
    _record(tmp_path, "mbrl finetune --task walker-walk --tensorboard tb --out r --steps 5")
    code, out, err = mbrl("rerun", "r", "--out", "b", "--dry-run")
    assert (code, out) == (0, "mbrl finetune --task walker-walk --steps 5 --out b\n"), err
    code, out, err = mbrl("rerun", "r", "--out", "b", "--tensorboard", "tb2", "--dry-run")
    assert code == 0 and out == (
        "mbrl finetune --task walker-walk --steps 5 --out b --tensorboard tb2\n"
    ), err
    _record(tmp_path, "mbrl finetune --task walker-walk --tensorboard=tb --out r")
    code, out, err = mbrl("rerun", "r", "--out", "b", "--force", "--dry-run")
    assert (code, out) == (0, "mbrl finetune --task walker-walk --out b --force\n"), err


RESUMED_CONFIG = {"steps": 200, "actors": 1, "compile": False, "device": "cpu", "ray": None}


def test_a_resumed_run_is_remade_in_the_same_sittings(mbrl, tmp_path, monkeypatch):
    """run.json's command is the first sitting's: each resume is made again with --resume and
    the values it gave the options a --resume may change (--steps above all)."""
    monkeypatch.chdir(tmp_path)
    first = "mbrl finetune --task walker-walk --steps 100 --compile --out r --seed 3"
    resumes = [
        {"command": first + " --resume --steps 150", "config": {**RESUMED_CONFIG, "steps": 150}},
        {"config": {**RESUMED_CONFIG, "compile": True}},
    ]
    config = {**RESUMED_CONFIG, "steps": 100, "compile": True}
    _record(tmp_path, first, config=config, resumes=resumes)
    code, out, err = mbrl("rerun", "r", "--out", "b", "--dry-run")
    assert code == 0 and out.splitlines() == [
        "mbrl finetune --task walker-walk --steps 100 --compile --seed 3 --out b",
        "mbrl finetune --task walker-walk --seed 3 --steps 150 --out b --resume",
        "mbrl finetune --task walker-walk --compile --seed 3 --steps 200 --out b --resume",
    ], err
    # a value the command line cannot give, or a resume without its config: one line naming it
    for resumed, message in [
        ({**RESUMED_CONFIG, "ray": None, "device": None}, "its resume 2 of 2 ran with device=None"),
        ("?", "its resume 2 of 2 records no config"),
    ]:
        _record(tmp_path, first, config=config, resumes=[resumes[0], {"config": resumed}])
        code, out, err = mbrl("rerun", "r", "--out", "b", "--dry-run")
        assert code == 2 and out == "" and err.count("\n") == 1
        assert err.startswith("error: r/run.json: " + message), err


def test_a_rerun_of_a_resumed_finetune_gives_the_same_metrics(mbrl, tmp_path, monkeypatch):
    """The first sitting ends off the evaluation grid, with an evaluation of its own: one
    sitting to the last --steps would miss it, and evaluate other episodes after it."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.json").write_text(json.dumps(FILE))
    first = ["finetune", "--config-file", "tiny.json", *ARGS[:-1], "150", "--out", "a"]
    assert mbrl(*first)[0] == 0
    code, _, err = mbrl(*first[:-3], "250", "--out", "a", "--resume")
    assert code == 0, err
    code, _, err = mbrl("rerun", "a", "--out", "b")
    assert code == 0, err
    records = _without_wall_times(tmp_path / "a" / "metrics.jsonl")
    assert [r["env_steps"] for r in records if r["kind"] == "eval"] == [0, 100, 150, 200, 250]
    # the first sitting's "finished" line went with the resume; the run ends with its own
    assert [(r["kind"], r["env_steps"]) for r in records if r["kind"] == "finished"] == [
        ("finished", 250)
    ] and records[-1]["kind"] == "finished"
    assert _without_wall_times(tmp_path / "b" / "metrics.jsonl") == records
    remade = json.loads((tmp_path / "b" / "run.json").read_text())
    assert [r["config"]["steps"] for r in remade["resumes"]] == [250]


def test_rerun_of_records_the_path_relative_to_the_working_directory(mbrl, tmp_path, monkeypatch):
    import cli.main
    from mbrl_tools.core import artifacts

    monkeypatch.chdir(tmp_path)
    _record(tmp_path, "mbrl finetune --task walker-walk --out r")
    seen = []
    monkeypatch.setattr(
        cli.main, "main", lambda args: seen.append(artifacts._INVOCATION["rerun_of"]) or 0
    )
    assert mbrl("rerun", tmp_path / "r", "--out", "b")[0] == 0
    assert [s["path"] for s in seen] == ["r/run.json"]
