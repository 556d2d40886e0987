"""`mbrl doctor`: what a user needs to know about this machine before a long run.

The CPU (model, torch's vector ISA, the bf16 flags), cores and this process's affinity,
one-thread fp32/bf16 matmul rates of the model and critic shapes measured now (bf16 on
one shape only where it is emulated: it is tens of times slower there), what
`--precision auto` picks and why (`precision.auto_decision`: the cached decision, or a
fresh measurement with `remeasure`), torch's threads and the OpenMP settings, the GL
backend `mbrl video` will try (MUJOCO_GL and whether its library is installed), and
which optional extras are installed. Nothing here imports mujoco or an extra (versions
come from package metadata), so it takes well under a second after torch is loaded.
"""

from __future__ import annotations

import ctypes.util
import importlib.metadata
import os
import sys
import time
from typing import Any

import torch

from mbrl_tools.core import precision
from mbrl_tools.core.machine import cpu_model

EXTRAS = ("matplotlib", "av", "onnx", "ray")  # optional: plots, video, export, cluster runs
GL_LIBRARIES = {
    "egl": "EGL",
    "osmesa": "OSMesa",
    "glfw": "glfw",
}  # MUJOCO_GL -> the library it loads
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "GOMP_SPINCOUNT", "KMP_AFFINITY")


def doctor_report(
    remeasure: bool = False, seconds: float = precision.MEASURE_SECONDS
) -> dict[str, Any]:
    """The machine report as a JSON-able dict (see the module docstring)."""
    start = time.perf_counter()
    flags = precision.cpu_flags()
    native = precision.cpu_has_native_bf16()
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    shapes = precision.MODEL_SHAPES + precision.CRITIC_SHAPES
    rates: dict[str, Any] = dict(precision.measure_rates(shapes, seconds, dtypes=("fp32",)))
    bf16_shapes = shapes if native else shapes[:1]
    rates["bf16"] = precision.measure_rates(bf16_shapes, seconds, dtypes=("bf16",))["bf16"]
    rates = {
        "fp32": round(rates["fp32"], 1),
        "bf16": round(rates["bf16"], 1),
        "bf16_over_fp32": round(rates["bf16"] / rates["fp32"], 2),
        "threads": 1,
        "shapes": [list(s) for s in shapes],
        "bf16_shapes": [list(s) for s in bf16_shapes],
    }
    auto = precision.auto_decision(refresh=remeasure)
    gl = os.environ.get("MUJOCO_GL", "egl")
    gl_library = GL_LIBRARIES.get(gl)
    return {
        "cpu": {
            "model": cpu_model(),
            "isa": torch.backends.cpu.get_cpu_capability(),
            "isa_full": precision.cpu_isa(),
            "amx_bf16": "amx_bf16" in flags,
            "avx512_bf16": "avx512_bf16" in flags,
            "avx512f": "avx512f" in flags,
            "avx2": "avx2" in flags,
            "native_bf16": native,
        },
        "cores": {
            "count": os.cpu_count(),
            "usable": len(affinity) if affinity is not None else os.cpu_count(),
            "affinity": affinity,
        },
        "matmul_gflops": rates,
        "auto_precision": {
            "cpu": auto.precision,
            "reason": auto.reason,
            "source": auto.source,
            "fp32_gflops": auto.fp32_gflops,
            "bf16_gflops": auto.bf16_gflops,
            "cache": str(precision.cache_path()),
            "key": auto.key,
            "cuda": precision.resolve_precision("auto", "cuda")
            if torch.cuda.is_available()
            else None,
        },
        "threads": {
            "torch_intra_op": torch.get_num_threads(),
            "torch_inter_op": torch.get_num_interop_threads(),
            **{name: os.environ.get(name) for name in THREAD_VARIABLES},
        },
        "video": {
            "MUJOCO_GL": gl,
            "library": gl_library,
            "library_found": bool(gl_library and ctypes.util.find_library(gl_library)),
            "fallbacks": {
                name: bool(ctypes.util.find_library(lib))
                for name, lib in GL_LIBRARIES.items()
                if name != gl
            },
        },
        "extras": {name: _version(name) for name in EXTRAS},
        "versions": {
            "python": sys.version.split()[0],
            "torch": torch.__version__,
            "mbrl-tools": _version("mbrl-tools"),
            "mujoco": _version("mujoco"),
        },
        "seconds": round(time.perf_counter() - start, 3),
    }


def _version(package: str) -> str | None:
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return None


def format_report(report: dict[str, Any]) -> str:
    """The report as aligned `name: value` lines for a terminal."""
    cpu, cores, rates, auto = (
        report["cpu"],
        report["cores"],
        report["matmul_gflops"],
        report["auto_precision"],
    )
    bf16_note = "" if cpu["native_bf16"] else " (emulated: no AMX-BF16 or AVX512-BF16; one shape)"
    threads = report["threads"]
    env = (
        ", ".join(f"{k}={v}" for k, v in threads.items() if k.isupper() and v is not None)
        or "none set"
    )
    video = report["video"]
    found = "found" if video["library_found"] else "NOT found"
    others = [name for name, ok in video["fallbacks"].items() if ok]
    extras = ", ".join(
        f"{name} {v}" if v else f"{name} (not installed)" for name, v in report["extras"].items()
    )
    lines = [
        ("cpu", cpu["model"]),
        ("vector ISA", cpu["isa_full"]),
        (
            "cores",
            f"{cores['count']} ({cores['usable']} usable by this process: {cores['affinity']})",
        ),
        (
            "matmul, 1 thread",
            f"fp32 {rates['fp32']:.0f} GFLOP/s, bf16 {rates['bf16']:.0f}{bf16_note} "
            f"({rates['bf16_over_fp32']:.2f}x), model and critic layer shapes",
        ),
        (
            "--precision auto",
            f"{auto['cpu']} on the CPU: {auto['reason']} [{auto['source']}: {auto['cache']}]",
        ),
        (
            "torch threads",
            f"{threads['torch_intra_op']} intra-op, {threads['torch_inter_op']} inter-op; {env}",
        ),
        (
            "video (MUJOCO_GL)",
            f"{video['MUJOCO_GL']}: lib{video['library'] or '?'} {found}"
            + (f"; also available: {', '.join(others)}" if others else ""),
        ),
        ("optional extras", extras),
        ("versions", ", ".join(f"{k} {v}" for k, v in report["versions"].items())),
    ]
    if auto["cuda"] is not None:
        lines.insert(5, ("--precision auto (CUDA)", auto["cuda"]))
    width = max(len(name) for name, _ in lines)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in lines)
