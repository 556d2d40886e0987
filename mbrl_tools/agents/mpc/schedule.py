"""Schedulable scalars of the MPC agent: values that are functions of the learner's step.

The proposal-mixture weight w (how often the pre-trained task-agnostic proposal ρ, not
π_θ, proposes) is one; the transfer experiments anneal it 1 -> 0 over M learner steps,
which is `Linear(1.0, 0.0, M)`. `parse_schedule` reads "0.5" (constant) or
"linear:START,END,STEPS" from the command line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mbrl_tools.core.errors import MbrlError


@dataclass(frozen=True)
class Constant:
    value: float

    def __call__(self, learner_steps: int) -> float:
        return float(self.value)

    def __str__(self) -> str:
        return f"{self.value:g}"


@dataclass(frozen=True)
class Linear:
    """start at step 0, end at step `steps` and after, linear in between."""

    start: float
    end: float
    steps: int

    def __call__(self, learner_steps: int) -> float:
        frac = min(max(learner_steps / self.steps, 0.0), 1.0)
        return float(self.start + (self.end - self.start) * frac)

    def __str__(self) -> str:
        return f"linear:{self.start:g},{self.end:g},{self.steps}"


Schedule = Constant | Linear


def parse_schedule(
    text: str, name: str = "--proposal-weight", low: float = 0.0, high: float = 1.0
) -> Schedule:
    """'W' or 'linear:START,END,STEPS', values in [low, high]; refused in one line otherwise."""
    try:
        if text.startswith("linear:"):
            a, b, m = text[len("linear:") :].split(",")
            schedule: Schedule = Linear(float(a), float(b), int(m))
            values = [schedule.start, schedule.end]
            if schedule.steps < 1:
                raise ValueError
        else:
            schedule = Constant(float(text))
            values = [schedule.value]
    except ValueError:
        raise MbrlError(
            f"{name} must be a number or linear:START,END,STEPS (STEPS >= 1), got {text!r}"
        ) from None
    for v in values:
        if not (math.isfinite(v) and low <= v <= high):
            raise MbrlError(
                f"{name} values must be finite and in [{low:g}, {high:g}], got {text!r}"
            )
    return schedule
