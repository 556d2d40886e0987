"""`--tensorboard DIR` (cli/tensorboard.py): the event file, read back by TensorBoard's own reader,
holds exactly metrics.jsonl's numbers (finetune) / the training history (train-model)."""

import numpy as np
from tensorboard.backend.event_processing.event_accumulator import SCALARS, EventAccumulator

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.stages.finetune import read_metrics

TINY = [
    "--task",
    "walker-walk",
    "--variant",
    "mpo",
    "--episode-steps",
    "50",
    "--critic-hidden",
    "32,32",
    "--policy-hidden",
    "32,32",
    "--batch-size",
    "16",
    "--sequence-length",
    "5",
    "--min-replay",
    "100",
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


def _events(logdir):
    """{tag: [(step, value), ...]} as TensorBoard reads them."""
    events = EventAccumulator(str(logdir), size_guidance={SCALARS: 0})
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def _expected(records, kind_of, step_key):
    """Every number of every record (not bools, nulls, lists, wall_time or the step itself), as float32;
    finetune's closing "finished" record is an end marker, not written as scalars."""
    out = {}
    for r in records:
        if r.get("kind") == "finished":
            continue
        for key, value in r.items():
            if (
                key in ("kind", "wall_time", step_key)
                or isinstance(value, bool)
                or not isinstance(value, (int, float))
            ):
                continue
            out.setdefault(f"{kind_of(r)}/{key}", []).append(
                (r[step_key], float(np.float32(value)))
            )
    return out


def test_finetune_events_equal_metrics_jsonl(mbrl, tmp_path):
    run, logdir = tmp_path / "run", tmp_path / "tb"
    code, _, err = mbrl("finetune", *TINY, "--out", run, "--tensorboard", logdir)
    assert code == 0, err
    records = list(read_metrics(run / "metrics.jsonl"))
    expected = _expected(records, lambda r: r["kind"], "env_steps")
    assert {
        "eval/return_mean",
        "episode/return",
        "learner/critic_loss",
        "learner/learner_steps",
    } <= set(expected)
    assert _events(logdir) == expected
    assert (
        len(expected["episode/return"]) == 3 and len(expected["eval/return_mean"]) == 3
    )  # env 0, 100, 150

    # the directory now holds this run's events: another run into it is refused before any work
    code, out, err = mbrl("finetune", *TINY, "--out", tmp_path / "other", "--tensorboard", logdir)
    assert (code, out) == (2, "") and err == (
        f"error: --tensorboard {logdir} holds event files of an earlier run; "
        "pass --resume to continue them, --force to replace them, or give "
        "another directory\n"
    )
    assert not (tmp_path / "other").exists()


def test_a_resumed_finetune_continues_its_events(mbrl, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the first run goes to finetune's default directory
    run, logdir = tmp_path / "runs" / "walker-walk-mpo-seed3", tmp_path / "tb"
    short = [a if a != "150" else "100" for a in TINY]
    code, _, err = mbrl("finetune", *short, "--tensorboard", logdir)
    assert code == 0, err
    code, _, err = mbrl("finetune", *TINY, "--out", run, "--tensorboard", logdir, "--resume")
    assert code == 0, err
    records = list(read_metrics(run / "metrics.jsonl"))
    assert max(r["env_steps"] for r in records) == 150
    assert _events(logdir) == _expected(records, lambda r: r["kind"], "env_steps")
    assert len(list(logdir.glob("events.out.tfevents.*"))) == 2


def test_train_model_events_equal_its_history_and_force_replaces_them(mbrl, tmp_path):
    from mbrl_tools.stages.collect import collect

    log = tmp_path / "ant.h5"
    collect("ant-walk-forward", "gaussian:1.0", 4, log, seed=0, task_config={"episode_steps": 20})
    args = [
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        log,
        "--out",
        tmp_path / "m.pt",
        "--hidden",
        "16",
        "--batch-size",
        "16",
        "--seq-len",
        "4",
        "--eval-every",
        "10",
        "--steps",
        "30",
        "--validation-fraction",
        "0.5",
        "--tensorboard",
        tmp_path / "tb",
    ]
    for attempt in range(2):  # the second replaces model and events alike
        code, _, err = mbrl(*args, *(["--force"] if attempt else []))
        assert code == 0, err
        history = load_checkpoint(tmp_path / "m.pt", "dynamics-model")["metadata"]["training"][
            "history"
        ]
        assert [h["step"] for h in history] == [10, 20, 30]
        expected = _expected(history, lambda r: "train", "step")
        assert {"train/train_loss", "train/validation_loss"} <= set(expected)
        assert _events(tmp_path / "tb") == expected
        assert len(list((tmp_path / "tb").glob("events.out.tfevents.*"))) == 1


def test_a_file_is_refused_and_the_option_is_only_on_its_commands(mbrl, tmp_path):
    (tmp_path / "f").write_text("")
    code, _, err = mbrl(
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tmp_path / "x.h5",
        "--out",
        tmp_path / "m.pt",
        "--tensorboard",
        tmp_path / "f",
    )
    assert code == 2 and "--tensorboard" in err and err.count("\n") == 1
    code, _, err = mbrl("collect", "--tensorboard", tmp_path / "tb")
    assert code == 2 and "No such option: --tensorboard" in err


def _old_events(logdir):
    """DIR holding one event file of an earlier run (its scalar old/x)."""
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(logdir)) as writer:
        writer.add_scalar("old/x", 1.0, 0)
    return sorted(logdir.glob("events.out.tfevents.*"))


def test_a_refused_force_keeps_the_events_and_a_started_one_replaces_them(mbrl, tmp_path):
    logdir, foreign = tmp_path / "tb", tmp_path / "foreign"
    old = _old_events(logdir)
    foreign.mkdir()
    (foreign / "notes.txt").write_text("not a run's\n")
    line = '{"kind": "eval", "env_steps": 0, "return_mean": 1.5}\n'
    (foreign / "metrics.jsonl").write_text(line)
    code, out, err = mbrl("finetune", *TINY, "--out", foreign, "--tensorboard", logdir, "--force")
    assert code == 2 and out == "" and err.count("\n") == 1 and str(foreign) in err, err
    # refused by the stage's --out check: DIR as it was, nothing of --out's metrics.jsonl written
    assert sorted(logdir.glob("events.out.tfevents.*")) == old
    assert _events(logdir) == {"old/x": [(0, 1.0)]}
    assert sorted(p.name for p in foreign.iterdir()) == ["metrics.jsonl", "notes.txt"]

    run = tmp_path / "run"
    code, _, err = mbrl("finetune", *TINY, "--out", run, "--tensorboard", logdir, "--force")
    assert code == 0, err
    assert not any(path.exists() for path in old)
    records = list(read_metrics(run / "metrics.jsonl"))
    assert _events(logdir) == _expected(records, lambda r: r["kind"], "env_steps")


def test_a_missing_tensorboard_package_is_refused_before_any_work(mbrl, tmp_path, monkeypatch):
    import sys

    import pytest

    from cli.tensorboard import check_logdir
    from mbrl_tools.core.errors import MbrlError

    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # its import now fails
    with pytest.raises(MbrlError, match=r"needs the tensorboard package: pip install"):
        check_logdir(tmp_path / "tb", resume=False, force=False)
    run = tmp_path / "run"
    code, out, err = mbrl("finetune", *TINY, "--out", run, "--tensorboard", tmp_path / "tb")
    assert (code, out) == (2, "") and err == (
        "error: --tensorboard needs the tensorboard package: pip install -e '.[tensorboard]'\n"
    )
    assert not run.exists() and not (tmp_path / "tb").exists()


def test_a_write_error_is_warned_once_and_ends_the_events_not_the_run(tmp_path, capsys):
    from cli.tensorboard import MetricsFollower

    metrics, logdir = tmp_path / "metrics.jsonl", tmp_path / "tb"
    metrics.write_text('{"kind": "eval", "env_steps": 0, "return_mean": 1.5}\n')
    follower = MetricsFollower(metrics, logdir, resume=False)
    follower.poll()  # before the stage's start: nothing
    assert not logdir.exists()
    follower.start()
    with open(metrics, "a") as f:
        f.write('{"kind": "eval", "env_steps": 5, "return_\n')  # malformed (a torn write)
    follower.poll()
    with open(metrics, "a") as f:
        f.write('{"kind": "eval", "env_steps": 10, "return_mean": 2.5}\n')
    follower.poll()
    follower.close()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("warning: --tensorboard stopped writing (")
    assert _events(logdir) == {"eval/return_mean": [(0, 1.5)]}
