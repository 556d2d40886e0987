"""Numeric precision of network evaluation: `fp32 | bf16 | auto`.

bf16 runs the networks' matmuls in bfloat16 (fp32 accumulation inside the kernels)
while states, rewards and integration stay fp32: on CPUs with AMX-BF16 a 250x256x256
matmul runs about 4x faster than in fp32. `auto` picks bf16 where the hardware has fast
bf16 matmuls (CPU: the `amx_bf16` flag in /proc/cpuinfo; CUDA: `is_bf16_supported()`)
and fp32 elsewhere. fp32 is the default everywhere: it keeps earlier results
reproducible bit for bit; bf16 is an explicit (or `auto`) choice, recorded in results
and checkpoints.
"""

from __future__ import annotations

import contextlib
import functools
from typing import ContextManager

import torch

from mbrl_tools.core.errors import MbrlError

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
    return (f"warning: bf16 on this CPU ({cpu_isa()}, no AMX-BF16 or AVX512-BF16) is emulated: its matmuls "
            "run tens of times slower than fp32; --precision fp32 (or auto) is the fast choice here")


def cpu_isa() -> str:
    """A short description of the CPU's vector ISA, for benchmark headers."""
    isa = torch.backends.cpu.get_cpu_capability()
    return f"{isa}{' + AMX-BF16' if cpu_has_amx_bf16() else ''}"


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """`fp32` or `bf16` for a requested precision on `device` (`auto` decided by the hardware)."""
    if precision not in PRECISIONS:
        raise MbrlError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if device.type == "cpu" and cpu_has_amx_bf16() else "fp32"


def compute_dtype(precision: str) -> torch.dtype:
    return torch.bfloat16 if precision == "bf16" else torch.float32


def autocast(precision: str, device: torch.device | str = "cpu") -> ContextManager:
    """bf16 autocast on `device` for `bf16`; nothing (exact fp32) for `fp32`."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision != "bf16":
        raise MbrlError(f"autocast needs a resolved precision (fp32 or bf16), got {precision!r}")
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
