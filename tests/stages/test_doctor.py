"""`mbrl doctor`: the machine report (text and --json), its auto-precision line, its speed."""

from __future__ import annotations

import importlib.metadata
import json
import os

import pytest
import torch

from mbrl_tools.core import precision
from mbrl_tools.stages.doctor import EXTRAS, doctor_report, format_report


@pytest.fixture
def own_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("MBRL_TOOLS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(precision, "_DECISIONS", {})


def test_doctor_json_reports_this_machine(mbrl, own_cache):
    code, out, err = mbrl("doctor", "--json")
    assert code == 0 and err == ""
    report = json.loads(out)
    assert report["cpu"]["isa"] == torch.backends.cpu.get_cpu_capability()
    assert report["cpu"]["native_bf16"] == precision.cpu_has_native_bf16()
    assert report["cores"]["count"] == os.cpu_count()
    assert report["cores"]["affinity"] == sorted(os.sched_getaffinity(0))
    rates = report["matmul_gflops"]
    assert rates["fp32"] > 0 and rates["bf16"] > 0 and rates["threads"] == 1
    auto = report["auto_precision"]
    assert auto["cpu"] == precision.resolve_precision("auto", "cpu") and auto["reason"]
    assert auto["cache"] == str(precision.cache_path()) and precision.cache_path().exists()
    assert report["threads"]["torch_intra_op"] == torch.get_num_threads()
    for name in EXTRAS:
        try:
            installed = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            installed = None
        assert report["extras"][name] == installed
    assert report["seconds"] < 2.0  # the report itself (after imports): the target


def test_doctor_text_names_the_precision_auto_picks_and_why(mbrl, own_cache, monkeypatch):
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset({"avx2"}))
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    code, out, _ = mbrl("doctor")
    assert code == 0
    lines = {
        line.split("  ", 1)[0]: line.split("  ", 1)[1].strip() for line in out.strip().splitlines()
    }
    assert (
        lines["--precision auto"].startswith("fp32 on the CPU")
        and "emulated" in lines["--precision auto"]
    )
    assert "emulated" in lines["matmul, 1 thread"]
    assert (
        lines["video (MUJOCO_GL)"].startswith("no-such-backend")
        and "NOT found" in lines["video (MUJOCO_GL)"]
    )
    assert "cpu" in lines and "optional extras" in lines


def test_emulated_bf16_is_timed_on_one_shape_only(own_cache, monkeypatch):
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset({"avx2"}))
    report = doctor_report(seconds=0.01)
    assert report["matmul_gflops"]["bf16_shapes"] == [list(precision.MODEL_SHAPES[0])]
    assert report["auto_precision"]["bf16_gflops"] is None
    assert "emulated" in format_report(report)


def test_remeasure_decides_auto_again(mbrl, own_cache, monkeypatch):
    assert mbrl("doctor", "--json")[0] == 0  # measured and cached
    monkeypatch.setattr(precision, "_DECISIONS", {})  # as a new process would
    code, out, _ = mbrl("doctor", "--json")
    assert json.loads(out)["auto_precision"]["source"] == "cache"
    code, out, _ = mbrl("doctor", "--json", "--remeasure")
    assert code == 0 and json.loads(out)["auto_precision"]["source"] == "measured"


def test_doctor_refuses_unknown_options_in_one_line(mbrl):
    code, _, err = mbrl("doctor", "--fast")
    assert code == 2 and err.startswith("error:") and err.count("\n") == 1
