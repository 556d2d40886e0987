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


def check_number(what: str, value: Any, low: float = -math.inf, high: float = math.inf, *,
                 low_open: bool = False, high_open: bool = False) -> float:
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
        raise MbrlError(f"{what} needs at least one positive integer layer size, got {list(sizes)!r}")
    return sizes
