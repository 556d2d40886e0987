"""`--wandb PROJECT` (cli/wandb_sink.py) in W&B's offline mode: the history rows read back from the
run's own transaction log (run-ID.wandb, parsed with wandb's protobuf Record) hold exactly
metrics.jsonl's numbers (finetune) / the training history (train-model)."""

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.stages.finetune import read_metrics
from tests.cli.test_tensorboard import TINY

pytest.importorskip("wandb")


def _history(wandb_dir: Path) -> list[dict]:
    """The history rows (W&B's own `_step`, `_runtime`, `_timestamp` left out) of the one offline
    run under `wandb_dir`. The file is LevelDB's log format behind W&B's 7-byte header: 32 KiB
    blocks of chunks (crc32, length, type 1 full / 2 first / 3 middle / 4 last), no chunk header
    in a block's last 6 bytes; wandb reads it only in its Go core, so the chunks are joined here."""
    from wandb.proto import wandb_internal_pb2

    (path,) = wandb_dir.glob("wandb/offline-run-*/run-*.wandb")
    data, pos, parts, rows = path.read_bytes(), 7, b"", []
    assert data[:7] == b":W&B\xe1\xbe\x00"
    while pos + 7 <= len(data):
        if 32768 - pos % 32768 < 7:
            pos += 32768 - pos % 32768
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        parts, pos = parts + data[pos + 7 : pos + 7 + length], pos + 7 + length
        if kind in (1, 4):
            record = wandb_internal_pb2.Record.FromString(parts)
            parts = b""
            if record.WhichOneof("record_type") == "history":
                row = {
                    i.key or "/".join(i.nested_key): json.loads(i.value_json)
                    for i in record.history.item
                }
                rows.append({k: v for k, v in row.items() if not k.startswith("_")})
    return rows


def _expected(records, kind_of, step_key):
    """One row per record: its numbers as KIND/KEY (not bools, nulls, lists, wall_time), its step;
    finetune's closing "finished" record is an end marker, not logged."""
    return [
        {
            **{
                f"{kind_of(r)}/{k}": v
                for k, v in r.items()
                if k not in ("kind", "wall_time", "env_steps", "step")
                and isinstance(v, (int, float))
                and not isinstance(v, bool)
            },
            step_key: r[step_key],
        }
        for r in records
        if r.get("kind") != "finished"
    ]


def _mbrl(tmp_path, *args):
    """`mbrl ARGS` in a child process in W&B's offline mode, writing under tmp_path/wb: wandb reads
    its settings once per process and completes the offline run file when its service exits."""
    env = dict(
        os.environ,
        OMP_NUM_THREADS="1",
        WANDB_MODE="offline",
        WANDB_SILENT="true",
        WANDB_DIR=str(tmp_path / "wb"),
    )
    (tmp_path / "wb").mkdir()
    done = subprocess.run(
        [sys.executable, "-m", "cli", *map(str, args)], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    return tmp_path / "wb"


def test_finetune_rows_equal_metrics_jsonl(tmp_path):
    run = tmp_path / "run"
    wandb_dir = _mbrl(tmp_path, "finetune", *TINY, "--out", run, "--wandb", "mbrl-test")
    records = list(read_metrics(run / "metrics.jsonl"))
    rows = _history(wandb_dir)
    assert rows == _expected(records, lambda r: r["kind"], "env_steps")
    assert {"eval/return_mean", "episode/return", "learner/critic_loss"} <= set().union(*rows)


def test_train_model_rows_equal_its_history(tmp_path):
    from mbrl_tools.stages.collect import collect

    log = tmp_path / "ant.h5"
    collect("ant-walk-forward", "gaussian:1.0", 4, log, seed=0, task_config={"episode_steps": 20})
    wandb_dir = _mbrl(
        tmp_path,
        *("train-model", "--task", "ant-walk-forward", "--data", log, "--out", tmp_path / "m.pt"),
        *("--hidden", "16", "--batch-size", "16", "--seq-len", "4", "--eval-every", "10"),
        *("--steps", "30", "--validation-fraction", "0.5", "--wandb", "mbrl-test"),
    )
    history = load_checkpoint(tmp_path / "m.pt", "dynamics-model")["metadata"]["training"][
        "history"
    ]
    assert [h["step"] for h in history] == [10, 20, 30]
    assert _history(wandb_dir) == _expected(history, lambda r: "train", "step")


def test_a_missing_wandb_is_one_line_naming_the_extra(mbrl, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` raises ImportError
    code, out, err = mbrl("finetune", *TINY, "--out", tmp_path / "run", "--wandb", "p")
    assert (code, out) == (2, "") and not (tmp_path / "run").exists()
    assert err == "error: --wandb needs the wandb package: pip install -e '.[wandb]'\n"
    code, _, err = mbrl("collect", "--wandb", "p")
    assert code == 2 and "No such option: --wandb" in err
