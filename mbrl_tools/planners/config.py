"""The planners' parameters: one validated dataclass, from the CLI to the planner to the results.

`PlannerConfig` holds every parameter of SMC, CEM and `none` (the proposal alone) with
one default each; `__post_init__` refuses bad values (NaN and inf included) with an
`MbrlError` naming the parameter, so a config that exists is a config that runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from mbrl_tools.core.errors import MbrlError

PLANNERS = ("smc", "cem", "none")


@dataclass(frozen=True)
class PlannerConfig:
    planner: str = "smc"  # smc, cem, or none (the proposal alone)
    samples: int = 250  # S: particles (SMC) / candidate sequences (CEM)
    horizon: int = 10  # H
    temperature: float = 0.1  # τ (SMC; the paper's best for the Ant walking tasks)
    iterations: int = 2  # I (CEM)
    elite: float = 0.15  # E, fraction of candidates kept (CEM)
    sigma: float = 0.5  # σ_init, initial std of the action sequences (CEM)
    discount: float = 1.0  # γ: CEM's return discount; SMC uses it only with a value function

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise MbrlError(f"planner must be one of {', '.join(PLANNERS)}, got {self.planner!r}")
        for name in ("samples", "horizon", "iterations"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise MbrlError(f"planner {name} must be an integer of at least 1, got {value!r}")
        for name in ("temperature", "elite", "sigma", "discount"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise MbrlError(f"planner {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))  # 1 and 1.0 serialise alike
        if not self.temperature > 0:
            raise MbrlError(f"SMC temperature must be positive, got {self.temperature}")
        if not 1e-6 <= self.temperature <= 1e6:  # weights exp(A/τ): beyond these, A/τ overflows float32
            raise MbrlError(f"SMC temperature must be in [1e-06, 1e+06], got {self.temperature}")
        if not 0 < self.elite <= 1:
            raise MbrlError(f"CEM elite fraction must be in (0, 1], got {self.elite}")
        if self.sigma < 0:
            raise MbrlError(f"CEM sigma must be non-negative, got {self.sigma}")
        if not 0 <= self.discount <= 1:
            raise MbrlError(f"planner discount must be in [0, 1], got {self.discount}")

    @property
    def num_elites(self) -> int:
        return max(1, int(round(self.elite * self.samples)))

    def keys(self) -> list[str]:
        """The parameters that matter to this planner (serialisation, tables)."""
        if self.planner == "none":
            return []
        keys = ["samples", "horizon"] + (["temperature"] if self.planner == "smc" else ["iterations", "elite", "sigma"])
        return keys + (["discount"] if self.discount != PlannerConfig.discount else [])

    def with_(self, **changes: Any) -> "PlannerConfig":
        return replace(self, **changes)


PARAMETERS = tuple(f.name for f in fields(PlannerConfig))
INT_PARAMETERS = ("samples", "horizon", "iterations")
