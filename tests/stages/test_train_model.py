"""`mbrl train-model` / `mbrl model-eval` end to end on a tiny log, and checkpoint rules."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from mbrl_tools.core.artifacts import load_checkpoint
from mbrl_tools.core.spec import ObsGroup
from mbrl_tools.core.errors import MbrlError

TINY = [
    "--hidden",
    "16",
    "--batch-size",
    "16",
    "--seq-len",
    "4",
    "--eval-every",
    "10",
    "--lr",
    "3e-3",
]


@pytest.fixture(scope="module")
def tiny_log(tmp_path_factory):
    from mbrl_tools.stages.collect import collect

    path = tmp_path_factory.mktemp("logs") / "ant.h5"
    collect("ant-walk-forward", "gaussian:1.0", 6, path, seed=0, task_config={"episode_steps": 30})
    return path


def test_train_writes_checkpoint_with_metadata_and_loss_decreases(mbrl, tiny_log, tmp_path):
    out = tmp_path / "m.pt"
    code, stdout, err = mbrl(
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--out",
        out,
        "--steps",
        "40",
        "--validation-fraction",
        "0.34",
        *TINY,
    )
    assert code == 0, err
    assert "step 40" in stdout
    meta = load_checkpoint(out, "dynamics-model")["metadata"]
    json.dumps(meta)
    assert meta["task"] == "ant-walk-forward"
    assert meta["task_spec"]["embodiment"] == "ant"
    assert meta["architecture"]["hidden"] == [16]
    assert set(meta["normalizer"]) == {
        "input_mean",
        "input_std",
        "output_mean",
        "output_std",
        "loss_std",
    }
    assert len(meta["normalizer"]["input_mean"]) == 37 + 8
    assert meta["parents"][0]["sha256"] and meta["parents"][0]["kind"] == "log"
    assert meta["code_version"]
    import os
    import torch

    assert meta["machine"]["cores"] == os.cpu_count() and meta["machine"]["cpu"]
    assert 1 <= meta["machine"]["usable_cores"] <= os.cpu_count()
    assert meta["machine"]["isa"].startswith(torch.backends.cpu.get_cpu_capability())
    history = meta["training"]["history"]
    assert [h["step"] for h in history] == [10, 20, 30, 40]
    assert history[-1]["train_loss"] < history[0]["train_loss"]
    assert history[-1]["validation_loss"] < history[0]["validation_loss"]
    assert len(meta["training"]["validation_episodes"]) == 2


def test_resume_keeps_step_counter_and_matches_uninterrupted_run(mbrl, tiny_log, tmp_path):
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    base = ["train-model", "--task", "ant-walk-forward", "--data", tiny_log, *TINY]
    assert mbrl(*base, "--out", a, "--steps", "20")[0] == 0
    code, stdout, _ = mbrl(*base, "--out", a, "--steps", "30", "--resume")
    assert code == 0 and "step 30" in stdout
    assert mbrl(*base, "--out", b, "--steps", "30")[0] == 0
    ra, rb = load_checkpoint(a)["state"]["resume"], load_checkpoint(b)["state"]["resume"]
    assert ra["step"] == rb["step"] == 30
    assert [h["step"] for h in ra["history"]] == [10, 20, 30]
    for k in rb["model"]:
        assert torch.allclose(ra["model"][k], rb["model"][k], atol=1e-6), k


def test_refusals(mbrl, tiny_log, tmp_path):
    out = tmp_path / "m.pt"
    base = ["train-model", "--task", "ant-walk-forward", "--data", tiny_log, "--out", out, *TINY]
    assert mbrl(*base, "--steps", "10")[0] == 0
    code, _, err = mbrl(*base, "--steps", "20")
    assert code == 2 and "exists; pass --resume" in err
    code, _, err = mbrl(*base, "--steps", "20", "--resume", "--hidden", "8")
    assert code == 2 and "hidden" in err
    # Adam's saved state keeps its learning rate: another --lr on resume would be silently ignored
    code, _, err = mbrl(*base, "--steps", "20", "--resume", "--lr", "0.001")
    assert code == 2 and "cannot resume with learning_rate=0.001" in err
    code, _, err = mbrl(
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tmp_path / "nope.h5",
        "--out",
        tmp_path / "x.pt",
    )
    assert code == 2 and "no such file" in err


def test_data_whose_spec_differs_is_refused_naming_the_mismatch(tiny_log):
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.data.logs import load_episodes

    spec = make_task("ant-walk-forward").spec
    other = dataclasses.replace(
        spec,
        name="other",
        observation_groups=spec.observation_groups[:-1]
        + (ObsGroup("target_direction", (4,), False),),
    )
    with pytest.raises(
        MbrlError, match=r"does not fit task 'other'.*shape differs for \['target_direction'\]"
    ):
        load_episodes([tiny_log], other)


def test_model_loads_only_onto_a_fitting_task(mbrl, tiny_log, tmp_path):
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.models.loading import load_model
    from mbrl_tools.models.dynamics import StructuredDynamics

    out = tmp_path / "m.pt"
    assert (
        mbrl(
            "train-model",
            "--task",
            "ant-walk-forward",
            "--data",
            tiny_log,
            "--out",
            out,
            "--steps",
            "10",
            *TINY,
        )[0]
        == 0
    )
    spec = make_task("ant-walk-backward").spec
    model, meta = load_model(out, spec)  # same spec, other direction: fine
    assert isinstance(model, StructuredDynamics) and not model.training
    other = dataclasses.replace(spec, embodiment="op3", action_shape=(20,))
    with pytest.raises(MbrlError, match=r"embodiment 'ant' != 'op3'.*action shape"):
        load_model(out, other)


def test_stochastic_ensemble_trains_and_reloads(mbrl, tiny_log, tmp_path):
    from mbrl_tools.models.loading import load_model
    from mbrl_tools.models.ensemble import Ensemble

    out = tmp_path / "e.pt"
    code, _, err = mbrl(
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--out",
        out,
        "--steps",
        "10",
        "--ensemble",
        "2",
        "--stochastic",
        *TINY,
    )
    assert code == 0, err
    model, meta = load_model(out)
    assert isinstance(model, Ensemble) and model.size == 2 and model.stochastic
    assert meta["architecture"]["ensemble"] == 2


def test_model_eval_reports_structured_and_both_baselines(mbrl, tiny_log, tmp_path):
    out = tmp_path / "m.pt"
    assert (
        mbrl(
            "train-model",
            "--task",
            "ant-walk-forward",
            "--data",
            tiny_log,
            "--out",
            out,
            "--steps",
            "20",
            *TINY,
        )[0]
        == 0
    )
    code, stdout, err = mbrl(
        "model-eval",
        "--model",
        out,
        "--data",
        tiny_log,
        "--horizon",
        "5",
        "--json",
        "--baseline-steps",
        "5",
        "--baseline-hidden",
        "16",
    )
    assert code == 0, err
    report = json.loads(stdout)
    assert set(report["models"]) == {"structured", "no-change", "plain-mlp"}
    r = report["models"]["structured"]
    assert len(r["nmse"]) == 5 and set(r["rmse"]) >= {"joints_pos", "target_direction"}
    assert report["models"]["no-change"]["nmse"][0] > 0
    assert report["plain_mlp_baseline"]["data"] == "checkpoint training episodes"
    code, stdout, _ = mbrl(
        "model-eval", "--model", out, "--data", tiny_log, "--horizon", "3", "--baseline-steps", "0"
    )
    assert code == 0 and "structured" in stdout and "plain-mlp" not in stdout


@pytest.mark.slow
def test_kill_9_then_resume_continues_from_last_checkpoint(tiny_log, tmp_path):
    out = tmp_path / "k.pt"
    cmd = [
        sys.executable,
        "-m",
        "cli",
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        str(tiny_log),
        "--out",
        str(out),
        "--steps",
        "100000",
        *TINY,
    ]
    proc = subprocess.Popen(
        cmd,
        cwd=Path(__file__).resolve().parents[2],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        if out.exists():
            try:
                if load_checkpoint(out)["state"]["resume"]["step"] >= 30:
                    break
            except MbrlError:
                pass
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    saved = load_checkpoint(out)["state"]["resume"]["step"]
    assert saved >= 30 and saved % 10 == 0
    target = saved + 20
    resumed = subprocess.run(
        cmd[: -len(TINY) - 2] + ["--steps", str(target), *TINY, "--resume"],
        cwd=Path(__file__).resolve().parents[2],
        capture_output=True,
        text=True,
    )
    assert resumed.returncode == 0, resumed.stderr
    resume = load_checkpoint(out)["state"]["resume"]
    assert resume["step"] == target
    assert [h["step"] for h in resume["history"]][-3:] == [saved, saved + 10, saved + 20]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"steps": 0}, "steps must be an integer of at least 1, got 0"),
        ({"seq_len": 1}, "seq_len must be an integer of at least 2"),
        ({"learning_rate": float("nan")}, "learning_rate must be a finite number, got nan"),
        ({"learning_rate": 0.0}, r"learning_rate must be in \(0, inf\]"),
        ({"validation_fraction": 1.0}, r"validation_fraction must be in \[0, 1\)"),
        ({"hidden": ()}, "hidden needs at least one positive"),
        ({"patience": -1}, "patience must be an integer of at least 0"),
        (
            {"integration_scheme": "euler"},
            "integration scheme must be midpoint or next, got 'euler'",
        ),
    ],
)
def test_train_config_refuses_bad_values(change, message):
    from mbrl_tools.models.dynamics_learner import TrainConfig

    with pytest.raises(MbrlError, match=message):
        TrainConfig(**change)
    assert TrainConfig(hidden=[8, 8]).hidden == (8, 8)


def test_cli_bad_options_are_one_line_errors(mbrl, tiny_log, tmp_path):
    base = [
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--out",
        tmp_path / "m.pt",
    ]
    for option, message in (
        (["--eval-every", "0"], "eval_every must be an integer of at least 1"),
        (["--lr", "inf"], "learning_rate must be a finite number"),
        (["--integration", "euler"], "integration scheme must be midpoint or next"),
    ):
        code, _, err = mbrl(*base, *option)
        assert code == 2 and message in err and err.count("\n") == 1, err
    code, _, err = mbrl(*base, tiny_log)  # --data and the extra argument name the same file
    assert code == 2 and "given twice" in err
    assert not (tmp_path / "m.pt").exists()


def test_model_eval_stage_trains_the_baseline_on_given_logs(mbrl, tiny_log, tmp_path):
    from mbrl_tools.stages.model_eval import model_eval

    out = tmp_path / "m.pt"
    assert (
        mbrl(
            "train-model",
            "--task",
            "ant-walk-forward",
            "--data",
            tiny_log,
            "--out",
            out,
            "--steps",
            "10",
            *TINY,
        )[0]
        == 0
    )
    seen = []
    report = model_eval(
        out,
        [tiny_log],
        horizon=3,
        windows=50,
        train_data=[tiny_log],
        baseline_steps=4,
        baseline_hidden=(8,),
        callback=lambda step, total, loss: seen.append((step, total)),
    )
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert report["plain_mlp_baseline"]["data"] == [str(tiny_log)] and report["windows"] == 50
    assert len(report["models"]["plain-mlp"]["nmse"]) == 3
    with pytest.raises(MbrlError, match="horizon must be an integer of at least 1"):
        model_eval(out, [tiny_log], horizon=0)
    with pytest.raises(MbrlError, match="given twice"):
        model_eval(out, [tiny_log, tiny_log], baseline_steps=0)


def test_bf16_training_runs_and_records_its_precision(mbrl, tiny_log, tmp_path):
    out = tmp_path / "bf16.pt"
    code, _, err = mbrl(
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--out",
        out,
        "--steps",
        "20",
        "--validation-fraction",
        "0.34",
        "--precision",
        "bf16",
        *TINY,
    )
    assert code == 0, err
    meta = load_checkpoint(out, "dynamics-model")["metadata"]
    assert (
        meta["training"]["precision"] == "bf16"
        and meta["training"]["config"]["precision"] == "bf16"
    )
    assert all(
        r["validation_loss"] == r["validation_loss"] for r in meta["training"]["history"]
    )  # no NaN
    assert (
        mbrl(
            "train-model",
            "--task",
            "ant-walk-forward",
            "--data",
            tiny_log,
            "--out",
            tmp_path / "x.pt",
            "--precision",
            "fp8",
            *TINY,
        )[0]
        == 2
    )


def test_compile_sends_the_loss_through_torch_compile_with_the_eager_losses(
    mbrl, tiny_log, tmp_path, monkeypatch
):
    """--compile: every training step's multi-step loss goes through torch.compile (stubbed with a
    counting identity: the wiring; the slow test below runs inductor); the same losses as
    without it; recorded in the config; a resume may drop it."""
    from mbrl_tools.models import fused_step

    calls = []

    def counting_compile(fn, **kwargs):
        def wrapped(*args):
            calls.append(1)
            return fn(*args)

        return wrapped

    monkeypatch.setattr(fused_step, "_COMPILED", {})
    monkeypatch.setattr(torch, "compile", counting_compile)
    base = [
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--validation-fraction",
        "0.34",
        *TINY,
    ]
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    assert mbrl(*base, "--out", a, "--steps", "20", "--compile")[0] == 0
    assert len(calls) == 20  # one per gradient step; validation stays eager
    assert mbrl(*base, "--out", b, "--steps", "20")[0] == 0
    meta_a, meta_b = (load_checkpoint(p, "dynamics-model")["metadata"]["training"] for p in (a, b))
    assert meta_a["config"]["compile"] is True and meta_b["config"]["compile"] is False
    assert [h["train_loss"] for h in meta_a["history"]] == [
        h["train_loss"] for h in meta_b["history"]
    ]
    code, stdout, err = mbrl(*base, "--out", a, "--steps", "30", "--resume")
    assert code == 0 and "step 30" in stdout, err
    assert len(calls) == 20


@pytest.mark.slow  # torch.compile warms up for tens of seconds
def test_compiled_training_matches_eager_training(mbrl, tiny_log, tmp_path):
    base = [
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--validation-fraction",
        "0.34",
        "--steps",
        "10",
        *TINY,
    ]
    assert mbrl(*base, "--out", tmp_path / "c.pt", "--compile")[0] == 0
    assert mbrl(*base, "--out", tmp_path / "e.pt")[0] == 0
    c, e = (
        load_checkpoint(tmp_path / f, "dynamics-model")["metadata"]["training"]["history"]
        for f in ("c.pt", "e.pt")
    )
    assert c[-1]["validation_loss"] == pytest.approx(e[-1]["validation_loss"], rel=1e-4)


def test_activation_option_is_recorded_and_kept_on_resume(mbrl, tiny_log, tmp_path):
    out = tmp_path / "silu.pt"
    args = [
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--out",
        out,
        "--validation-fraction",
        "0.34",
        *TINY,
    ]
    code, _, err = mbrl(*args, "--steps", "10", "--activation", "silu")
    assert code == 0, err
    assert (
        load_checkpoint(out, "dynamics-model")["metadata"]["architecture"]["activation"] == "silu"
    )
    from mbrl_tools.models.loading import load_model

    assert load_model(out)[0].net.activation_name == "silu"
    code, _, err = mbrl(*args, "--steps", "20", "--resume", "--activation", "relu")
    assert code == 2 and "cannot resume with activation='relu'; the checkpoint used 'silu'" in err


def test_default_activation_is_silu_and_a_resume_keeps_the_runs_own(mbrl, tiny_log, tmp_path):
    args = ["train-model", "--task", "ant-walk-forward", "--data", tiny_log]
    args += ["--validation-fraction", "0.34", *TINY]
    code, _, err = mbrl(*args, "--out", tmp_path / "default.pt", "--steps", "10")
    assert code == 0, err
    meta = load_checkpoint(tmp_path / "default.pt", "dynamics-model")["metadata"]
    assert meta["architecture"]["activation"] == "silu"
    code, _, err = mbrl(*args, "--out", tmp_path / "elu.pt", "--steps", "10", "--activation", "elu")
    assert code == 0, err
    code, _, err = mbrl(*args, "--out", tmp_path / "elu.pt", "--steps", "20", "--resume")
    assert code == 0, err  # no --activation on --resume: the run's elu, not the new default
    meta = load_checkpoint(tmp_path / "elu.pt", "dynamics-model")["metadata"]
    assert meta["architecture"]["activation"] == "elu" and meta["training"]["step"] == 20


def test_unknown_activation_is_refused_before_any_work(mbrl, tiny_log, tmp_path):
    out = tmp_path / "m.pt"
    code, _, err = mbrl(
        "train-model",
        "--task",
        "ant-walk-forward",
        "--data",
        tiny_log,
        "--out",
        out,
        "--steps",
        "10",
        "--activation",
        "swish",
        *TINY,
    )
    assert (
        code == 2
        and err.startswith("error: activation must be one of elu, silu")
        and err.count("\n") == 1
    )
    assert not out.exists()


def test_init_from_starts_from_the_models_weights_and_normaliser(mbrl, tiny_log, tmp_path):
    from mbrl_tools.stages.collect import collect

    other_log = tmp_path / "other.h5"
    collect(
        "ant-walk-forward", "gaussian:0.3", 6, other_log, seed=7, task_config={"episode_steps": 30}
    )
    source, warm, fresh = tmp_path / "source.pt", tmp_path / "warm.pt", tmp_path / "fresh.pt"
    common = ["train-model", "--task", "ant-walk-forward", "--validation-fraction", "0.34", *TINY]
    code, _, err = mbrl(
        *common, "--data", tiny_log, "--out", source, "--steps", "20", "--activation", "elu"
    )
    assert code == 0, err
    # a learning rate of 1e-30 moves no weight: what the run keeps is what it started from
    tiny_lr = [*common[:-2], "--lr", "1e-30", "--data", other_log, "--steps", "10"]
    code, _, err = mbrl(*tiny_lr, "--out", warm, "--init-from", source)
    assert code == 0, err
    assert mbrl(*tiny_lr, "--out", fresh, "--activation", "elu")[0] == 0
    src, got, new = (load_checkpoint(p, "dynamics-model") for p in (source, warm, fresh))
    for key, value in src["state"]["model"].items():
        assert torch.allclose(got["state"]["model"][key], value), key
    assert src["metadata"]["normalizer"] == got["metadata"]["normalizer"]
    assert new["metadata"]["normalizer"] != src["metadata"]["normalizer"]  # other data: another fit
    assert got["metadata"]["architecture"]["activation"] == "elu"  # not given: the source's own
    assert got["metadata"]["training"]["init_from"] == str(source)
    assert [p["kind"] for p in got["metadata"]["parents"]] == ["log", "dynamics-model"]
    assert got["metadata"]["parents"][1]["path"] == str(source)
    assert new["metadata"]["training"]["init_from"] is None


def test_a_run_begun_with_init_from_resumes_and_keeps_its_starting_checkpoint_record(
    mbrl, tiny_log, tmp_path
):
    source, out = tmp_path / "source.pt", tmp_path / "refit.pt"
    common = ["train-model", "--task", "ant-walk-forward", "--data", tiny_log, *TINY]
    assert mbrl(*common, "--out", source, "--steps", "10")[0] == 0
    code, _, err = mbrl(*common, "--out", out, "--steps", "10", "--init-from", source)
    assert code == 0, err
    before = load_checkpoint(out, "dynamics-model")["metadata"]["parents"]
    source.unlink()  # the record names it; resuming needs only the logs
    code, _, err = mbrl(*common, "--out", out, "--steps", "20", "--resume")
    assert code == 0, err
    meta = load_checkpoint(out, "dynamics-model")["metadata"]
    assert meta["training"]["step"] == 20
    assert meta["parents"] == before and before[1]["kind"] == "dynamics-model"
    assert meta["training"]["init_from"] == str(source)


def test_init_from_refusals_are_one_line_before_any_work(mbrl, tiny_log, tmp_path):
    source = tmp_path / "source.pt"
    common = ["train-model", "--data", tiny_log, *TINY, "--steps", "10"]
    assert mbrl(*common, "--task", "ant-walk-forward", "--out", source)[0] == 0
    cases = [
        (
            ["--task", "ant-walk-forward", "--hidden", "8"],
            "its architecture differs from this run's: hidden [16] (this run: [8])",
        ),
        (
            ["--task", "ant-walk-forward", "--activation", "relu"],
            "activation 'silu' (this run: 'relu')",
        ),
        (["--task", "ant-walk-forward", "--resume"], "--init-from starts a new run"),
        (["--task", "op3-walk-forward"], "does not fit task 'op3-walk-forward'"),
    ]
    for extra, message in cases:
        out = tmp_path / "out.pt"
        code, _, err = mbrl(*common, *extra, "--out", out, "--init-from", source)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (extra, err)
        assert not out.exists()
    code, _, err = mbrl(
        *common,
        "--task",
        "ant-walk-forward",
        "--out",
        tmp_path / "o.pt",
        "--init-from",
        tmp_path / "nope.pt",
    )
    assert code == 2 and "--init-from" in err and "no such file" in err
