"""Numeric precision of network evaluation: `fp32 | bf16 | auto`.

bf16 runs the networks' matmuls in bfloat16 (fp32 accumulation inside the kernels)
while states, rewards and integration stay fp32: on CPUs with AMX-BF16 a 250x256x256
matmul runs about 4x faster than in fp32, with AVX512-BF16 (AMD EPYC) about 2-3.4x.
`auto` is decided by measurement: at first use on a machine (CPU model, vector ISA,
torch version) `auto_decision` times one-thread matmuls of the model's and the critic's
layer shapes in fp32 and bf16 for a few tens of milliseconds and picks bf16 where it is
at least `BF16_MARGIN` times faster; the decision and the rates are cached in the user
cache directory (`cache_path()`: $XDG_CACHE_HOME or ~/.cache, `mbrl-tools/precision.json`)
and recorded in every artifact's `machine` metadata. bf16 is never picked where it would
be emulated (no AMX-BF16 or AVX512-BF16 flag: 55x slower than fp32 on an AVX2-only
EPYC), and not even measured there. CUDA: `is_bf16_supported()`. fp32 is the default
everywhere: it keeps earlier results reproducible bit for bit; bf16 is an explicit (or
`auto`) choice, recorded in results and checkpoints."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, ContextManager, Sequence

import torch

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.machine import cpu_model

PRECISIONS = ("fp32", "bf16", "auto")


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags (Linux /proc/cpuinfo; empty where it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_has_amx_bf16() -> bool:
    """Whether this CPU advertises AMX-BF16."""
    return "amx_bf16" in cpu_flags()


def cpu_has_native_bf16() -> bool:
    """Whether this CPU has bf16 matmul instructions (AMX-BF16 or AVX512-BF16). Without
    them torch emulates bf16 matmuls: measured 55x slower than fp32 for 250x256 @ 256x256
    on an AVX2-only AMD EPYC (torch 2.13, one thread)."""
    return bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def bf16_warning(precision: str, device: torch.device | str = "cpu") -> str | None:
    """A one-line warning for bf16 requested on a CPU that emulates it, else None."""
    if precision != "bf16" or torch.device(device).type != "cpu" or cpu_has_native_bf16():
        return None
    return (
        f"warning: bf16 on this CPU ({cpu_isa()}, no AMX-BF16 or AVX512-BF16) is emulated: its matmuls "
        "run tens of times slower than fp32; --precision fp32 (or auto) is the fast choice here"
    )


def cpu_isa() -> str:
    """A short description of the CPU's vector ISA, for benchmark headers."""
    isa = torch.backends.cpu.get_cpu_capability()
    native = [
        name
        for flag, name in (("amx_bf16", "AMX-BF16"), ("avx512_bf16", "AVX512-BF16"))
        if flag in cpu_flags()
    ]
    return " + ".join([isa, *native])


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """`fp32` or `bf16` for a requested precision on `device` (`auto`: on the CPU by
    `auto_decision`'s measurement, cached per machine; on CUDA by `is_bf16_supported()`)."""
    if precision not in PRECISIONS:
        raise MbrlError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    return auto_decision().precision if device.type == "cpu" else "fp32"


def compute_dtype(precision: str) -> torch.dtype:
    return torch.bfloat16 if precision == "bf16" else torch.float32


def autocast(precision: str, device: torch.device | str = "cpu") -> ContextManager:
    """bf16 autocast on `device` for `bf16`; nothing (exact fp32) for `fp32`."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision != "bf16":
        raise MbrlError(f"autocast needs a resolved precision (fp32 or bf16), got {precision!r}")
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


# The layer shapes `measure_rates` times, (rows, inner, columns) of one matmul: the
# structured model's at S 250 particles (one group's 256x256 hidden layer; the first layer
# of Ant's six 256-wide groups, ~64 inputs) and the MPO critic's (a 512-wide hidden layer
# on a 256-row batch). The decision is per machine, so it is made on the default sizes.
MODEL_SHAPES: tuple[tuple[int, int, int], ...] = ((250, 256, 256), (250, 64, 1536))
CRITIC_SHAPES: tuple[tuple[int, int, int], ...] = ((256, 512, 512),)
MEASURE_SECONDS = 0.05  # per measurement, both dtypes interleaved (at least 2 rounds)
BF16_MARGIN = 1.1  # bf16 must be this much faster to be worth its rounding
CACHE_VERSION = 1


@dataclasses.dataclass(frozen=True)
class AutoDecision:
    """What `auto` resolves to on this CPU, why, and the rates it was decided by."""

    precision: str  # fp32 | bf16
    reason: str
    fp32_gflops: float | None  # one-thread matmul rates over the model and critic shapes
    bf16_gflops: float | None  # None where bf16 is emulated (not measured)
    source: str  # measured | cache
    key: str  # the machine: CPU model | vector ISA | torch version

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def measure_rates(
    shapes: Sequence[tuple[int, int, int]] = MODEL_SHAPES + CRITIC_SHAPES,
    seconds: float = MEASURE_SECONDS,
    dtypes: Sequence[str] = ("fp32", "bf16"),
) -> dict[str, float]:
    """GFLOP/s of one-thread CPU matmuls of `shapes` per precision in `dtypes`.

    Each shape's fastest call over the rounds (the dtypes interleaved, so a burst of load
    from another process hits both; the minimum is the least-disturbed call) after one
    warm-up call; rate = the shapes' FLOPs over the sum of their fastest times. Rounds run
    until `seconds` have passed (at least 2). The thread count is restored afterwards."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        gen = torch.Generator().manual_seed(0)
        pairs = {
            d: [
                (
                    torch.randn(m, k, generator=gen).to(compute_dtype(d)),
                    torch.randn(k, n, generator=gen).to(compute_dtype(d)),
                )
                for m, k, n in shapes
            ]
            for d in dtypes
        }
        best = {d: [math.inf] * len(shapes) for d in dtypes}
        for d in dtypes:
            for a, b in pairs[d]:
                torch.mm(a, b)  # warm-up (oneDNN generates its kernels on first use)
        deadline, rounds = time.perf_counter() + seconds, 0
        while rounds < 2 or time.perf_counter() < deadline:
            for d in dtypes:
                for i, (a, b) in enumerate(pairs[d]):
                    start = time.perf_counter()
                    torch.mm(a, b)
                    best[d][i] = min(best[d][i], time.perf_counter() - start)
            rounds += 1
    finally:
        torch.set_num_threads(threads)
    flops = sum(2 * m * k * n for m, k, n in shapes)
    return {d: flops / sum(best[d]) / 1e9 for d in dtypes}


def machine_key() -> str:
    """The cache key of a decision: CPU model, torch's vector ISA (+ AMX), torch version."""
    return f"{cpu_model()} | {cpu_isa()} | torch {torch.__version__}"


def cache_path() -> Path:
    """The per-user file caching `auto` decisions: `precision.json` in $MBRL_TOOLS_CACHE_DIR
    (the tests point it at a temporary folder), else $XDG_CACHE_HOME/mbrl-tools, else
    ~/.cache/mbrl-tools."""
    if os.environ.get("MBRL_TOOLS_CACHE_DIR"):
        return Path(os.environ["MBRL_TOOLS_CACHE_DIR"]) / "precision.json"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mbrl-tools" / "precision.json"


_DECISIONS: dict[str, AutoDecision] = {}  # this process's decisions, by machine key


def auto_decision(refresh: bool = False) -> AutoDecision:
    """What `auto` means on this CPU: from this process's memo, else the cache file, else
    measured (`measure_rates`) and written to the cache. Where bf16 is emulated the answer
    is fp32 and only fp32 is measured. `refresh` measures again (and rewrites the entry).
    An unreadable or corrupt cache file gives a one-line warning on stderr and the
    measurement runs again; a cache that cannot be written is skipped silently."""
    key = machine_key()
    if not refresh and key in _DECISIONS:
        return _DECISIONS[key]
    entry = None if refresh else _read_cache().get(key)
    decision = _from_entry(key, entry) if entry is not None else None
    if decision is None:
        decision = _measure_decision(key)
        _write_cache(key, decision)
    _DECISIONS[key] = decision
    return decision


def _measure_decision(key: str) -> AutoDecision:
    if not cpu_has_native_bf16():
        fp32 = measure_rates(dtypes=("fp32",))["fp32"]
        return AutoDecision(
            "fp32",
            f"no AMX-BF16 or AVX512-BF16 on this CPU ({cpu_isa()}): bf16 would be "
            "emulated, tens of times slower",
            round(fp32, 1),
            None,
            "measured",
            key,
        )
    rates = measure_rates()
    fp32, bf16 = rates["fp32"], rates["bf16"]
    ratio = bf16 / fp32
    pick = "bf16" if ratio >= BF16_MARGIN else "fp32"
    verdict = (
        "faster" if pick == "bf16" else f"not the {BF16_MARGIN}x that would pay for its rounding"
    )
    reason = (
        f"one-thread matmuls of the model and critic shapes: bf16 {bf16:.0f} GFLOP/s, fp32 {fp32:.0f} "
        f"({ratio:.2f}x: {verdict})"
    )
    return AutoDecision(pick, reason, round(fp32, 1), round(bf16, 1), "measured", key)


def _from_entry(key: str, entry: Any) -> AutoDecision | None:
    """A cached entry as a decision, or None (with a warning) where it is malformed."""
    try:
        if entry.get("precision") not in ("fp32", "bf16") or not isinstance(
            entry.get("reason"), str
        ):
            raise ValueError("bad precision or reason")
        rates = [entry.get("fp32_gflops"), entry.get("bf16_gflops")]
        if not all(r is None or (isinstance(r, (int, float)) and r > 0) for r in rates):
            raise ValueError("bad rates")
        if entry["precision"] == "bf16" and not cpu_has_native_bf16():
            raise ValueError("bf16 where it is emulated")
    except (AttributeError, ValueError) as exc:
        _warn_cache(f"its entry for this machine is malformed ({exc})")
        return None
    return AutoDecision(entry["precision"], entry["reason"], rates[0], rates[1], "cache", key)


def _read_cache() -> dict[str, Any]:
    """The cache file's machines (empty where there is no file; a warning where it is bad)."""
    path = cache_path()
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as exc:
        _warn_cache(f"{type(exc).__name__}")
        return {}
    try:
        blob = json.loads(text)
        if not isinstance(blob, dict) or not isinstance(blob.get("machines"), dict):
            raise ValueError("no machines table")
    except ValueError as exc:
        _warn_cache(f"not a precision cache: {' '.join(str(exc).split())[:80]}")
        return {}
    return blob["machines"]


def _warn_cache(reason: str) -> None:
    print(
        f"warning: precision cache {cache_path()} is unreadable ({reason}); measuring this machine's "
        "fp32/bf16 matmul rates again",
        file=sys.stderr,
    )


def _write_cache(key: str, decision: AutoDecision) -> None:
    """Add (or replace) this machine's entry, atomically (temp file + rename)."""
    path = cache_path()
    try:
        try:
            blob = json.loads(path.read_text())
            machines = (
                blob["machines"]
                if isinstance(blob, dict) and isinstance(blob.get("machines"), dict)
                else {}
            )
        except (OSError, ValueError, UnicodeDecodeError):
            machines = {}
        entry = {k: v for k, v in decision.to_json().items() if k not in ("source", "key")}
        entry["measured"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        machines[key] = entry
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".precision.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(
                    {"version": CACHE_VERSION, "machines": machines}, f, indent=1, sort_keys=True
                )
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError:
        pass  # a read-only home: the decision holds for this process; measured again next time
