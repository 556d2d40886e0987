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
    """Every number of every record (not bools, nulls, lists, wall_time or the step itself), as float32."""
    out = {}
    for r in records:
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
