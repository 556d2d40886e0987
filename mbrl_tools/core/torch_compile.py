"""`torch_compile`: torch.compile without the warnings of torch's own inductor import.

Importing inductor (on the first torch.compile of a process) imports `torch.utils.mkldnn`,
which still uses `torch.jit.script_method` and raises a DeprecationWarning per method: a
dozen lines at the top of every compiled run's log that say nothing about the run. Every
compiled step of the toolkit (the fused model step, the multi-step loss, the MPO target
critic) goes through this one function.
"""

from __future__ import annotations

import warnings
from typing import Any, Callable

import torch


def torch_compile(fn: Callable, **kwargs: Any) -> Callable:
    """`torch.compile(fn, **kwargs)`, with torch's own `script_method` deprecation silenced."""
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore",
            message=r"`torch\.jit\.script_method` is deprecated",
            category=DeprecationWarning,
        )
        return torch.compile(fn, **kwargs)
