"""What this machine is, without importing torch: the CPU model name.

Shared by the artifact metadata (`artifacts.machine_info`) and the per-machine cache of
the measured `auto` precision (`precision.auto_decision`), which keys on it.
"""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; else what `platform` says)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()
