"""metrics.jsonl's one reader: a cut last line is skipped, any other bad line refused, by every stage that reads it."""

import json
from pathlib import Path

import pytest

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.runs.metrics import MetricsLog, read_metrics
from mbrl_tools.stages import plots, transfer_compare

RECORDS = [
    {"kind": "episode", "env_steps": 50, "return": 1.0, "length": 50},
    {
        "kind": "eval",
        "env_steps": 50,
        "learner_steps": 6,
        "return_mean": 2.5,
        "returns": [2.0, 3.0],
    },
    {"kind": "model", "env_steps": 100, "learner_steps": 12, "model_error_h1": 0.5},
    {"kind": "eval", "env_steps": 100, "learner_steps": 12, "return_mean": 4.0, "returns": [4.0]},
]


def _run(tmp_path: Path, tail: str) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in RECORDS) + tail)
    (run / "run.json").write_text(
        json.dumps(
            {
                "kind": "run",
                "task": "point-mass-reach",
                "variant": "mpo",
                "seed": 0,
                "config": {"steps": 100},
            }
        )
    )
    return run


def test_a_cut_last_line_is_skipped_the_same_by_every_reader(tmp_path):
    run = _run(
        tmp_path, '{"kind": "eval", "env_steps": 150, "return_me'
    )  # killed mid-line: no newline
    assert list(read_metrics(run / "metrics.jsonl")) == RECORDS
    assert list(read_metrics(run / "metrics.jsonl", kind="eval")) == [RECORDS[1], RECORDS[3]]
    assert plots.load_run(run).policy.tolist() == [[50.0, 2.5], [100.0, 4.0]]
    assert plots.model_records(run) == [RECORDS[2]]
    assert transfer_compare.run_progress(run) == (100, 100)


@pytest.mark.parametrize(
    "tail",
    [
        'not json\n{"kind": "eval", "env_steps": 150, "return_mean": 1}\n',
        "[1, 2]\n",
        "{cut but terminated\n",
    ],
)
def test_a_bad_line_that_is_not_a_cut_last_line_is_refused_by_every_reader(tmp_path, tail):
    run = _run(tmp_path, tail)
    line = f"{run / 'metrics.jsonl'}:{len(RECORDS) + 1}: not a JSON object"
    for read in (
        lambda: list(read_metrics(run / "metrics.jsonl")),
        lambda: plots.load_run(run),
        lambda: plots.model_records(run),
        lambda: transfer_compare.run_progress(run),
    ):
        with pytest.raises(MbrlError) as err:
            read()
        assert str(err.value) == line


def test_metrics_log_resume_keeps_the_checkpoint_lines_and_drops_a_half_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    log = MetricsLog(path)
    for r in RECORDS:
        log.write(r)
    log.close()
    assert log.lines == 4
    with open(path, "a") as f:
        f.write('{"kind": "episo')  # a kill mid-write after the checkpoint that counted 2 lines
    log = MetricsLog(path, keep_lines=2)
    log.write(RECORDS[3])
    log.close()
    assert list(read_metrics(path)) == [RECORDS[0], RECORDS[1], RECORDS[3]]
    with pytest.raises(MbrlError, match="has 4 lines, the checkpoint counted 9"):
        MetricsLog(path, keep_lines=9)
