"""Built-in checkpoints by name (core/builtin.py, `mbrl checkpoints`), checkout mode: the names
resolve to the repository's checkpoints/ files, inside specs too, and every command takes them."""

import json
from pathlib import Path

import pytest

from mbrl_tools.core import builtin
from mbrl_tools.core.artifacts import file_sha256, load_checkpoint
from mbrl_tools.core.errors import MbrlError

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "checkpoints" / "ant-walk"


def test_names_resolve_to_the_shipped_files():
    assert builtin.root() == ROOT / "checkpoints"
    assert [e.name for e in builtin.available()] == [
        "builtin:ant-gttp",
        "builtin:ant-gttp/policy",
        "builtin:ant-gttp/proposal",
        "builtin:ant-walk",
        "builtin:ant-walk/proposal-backward",
        "builtin:ant-walk/proposal-forward",
    ]
    assert builtin.resolve("builtin:ant-walk") == str(SHIPPED / "model.pt")
    assert builtin.resolve("builtin:ant-walk/model") == str(SHIPPED / "model.pt")
    assert builtin.resolve("builtin:ant-walk/proposal-forward") == str(
        SHIPPED / "proposal-forward.pt"
    )
    assert builtin.resolve("runs/m.pt") == "runs/m.pt"  # not a name: unchanged
    assert (
        load_checkpoint("builtin:ant-walk/proposal-backward")["metadata"]["task"]
        == "ant-walk-backward"
    )


def test_an_unknown_name_is_one_line_listing_the_known_ones():
    with pytest.raises(MbrlError) as err:
        builtin.resolve("builtin:ant-run")
    message = str(err.value)
    assert "\n" not in message and "'builtin:ant-run'" in message
    assert (
        "known: builtin:ant-gttp, builtin:ant-gttp/policy, builtin:ant-gttp/proposal, "
        "builtin:ant-walk, builtin:ant-walk/proposal-backward, builtin:ant-walk/proposal-forward"
        in message
    )


def test_names_expand_inside_specs_but_never_in_out():
    model, forward = str(SHIPPED / "model.pt"), str(SHIPPED / "proposal-forward.pt")
    args = [
        "--model",
        "ground-truth,builtin:ant-walk",
        "--proposal=builtin:ant-walk/proposal-forward",
        "--policy",
        "planner:smc,model=builtin:ant-walk,proposal=builtin:ant-walk/proposal-forward",
        "checkpoint:builtin:ant-walk/proposal-forward",
        "--out",
        "builtin:ant-walk",
        "dir/builtin:x",
    ]
    assert builtin.expand_args(args) == [
        "--model",
        f"ground-truth,{model}",
        f"--proposal={forward}",
        "--policy",
        f"planner:smc,model={model},proposal={forward}",
        f"checkpoint:{forward}",
        "--out",
        "builtin:ant-walk",
        "dir/builtin:x",
    ]


def test_mbrl_checkpoints_lists_name_kind_task_size_and_what(mbrl):
    code, out, err = mbrl("checkpoints", "--json")
    assert code == 0, err
    rows = {r["name"]: r for r in json.loads(out)["checkpoints"]}
    assert rows["builtin:ant-walk"]["kind"] == "dynamics-model"
    assert rows["builtin:ant-walk/proposal-forward"]["kind"] == "proposal"
    assert rows["builtin:ant-walk/proposal-backward"]["task"] == "ant-walk-backward"
    assert rows["builtin:ant-walk"]["size"] == (SHIPPED / "model.pt").stat().st_size
    assert "StructuredDynamics" in rows["builtin:ant-walk"]["description"]
    code, out, err = mbrl("checkpoints")
    assert code == 0, err
    megabytes = (SHIPPED / "model.pt").stat().st_size / 1e6  # in MB, as the table prints it
    assert out.splitlines()[0].split()[:4] == [
        "builtin:ant-gttp",
        "dynamics-model",
        "ant-gttp",
        "2.6",
    ]
    assert [
        line.split()[:4] for line in out.splitlines() if line.startswith("builtin:ant-walk ")
    ] == [["builtin:ant-walk", "dynamics-model", "ant-walk-forward", f"{megabytes:.1f}"]]
    assert rows["builtin:ant-gttp/proposal"]["kind"] == "proposal"
    assert max(len(line) for line in out.splitlines()) <= 80  # a terminal's width


def test_plan_eval_takes_builtin_names_and_records_the_files(tmp_path, mbrl):
    out = tmp_path / "r"
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--planner",
        "smc",
        "--model",
        "builtin:ant-walk",
        "--proposal",
        "builtin:ant-walk/proposal-forward",
        "--episodes",
        "1",
        "--episode-steps",
        "3",
        "--samples",
        "8",
        "--horizon",
        "2",
        "--precision",
        "fp32",
        "--out",
        out,
    )
    assert code == 0, err
    results = json.loads((out / "results.json").read_text())
    (row,) = results["rows"]
    assert row["model"] == str(SHIPPED / "model.pt") and row["proposal"] == str(
        SHIPPED / "proposal-forward.pt"
    )
    text = json.dumps(results)
    assert (
        file_sha256(SHIPPED / "model.pt") in text
        and file_sha256(SHIPPED / "proposal-forward.pt") in text
    )
    code, _, err = mbrl(
        "plan-eval",
        "--task",
        "ant-walk-forward",
        "--model",
        "builtin:ant-walk/nope",
        "--out",
        tmp_path / "bad",
    )
    assert code == 2 and err.startswith(
        "error: unknown built-in checkpoint 'builtin:ant-walk/nope'; known: "
    )
    assert not (tmp_path / "bad").exists()
