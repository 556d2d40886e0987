"""Hostile and careless input to every command: one `error: ...` line, exit 2, nothing changed.

Each case runs the CLI in-process (`cli.main.main(argv)`) on a table of bad inputs
(types, ranges, NaN/inf, missing and extra files, wrong artifact kinds, damaged HDF5 logs
and checkpoints) and asserts: exit status 2, exactly one line on stderr starting with
`error: `, no Python traceback, and that no file that existed before (the artifacts
below and the shipped checkpoints) changed (sha256 before and after).
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "checkpoints" / "ant-walk"


def _hashes(*roots: Path) -> dict[str, str]:
    out = {}
    for root in roots:
        for path in sorted(root.rglob("*")):
            if path.is_file():
                out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def arts(tmp_path_factory) -> dict[str, str]:
    """A small good log, damaged copies of it, damaged checkpoints, and awkward paths."""
    import torch

    from mbrl_tools.stages.collect import collect

    d = tmp_path_factory.mktemp("fuzz")
    log = d / "log.h5"
    collect("ant-walk-forward", "gaussian:1.0", 2, log, seed=0, task_config={"episode_steps": 5})

    def damaged(name: str, edit) -> str:
        path = d / name
        shutil.copy(log, path)
        with h5py.File(path, "r+") as f:
            edit(f["episodes"]["000000"])
        return str(path)

    def put_nan(group):
        data = group["observations"]["joints_pos"]
        values = data[()]
        values[2, 3] = np.nan
        data[...] = values

    def cut_actions(group):
        actions = group["actions"][()]
        del group["actions"]
        group.create_dataset("actions", data=actions[:-2])

    a = {"log": str(log), "new": str(d / "new.h5"), "dir": str(d), "missing": str(d / "missing.h5")}
    a["nan_log"] = damaged("nan.h5", put_nan)
    a["short_log"] = damaged("short.h5", cut_actions)
    a["nods_log"] = damaged("nods.h5", lambda g: g.__delitem__("rewards"))
    (d / "empty.h5").write_bytes(b"")
    a["empty"] = str(d / "empty.h5")
    (d / "garbage.h5").write_bytes(np.random.default_rng(0).bytes(4096))
    a["garbage"] = str(d / "garbage.h5")
    (d / "truncated.h5").write_bytes(log.read_bytes()[: log.stat().st_size // 2])
    a["truncated"] = str(d / "truncated.h5")
    (d / "afile").write_text("not a directory")
    a["under_file"] = str(d / "afile" / "x.h5")
    (d / "dir.json").mkdir()
    a["dir_json"] = str(d / "dir.json")
    (d / "results.json").write_text("{}")
    a["results"] = str(d / "results.json")
    (d / "text.pt").write_text("not a checkpoint")
    a["text_pt"] = str(d / "text.pt")
    a["model"] = str(SHIPPED / "model.pt")
    a["proposal"] = str(SHIPPED / "proposal-forward.pt")

    blob = torch.load(SHIPPED / "proposal-forward.pt", map_location="cpu", weights_only=False)
    key = next(k for k, v in blob["state"]["policy"].items() if v.is_floating_point())
    blob["state"]["policy"][key] = blob["state"]["policy"][key].clone().fill_(float("nan"))
    torch.save(blob, d / "nan_proposal.pt")
    a["nan_proposal"] = str(d / "nan_proposal.pt")

    model = torch.load(SHIPPED / "model.pt", map_location="cpu", weights_only=False)
    nometa = dict(model)
    del nometa["metadata"]
    torch.save(nometa, d / "nometa.pt")
    a["nometa"] = str(d / "nometa.pt")
    shape = {**model, "state": {**model["state"], "model": dict(model["state"]["model"])}}
    key = next(iter(shape["state"]["model"]))
    shape["state"]["model"][key] = torch.zeros(3, 3)
    torch.save(shape, d / "badshape.pt")
    a["badshape"] = str(d / "badshape.pt")
    return a


TM = ["train-model", "--task", "ant-walk-forward", "--steps", "2", "--device", "cpu"]
TP = ["train-proposal", "--task", "ant-walk-forward", "--steps", "2", "--device", "cpu"]
ME = ["model-eval", "--device", "cpu", "--baseline-steps", "0"]
CO = ["collect", "--task", "ant-walk-forward", "--episodes", "1", "--episode-steps", "3"]
PE = [
    "plan-eval",
    "--task",
    "ant-walk-forward",
    "--episodes",
    "1",
    "--episode-steps",
    "3",
    "--samples",
    "4",
    "--horizon",
    "2",
]

CASES: list[tuple[str, list[str]]] = [
    # global
    ("unknown command", ["frobnicate"]),
    ("unknown option", ["tasks", "--bogus"]),
    ("unknown task", ["tasks", "--task", "nope"]),
    # collect: options
    ("collect no --task", ["collect", "--episodes", "1", "--out", "{new}"]),
    ("collect unknown task", ["collect", "--task", "nope", "--episodes", "1", "--out", "{new}"]),
    ("collect episodes 0", CO[:4] + ["0", "--out", "{new}"]),
    ("collect episodes -1", CO[:4] + ["-1", "--out", "{new}"]),
    ("collect episodes abc", CO[:4] + ["abc", "--out", "{new}"]),
    ("collect negative seed", CO + ["--seed", "-1", "--out", "{new}"]),
    ("collect workers 0", CO + ["--workers", "0", "--out", "{new}"]),
    ("collect ray nowhere", CO + ["--ray", "nowhere", "--out", "{new}"]),
    ("collect actor-cpus without ray", CO + ["--actor-cpus", "2", "--out", "{new}"]),
    ("collect actor-cpus nan", CO + ["--ray", "local", "--actor-cpus", "nan", "--out", "{new}"]),
    ("collect episode-steps 0", CO[:5] + ["--episode-steps", "0", "--out", "{new}"]),
    ("collect gaussian:inf", CO + ["--policy", "gaussian:inf", "--out", "{new}"]),
    ("collect gaussian:nan", CO + ["--policy", "gaussian:nan", "--out", "{new}"]),
    ("collect gaussian:-1", CO + ["--policy", "gaussian:-1", "--out", "{new}"]),
    ("collect gaussian:abc", CO + ["--policy", "gaussian:abc", "--out", "{new}"]),
    ("collect unknown policy", CO + ["--policy", "bogus:1", "--out", "{new}"]),
    ("collect uniform:3", CO + ["--policy", "uniform:3", "--out", "{new}"]),
    ("collect checkpoint: empty", CO + ["--policy", "checkpoint:", "--out", "{new}"]),
    ("collect checkpoint missing", CO + ["--policy", "checkpoint:{missing}", "--out", "{new}"]),
    ("collect checkpoint text", CO + ["--policy", "checkpoint:{text_pt}", "--out", "{new}"]),
    (
        "collect checkpoint NaN weights",
        CO + ["--policy", "checkpoint:{nan_proposal}", "--out", "{new}"],
    ),
    ("collect checkpoint is a model", CO + ["--policy", "checkpoint:{model}", "--out", "{new}"]),
    ("collect checkpoint no metadata", CO + ["--policy", "checkpoint:{nometa}", "--out", "{new}"]),
    ("collect planner unknown", CO + ["--policy", "planner:xyz", "--out", "{new}"]),
    ("collect planner samples 0", CO + ["--policy", "planner:smc,samples=0", "--out", "{new}"]),
    (
        "collect planner temperature nan",
        CO + ["--policy", "planner:smc,temperature=nan", "--out", "{new}"],
    ),
    (
        "collect planner temperature 1e-300",
        CO + ["--policy", "planner:smc,temperature=1e-300", "--out", "{new}"],
    ),
    ("collect planner unknown key", CO + ["--policy", "planner:smc,foo=1", "--out", "{new}"]),
    (
        "collect planner model missing",
        CO + ["--policy", "planner:smc,model={missing}", "--out", "{new}"],
    ),
    (
        "collect planner model bad shape",
        CO + ["--policy", "planner:smc,model={badshape}", "--out", "{new}"],
    ),
    ("collect config unknown key", CO + ["--config", "nokey=1", "--out", "{new}"]),
    ("collect config episode_steps=0", CO[:5] + ["--config", "episode_steps=0", "--out", "{new}"]),
    (
        "collect config episode_steps=abc",
        CO[:5] + ["--config", "episode_steps=abc", "--out", "{new}"],
    ),
    ("collect config joint_noise=NaN", CO + ["--config", "joint_noise=NaN", "--out", "{new}"]),
    ("collect config joint_noise=-1", CO + ["--config", "joint_noise=-1", "--out", "{new}"]),
    ("collect config no =", CO + ["--config", "foo", "--out", "{new}"]),
    ("collect config empty key", CO + ["--config", "=3", "--out", "{new}"]),
    ("collect config disagrees", CO + ["--config", "episode_steps=4", "--out", "{new}"]),
    # collect: outputs
    ("collect out exists", CO + ["--out", "{log}"]),
    ("collect out under a file", CO + ["--out", "{under_file}"]),
    ("collect out is a directory", CO + ["--out", "{dir_json}"]),
    ("collect resume zero-byte", CO + ["--resume", "--out", "{empty}"]),
    ("collect resume garbage", CO + ["--resume", "--out", "{garbage}"]),
    ("collect resume a checkpoint", CO + ["--resume", "--out", "{text_pt}"]),
    (
        "collect resume other policy",
        CO[:5] + ["--episode-steps", "5", "--resume", "--policy", "uniform", "--out", "{log}"],
    ),
    # data info
    ("data info missing", ["data", "info", "{missing}"]),
    ("data info zero-byte", ["data", "info", "{empty}"]),
    ("data info garbage", ["data", "info", "{garbage}"]),
    ("data info truncated", ["data", "info", "{truncated}"]),
    ("data info a checkpoint", ["data", "info", "{model}"]),
    ("data info a directory", ["data", "info", "{dir}"]),
    ("data info no argument", ["data", "info"]),
    # poses
    (
        "poses out is a log",
        ["poses", "build", "--embodiment", "ant", "--count", "2", "--out", "{log}"],
    ),
    (
        "poses force over a log",
        ["poses", "build", "--embodiment", "ant", "--count", "2", "--out", "{log}", "--force"],
    ),
    ("poses count 0", ["poses", "build", "--embodiment", "ant", "--count", "0", "--out", "{new}"]),
    (
        "poses unknown embodiment",
        ["poses", "build", "--embodiment", "xyz", "--count", "2", "--out", "{new}"],
    ),
    (
        "poses from missing log",
        [
            "poses",
            "build",
            "--embodiment",
            "ant",
            "--count",
            "2",
            "--out",
            "{new}",
            "--from-log",
            "{missing}",
        ],
    ),
    (
        "poses from NaN log",
        [
            "poses",
            "build",
            "--embodiment",
            "ant",
            "--count",
            "2",
            "--out",
            "{new}",
            "--from-log",
            "{nan_log}",
        ],
    ),
    ("poses info garbage", ["poses", "info", "{garbage}"]),
    # train-model
    ("train-model NaN log", TM + ["--data", "{nan_log}", "--out", "{new}"]),
    ("train-model short log", TM + ["--data", "{short_log}", "--out", "{new}"]),
    ("train-model missing dataset", TM + ["--data", "{nods_log}", "--out", "{new}"]),
    ("train-model same log twice", TM + ["--data", "{log}", "{log}", "--out", "{new}"]),
    ("train-model missing log", TM + ["--data", "{missing}", "--out", "{new}"]),
    ("train-model garbage log", TM + ["--data", "{garbage}", "--out", "{new}"]),
    ("train-model data is a directory", TM + ["--data", "{dir}", "--out", "{new}"]),
    ("train-model lr nan", TM + ["--data", "{log}", "--lr", "nan", "--out", "{new}"]),
    ("train-model lr -1", TM + ["--data", "{log}", "--lr", "-1", "--out", "{new}"]),
    ("train-model lr 0", TM + ["--data", "{log}", "--lr", "0", "--out", "{new}"]),
    ("train-model lr abc", TM + ["--data", "{log}", "--lr", "abc", "--out", "{new}"]),
    ("train-model steps 0", TM + ["--data", "{log}", "--steps", "0", "--out", "{new}"]),
    ("train-model batch 0", TM + ["--data", "{log}", "--batch-size", "0", "--out", "{new}"]),
    ("train-model hidden abc", TM + ["--data", "{log}", "--hidden", "abc", "--out", "{new}"]),
    ("train-model hidden 0", TM + ["--data", "{log}", "--hidden", "0", "--out", "{new}"]),
    ("train-model seq-len 1", TM + ["--data", "{log}", "--seq-len", "1", "--out", "{new}"]),
    (
        "train-model validation 1.5",
        TM + ["--data", "{log}", "--validation-fraction", "1.5", "--out", "{new}"],
    ),
    ("train-model device tpu", TM[:-2] + ["--device", "tpu", "--data", "{log}", "--out", "{new}"]),
    (
        "train-model device cuda:x",
        TM[:-2] + ["--device", "cuda:x", "--data", "{log}", "--out", "{new}"],
    ),
    ("train-model seed -1", TM + ["--data", "{log}", "--seed", "-1", "--out", "{new}"]),
    (
        "train-model unknown task",
        ["train-model", "--task", "nope", "--data", "{log}", "--out", "{new}"],
    ),
    ("train-model out exists", TM + ["--data", "{log}", "--out", "{results}"]),
    ("train-model out is a directory", TM + ["--data", "{log}", "--out", "{dir_json}"]),
    ("train-model out under a file", TM + ["--data", "{log}", "--out", "{under_file}"]),
    ("train-model resume shipped", TM + ["--data", "{log}", "--resume", "--out", "{model}"]),
    ("train-model resume a proposal", TM + ["--data", "{log}", "--resume", "--out", "{proposal}"]),
    ("train-model resume nothing", TM + ["--data", "{log}", "--resume", "--out", "{new}"]),
    (
        "train-model resume and force",
        TM + ["--data", "{log}", "--resume", "--force", "--out", "{new}"],
    ),
    # train-proposal
    ("train-proposal NaN log", TP + ["--data", "{nan_log}", "--out", "{new}"]),
    ("train-proposal lr inf", TP + ["--data", "{log}", "--lr", "inf", "--out", "{new}"]),
    ("train-proposal out exists", TP + ["--data", "{log}", "--out", "{proposal}"]),
    ("train-proposal resume shipped", TP + ["--data", "{log}", "--resume", "--out", "{proposal}"]),
    ("train-proposal patience -1", TP + ["--data", "{log}", "--patience", "-1", "--out", "{new}"]),
    # model-eval
    ("model-eval missing model", ME + ["--model", "{missing}", "--data", "{log}"]),
    ("model-eval text model", ME + ["--model", "{text_pt}", "--data", "{log}"]),
    ("model-eval a proposal", ME + ["--model", "{proposal}", "--data", "{log}"]),
    ("model-eval no metadata", ME + ["--model", "{nometa}", "--data", "{log}"]),
    ("model-eval wrong tensor shape", ME + ["--model", "{badshape}", "--data", "{log}"]),
    ("model-eval NaN log", ME + ["--model", "{model}", "--data", "{nan_log}"]),
    ("model-eval garbage log", ME + ["--model", "{model}", "--data", "{garbage}"]),
    ("model-eval windows 0", ME + ["--model", "{model}", "--data", "{log}", "--windows", "0"]),
    ("model-eval horizon -3", ME + ["--model", "{model}", "--data", "{log}", "--horizon", "-3"]),
    (
        "model-eval baseline-steps -1",
        ["model-eval", "--model", "{model}", "--data", "{log}", "--baseline-steps", "-1"],
    ),
    (
        "model-eval train-data missing",
        ["model-eval", "--model", "{model}", "--data", "{log}", "--train-data", "{missing}"],
    ),
    (
        "model-eval device tpu",
        ["model-eval", "--model", "{model}", "--data", "{log}", "--device", "tpu"],
    ),
    (
        "model-eval plot is a directory",
        ME + ["--model", "{model}", "--data", "{log}", "--plot", "{dir_json}"],
    ),
    # plan-eval
    ("plan-eval workers 0", PE + ["--workers", "0", "--out", "{new}.json"]),
    ("plan-eval ray port abc", PE + ["--ray", "head:abc", "--out", "{new}.json"]),
    ("plan-eval actor-cpus 0", PE + ["--ray", "local", "--actor-cpus", "0", "--out", "{new}.json"]),
    ("plan-eval episodes 0", PE[:3] + ["--episodes", "0", "--out", "{new}.json"]),
    ("plan-eval seed -1", PE + ["--seed", "-1", "--out", "{new}.json"]),
    ("plan-eval temperature nan", PE + ["--temperature", "nan", "--out", "{new}.json"]),
    ("plan-eval temperature 1e-300", PE + ["--temperature", "1e-300", "--out", "{new}.json"]),
    ("plan-eval temperature 0", PE + ["--temperature", "0", "--out", "{new}.json"]),
    ("plan-eval samples abc", PE + ["--samples", "abc", "--out", "{new}.json"]),
    ("plan-eval horizon -1", PE + ["--horizon", "-1", "--out", "{new}.json"]),
    ("plan-eval elite 2", PE + ["--planner", "cem", "--elite", "2", "--out", "{new}.json"]),
    ("plan-eval sigma inf", PE + ["--planner", "cem", "--sigma", "inf", "--out", "{new}.json"]),
    ("plan-eval discount 2", PE + ["--discount", "2", "--out", "{new}.json"]),
    ("plan-eval planner xyz", PE + ["--planner", "xyz", "--out", "{new}.json"]),
    ("plan-eval reward xyz", PE + ["--reward", "xyz", "--out", "{new}.json"]),
    ("plan-eval gaussian-std nan", PE + ["--gaussian-std", "nan", "--out", "{new}.json"]),
    ("plan-eval model missing", PE + ["--model", "{missing}", "--out", "{new}.json"]),
    ("plan-eval model is a proposal", PE + ["--model", "{proposal}", "--out", "{new}.json"]),
    ("plan-eval model no metadata", PE + ["--model", "{nometa}", "--out", "{new}.json"]),
    ("plan-eval proposal gaussian:inf", PE + ["--proposal", "gaussian:inf", "--out", "{new}.json"]),
    ("plan-eval proposal is a model", PE + ["--proposal", "{model}", "--out", "{new}.json"]),
    (
        "plan-eval proposal NaN weights",
        PE + ["--proposal", "{nan_proposal}", "--out", "{new}.json"],
    ),
    ("plan-eval table without checkpoints", PE + ["--table", "--out", "{new}.json"]),
    ("plan-eval config unknown key", PE + ["--config", "nokey=1", "--out", "{new}.json"]),
    (
        "plan-eval config episode_steps=0",
        PE[:5] + ["--config", "episode_steps=0", "--out", "{new}.json"],
    ),
    ("plan-eval out exists", PE + ["--out", "{results}"]),
    ("plan-eval out is a directory .json", PE + ["--out", "{dir_json}"]),
    ("plan-eval out under a file", PE + ["--out", "{under_file}.json"]),
    ("plan-eval budget unknown", PE + ["--budget", "huge", "--out", "{new}.json"]),
    ("plan-eval budget empty", PE + ["--budget", "", "--out", "{new}.json"]),
    (
        "plan-eval mppi-temperature 0",
        PE + ["--planner", "mppi", "--mppi-temperature", "0", "--out", "{new}.json"],
    ),
    (
        "plan-eval mppi-temperature nan",
        PE + ["--planner", "mppi", "--mppi-temperature", "nan", "--out", "{new}.json"],
    ),
    (
        "plan-eval mppi-noise -1",
        PE + ["--planner", "mppi", "--mppi-noise", "-1", "--out", "{new}.json"],
    ),
    (
        "plan-eval mppi-noise inf",
        PE + ["--planner", "mppi", "--mppi-noise", "inf", "--out", "{new}.json"],
    ),
    (
        "plan-eval mppi-iterations 0",
        PE + ["--planner", "mppi", "--mppi-iterations", "0", "--out", "{new}.json"],
    ),
    (
        "plan-eval mppi-iterations 1.5",
        PE + ["--planner", "mppi", "--mppi-iterations", "1.5", "--out", "{new}.json"],
    ),
    (
        "plan-eval mppi-proposal 2",
        PE + ["--planner", "mppi", "--mppi-proposal", "2", "--out", "{new}.json"],
    ),
    (
        "plan-eval mppi-proposal abc",
        PE + ["--planner", "mppi", "--mppi-proposal", "abc", "--out", "{new}.json"],
    ),
    ("plan-eval terminated maybe", PE + ["--terminated", "maybe", "--out", "{new}.json"]),
    ("plan-eval proposal-mode median", PE + ["--proposal-mode", "median", "--out", "{new}.json"]),
    (
        "plan-eval ground-truth-reward best",
        PE + ["--ground-truth-reward", "best", "--out", "{new}.json"],
    ),
    ("plan-eval gaussian-std 0", PE + ["--gaussian-std", "1,0", "--out", "{new}.json"]),
    ("plan-eval gaussian-std abc", PE + ["--gaussian-std", "abc", "--out", "{new}.json"]),
    (
        "plan-eval table-planners pets",
        PE
        + [
            "--table",
            "--model",
            "{model}",
            "--proposal",
            "{proposal}",
            "--table-planners",
            "smc,pets",
            "--out",
            "{new}.json",
        ],
    ),
    (
        "plan-eval table-planners empty",
        PE
        + [
            "--table",
            "--model",
            "{model}",
            "--proposal",
            "{proposal}",
            "--table-planners",
            ",",
            "--out",
            "{new}.json",
        ],
    ),
    (
        "plan-eval paper budget table without checkpoints",
        PE + ["--table", "--budget", "paper", "--out", "{new}.json"],
    ),
    (
        "collect planner mppi noise 0",
        CO + ["--policy", "planner:mppi,mppi_noise=0", "--out", "{new}"],
    ),
    (
        "collect planner terminated maybe",
        CO + ["--policy", "planner:smc,terminated=maybe", "--out", "{new}"],
    ),
    (
        "collect planner proposal_mode x",
        CO + ["--policy", "planner:none,proposal_mode=x", "--out", "{new}"],
    ),
    # the picture and deployment stages
    (
        "export missing policy",
        ["export", "--policy", "{missing}", "--format", "torchscript", "--out", "{new}.ts"],
    ),
    (
        "export a model",
        ["export", "--policy", "{model}", "--format", "torchscript", "--out", "{new}.ts"],
    ),
    (
        "export NaN weights",
        ["export", "--policy", "{nan_proposal}", "--format", "torchscript", "--out", "{new}.ts"],
    ),
    (
        "export unknown format",
        ["export", "--policy", "{proposal}", "--format", "tflite", "--out", "{new}.ts"],
    ),
    (
        "export out is a directory",
        ["export", "--policy", "{proposal}", "--format", "torchscript", "--out", "{dir_json}"],
    ),
    ("plot missing input", ["plot", "{missing}", "--out", "{new}.png"]),
    ("plot a log", ["plot", "{log}", "--out", "{new}.png"]),
    ("plot out under a file", ["plot", "{results}", "--out", "{under_file}.png"]),
    ("report garbage results", ["report", "{text_pt}", "--out", "{new}.html"]),
    ("report out is a directory", ["report", "{results}", "--out", "{dir_json}"]),
    (
        "video unknown task",
        ["video", "--task", "nope", "--policy", "uniform", "--out", "{new}.mp4"],
    ),
    (
        "video gaussian:inf",
        ["video", "--task", "ant-walk-forward", "--policy", "gaussian:inf", "--out", "{new}.mp4"],
    ),
    (
        "video config unknown key",
        [
            "video",
            "--task",
            "ant-walk-forward",
            "--policy",
            "uniform",
            "--config",
            "x=1",
            "--out",
            "{new}.mp4",
        ],
    ),
    # the agent stages
    ("finetune unknown task", ["finetune", "--task", "nope", "--variant", "mpo", "--out", "{new}"]),
    (
        "finetune unknown variant",
        ["finetune", "--task", "walker-walk", "--variant", "sac", "--out", "{new}"],
    ),
    (
        "finetune seed -1",
        ["finetune", "--task", "walker-walk", "--variant", "mpo", "--seed", "-1", "--out", "{new}"],
    ),
    (
        "finetune steps 0",
        ["finetune", "--task", "walker-walk", "--variant", "mpo", "--steps", "0", "--out", "{new}"],
    ),
    (
        "finetune epsilon nan",
        [
            "finetune",
            "--task",
            "walker-walk",
            "--variant",
            "mpo",
            "--epsilon",
            "nan",
            "--out",
            "{new}",
        ],
    ),
    (
        "finetune ray nowhere",
        ["finetune", "--task", "walker-walk", "--ray", "nowhere", "--out", "{new}"],
    ),
    (
        "finetune actor-cpus -1",
        [
            "finetune",
            "--task",
            "walker-walk",
            "--ray",
            "auto",
            "--actor-cpus",
            "-1",
            "--out",
            "{new}",
        ],
    ),
    (
        "finetune p-plan 2",
        [
            "finetune",
            "--task",
            "ant-walk-forward",
            "--variant",
            "mpc-mpo",
            "--p-plan",
            "2",
            "--out",
            "{new}",
        ],
    ),
    (
        "finetune model is a log",
        [
            "finetune",
            "--task",
            "ant-walk-forward",
            "--variant",
            "mpc-mpo",
            "--model",
            "{log}",
            "--out",
            "{new}",
        ],
    ),
    (
        "transfer frozen and finetune",
        [
            "transfer",
            "--task",
            "ant-walk-backward",
            "--model",
            "{model}",
            "--frozen",
            "--finetune",
            "--out",
            "{new}",
        ],
    ),
    (
        "transfer seed -1",
        [
            "transfer",
            "--task",
            "ant-walk-backward",
            "--model",
            "{model}",
            "--frozen",
            "--seed",
            "-1",
            "--out",
            "{new}",
        ],
    ),
    (
        "transfer ray nowhere",
        [
            "transfer",
            "--task",
            "ant-walk-backward",
            "--model",
            "{model}",
            "--frozen",
            "--ray",
            "ray://",
            "--out",
            "{new}",
        ],
    ),
    (
        "transfer missing model",
        [
            "transfer",
            "--task",
            "ant-walk-backward",
            "--model",
            "{missing}",
            "--frozen",
            "--out",
            "{new}",
        ],
    ),
]


@pytest.mark.parametrize("argv", [c[1] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_changes_nothing(argv, arts, capsys):
    from cli.main import main

    args = [a.format(**arts) for a in argv]
    before = _hashes(Path(arts["dir"]), SHIPPED)
    code = main(args)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (code, err)
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "unexpected" not in err, err  # a known failure, not the last line of defence
    assert _hashes(Path(arts["dir"]), SHIPPED) == before
    assert not Path(arts["new"]).exists() and not Path(arts["new"] + ".json").exists()


def test_debug_shows_the_traceback(arts):
    from cli.main import main
    from mbrl_tools.core.errors import MbrlError

    with pytest.raises(MbrlError):
        main(["--debug", "data", "info", arts["garbage"]])


def test_data_info_reports_each_damaged_episode(arts, capsys):
    from cli.main import main

    for name, needle in (
        ("nan_log", "non-finite"),
        ("short_log", "actions"),
        ("nods_log", "rewards"),
    ):
        code = main(["data", "info", arts[name]])
        captured = capsys.readouterr()
        assert code == 2
        assert "DAMAGED episode 000000" in captured.out and needle in captured.out, captured.out
        assert captured.err.count("\n") == 1 and "1 of 2 episodes are damaged" in captured.err
    assert main(["data", "info", arts["log"]]) == 0
