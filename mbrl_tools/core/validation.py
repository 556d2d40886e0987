"""Checks that config dataclasses run in `__post_init__`: one-line `MbrlError`s naming the field.

So a config that exists is a config that runs: integers where counts are meant, finite
numbers (NaN and inf refused) within their ranges.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from mbrl_tools.core.errors import MbrlError


def check_int(what: str, value: Any, minimum: int) -> int:
    """`value` as an int, refused unless it is an integer of at least `minimum`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise MbrlError(f"{what} must be an integer of at least {minimum}, got {value!r}")
    return int(value)


def check_number(
    what: str,
    value: Any,
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """`value` as a float, refused unless it is finite and in the range (open or closed ends)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise MbrlError(f"{what} must be a finite number, got {value!r}")
    if value < low or value > high or (low_open and value == low) or (high_open and value == high):
        lo = "(" if low_open else "["
        hi = ")" if high_open else "]"
        raise MbrlError(f"{what} must be in {lo}{low:g}, {high:g}{hi}, got {value!r}")
    return float(value)


def check_sizes(what: str, value: Sequence[int]) -> tuple[int, ...]:
    """Hidden-layer sizes: a non-empty sequence of positive integers, as a tuple."""
    sizes = tuple(value)
    if not sizes or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in sizes):
        raise MbrlError(
            f"{what} needs at least one positive integer layer size, got {list(sizes)!r}"
        )
    return sizes


# -- sizes bounded before work (issue 30): each grew until the process was killed -----

# S x H of one plan: the paper's budgets are S 250 x H 10 (2,500); a plan holds S x H actions
# and model states at once (at S x H = 2^22 already about 2 GB for the Ant's 100 floats a step)
MAX_PLAN_SIZE = 1 << 22
# steps of one episode: every array of an episode is held in memory (the paper's are 1,000)
MAX_EPISODE_STEPS = 1_000_000
MAX_EPISODES = (
    1_000_000  # episodes of one collect or plan-eval (10^7 jobs alone held 2.1 GB before the bound)
)


def check_plan_size(samples: int, horizon: int, options: str = "--samples x --horizon") -> None:
    """Refuse a planner budget S x H above MAX_PLAN_SIZE, naming the options it came from."""
    if samples * horizon > MAX_PLAN_SIZE:
        raise MbrlError(
            f"{options} = {samples} x {horizon} = {samples * horizon:.3g} planned steps: at most "
            f"{MAX_PLAN_SIZE:,} (2^22) fit in memory at once (the paper's budget is 250 x 10)"
        )


def check_episode_steps(value: Any, option: str = "--episode-steps") -> int:
    """An episode length: an integer in [1, MAX_EPISODE_STEPS]."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise MbrlError(f"{option} must be an integer of at least 1, got {value!r}")
    if value > MAX_EPISODE_STEPS:
        raise MbrlError(
            f"{option} {value} is more than {MAX_EPISODE_STEPS:,} steps, the most one episode "
            "may hold in memory (the paper's episodes are 1,000 steps)"
        )
    return value


def machine_memory_bytes() -> int:
    """Physical memory of this machine (8 GiB where it cannot be read)."""
    import os

    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8 << 30


def check_fits_memory(option: str, value: int, bytes_each: float, each: str) -> int:
    """Refuse a size whose estimated memory (`value` x `bytes_each`) is more than half of this
    machine's: in one line naming the option, the estimate and the largest value that fits."""
    total = machine_memory_bytes()
    limit = max(1, int(total // 2 // max(bytes_each, 1.0)))
    if value > limit:
        raise MbrlError(
            f"{option} {value}: about {value * bytes_each / 2**30:.3g} GiB ({bytes_each:,.0f} bytes a "
            f"{each}), more than half of this machine's {total / 2**30:.0f} GiB memory; at most "
            f"{limit:,} fits"
        )
    return value
