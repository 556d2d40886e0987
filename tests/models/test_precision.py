"""`auto` precision decided by measurement (mbrl_tools/core/precision.py): the pick, the
flag guard against emulated bf16, the per-machine cache and its failure modes, metadata."""

from __future__ import annotations

import json

import pytest
import torch

from mbrl_tools.core import precision
from mbrl_tools.core.artifacts import machine_info


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """An empty cache folder and memo; `calls` records each measurement's dtypes."""
    monkeypatch.setenv("MBRL_TOOLS_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(precision, "_DECISIONS", {})
    calls: list[tuple[str, ...]] = []

    def rates(fp32: float, bf16: float):
        def measure(shapes=None, seconds=None, dtypes=("fp32", "bf16")):
            calls.append(tuple(dtypes))
            return {d: {"fp32": fp32, "bf16": bf16}[d] for d in dtypes}

        monkeypatch.setattr(precision, "measure_rates", measure)

    return rates, calls


NATIVE = frozenset({"avx2", "avx512f", "avx512_bf16"})


@pytest.mark.parametrize(
    "fp32, bf16, picked", [(68.0, 139.0, "bf16"), (88.0, 90.0, "fp32"), (88.0, 40.0, "fp32")]
)
def test_auto_picks_bf16_only_where_it_measures_faster(fresh, monkeypatch, fp32, bf16, picked):
    rates, calls = fresh
    monkeypatch.setattr(precision, "cpu_flags", lambda: NATIVE)
    rates(fp32, bf16)
    decision = precision.auto_decision()
    assert decision.precision == picked and precision.resolve_precision("auto", "cpu") == picked
    assert calls == [("fp32", "bf16")] and decision.source == "measured"
    assert (decision.fp32_gflops, decision.bf16_gflops) == (fp32, bf16)
    assert f"{bf16 / fp32:.2f}x" in decision.reason
    assert precision.resolve_precision("fp32") == "fp32"  # explicit choices are never measured
    assert len(calls) == 1


def test_auto_never_picks_an_emulated_bf16_and_does_not_time_it(fresh, monkeypatch):
    rates, calls = fresh
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset({"avx2"}))
    rates(88.0, 900.0)  # even a (bogus) fast bf16 measurement could not win: it is not measured
    decision = precision.auto_decision()
    assert decision.precision == "fp32" and "emulated" in decision.reason
    assert calls == [("fp32",)] and decision.bf16_gflops is None


def test_the_decision_is_cached_per_machine_and_read_back_without_measuring(fresh, monkeypatch):
    rates, calls = fresh
    monkeypatch.setattr(precision, "cpu_flags", lambda: NATIVE)
    rates(68.0, 139.0)
    first = precision.auto_decision()
    blob = json.loads(precision.cache_path().read_text())
    entry = blob["machines"][precision.machine_key()]
    assert entry["precision"] == "bf16" and entry["bf16_gflops"] == 139.0
    assert torch.__version__ in precision.machine_key() and "AVX512-BF16" in precision.machine_key()
    monkeypatch.setattr(precision, "_DECISIONS", {})  # a new process
    again = precision.auto_decision()
    assert len(calls) == 1 and again.source == "cache" and again.precision == first.precision
    # another machine (here: the same CPU without its bf16 flag) is another entry, decided afresh
    monkeypatch.setattr(precision, "cpu_flags", lambda: frozenset({"avx2"}))
    assert precision.auto_decision().precision == "fp32" and len(calls) == 2
    assert len(json.loads(precision.cache_path().read_text())["machines"]) == 2
    monkeypatch.setattr(precision, "cpu_flags", lambda: NATIVE)
    assert precision.auto_decision(refresh=True).source == "measured" and len(calls) == 3


@pytest.mark.parametrize(
    "content",
    [
        "{not json",
        "[1, 2]",
        '{"machines": {"KEY": {"precision": "fp16"}}}',
        b"\xff\xfe\x00garbage",
        "directory",
    ],
)
def test_a_corrupt_or_unreadable_cache_warns_once_and_measures_again(
    fresh, monkeypatch, capsys, content
):
    rates, calls = fresh
    monkeypatch.setattr(precision, "cpu_flags", lambda: NATIVE)
    rates(68.0, 139.0)
    path = precision.cache_path()
    path.parent.mkdir(parents=True)
    if content == "directory":
        path.mkdir()  # unreadable as a file (and unwritable): still no crash
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content.replace("KEY", precision.machine_key()))
    assert precision.auto_decision().precision == "bf16" and len(calls) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("warning: precision cache") and "\n" not in err and "again" in err
    assert [p.name for p in path.parent.iterdir()] == ["precision.json"]  # no temporary file left
    if content != "directory":  # rewritten as a valid cache
        assert (
            json.loads(path.read_text())["machines"][precision.machine_key()]["precision"] == "bf16"
        )


def test_measure_rates_times_one_thread_briefly_and_restores_the_thread_count():
    torch.set_num_threads(2)
    try:
        rates = precision.measure_rates(seconds=0.02, dtypes=("fp32",))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    assert set(rates) == {"fp32"} and 0.5 < rates["fp32"] < 1e4  # GFLOP/s of a real CPU


def test_artifact_metadata_records_the_rates_auto_was_decided_by(fresh, monkeypatch):
    rates, _ = fresh
    monkeypatch.setattr(precision, "cpu_flags", lambda: NATIVE)
    rates(68.0, 139.0)
    info = machine_info()
    assert (
        info["matmul_gflops"] == {"fp32": 68.0, "bf16": 139.0} and info["auto_precision"] == "bf16"
    )
    assert "AVX512-BF16" in info["isa"]
