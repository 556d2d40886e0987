"""The planners' parameters: one validated dataclass, from the CLI to the planner to the results.

`PlannerConfig` holds every parameter of SMC, CEM, MPPI and `none` (the proposal alone)
with one default each; `__post_init__` refuses bad values (NaN and inf included) with an
`MbrlError` naming the parameter, so a config that exists is a config that runs.
Parameters at their default that a planner does not always use (discount, terminated,
proposal_mode) stay out of `keys()`, so spec strings made before they existed read the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from mbrl_tools.core.errors import MbrlError

PLANNERS = ("smc", "cem", "mppi", "none")
TERMINATED = ("keep", "drop")
PROPOSAL_MODES = ("sample", "mean")


@dataclass(frozen=True)
class PlannerConfig:
    planner: str = "smc"  # smc, cem, mppi, or none (the proposal alone)
    samples: int = 250  # S: particles (SMC) / candidate sequences (CEM, MPPI)
    horizon: int = 10  # H
    temperature: float = 0.1  # τ (SMC; the paper's best for the Ant walking tasks)
    iterations: int = 2  # I (CEM)
    elite: float = 0.15  # E, fraction of candidates kept (CEM)
    sigma: float = 0.5  # σ_init, initial std of the action sequences (CEM)
    discount: float = 1.0  # γ: CEM's and MPPI's return discount; SMC uses it only with a value function
    # MPPI's defaults: the best of λ ∈ {0.1, 0.3, 1} x σ ∈ {0.5, 1} on ant-walk-forward, ground
    # truth, Gaussian proposal std 1, S 250, H 10 (2 episodes of 50 steps: 47 vs 26 for λ 1, σ 0.5)
    mppi_temperature: float = 0.1  # λ: MPPI's weights softmax(R/λ)
    mppi_noise: float = 1.0  # std of MPPI's Gaussian perturbations of the nominal sequence
    mppi_iterations: int = 1  # MPPI updates of the nominal sequence per call
    mppi_proposal: float = 0.1  # fraction of MPPI's S sequences sampled from the proposal through the model
    terminated: str = "keep"  # particles whose episode ended inside the plan: keep (reward 0) or drop (weight 0)
    proposal_mode: str = "sample"  # none: sample the proposal, or act with its mean

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise MbrlError(f"planner must be one of {', '.join(PLANNERS)}, got {self.planner!r}")
        for name in INT_PARAMETERS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise MbrlError(f"planner {name} must be an integer of at least 1, got {value!r}")
        for name in FLOAT_PARAMETERS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise MbrlError(f"planner {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))  # 1 and 1.0 serialise alike
        for name, what in (("temperature", "SMC temperature"), ("mppi_temperature", "MPPI temperature")):
            value = getattr(self, name)
            if not value > 0:
                raise MbrlError(f"{what} must be positive, got {value}")
            if not 1e-6 <= value <= 1e6:  # weights exp(A/τ): beyond these, A/τ overflows float32
                raise MbrlError(f"{what} must be in [1e-06, 1e+06], got {value}")
        if not 0 < self.elite <= 1:
            raise MbrlError(f"CEM elite fraction must be in (0, 1], got {self.elite}")
        if self.sigma < 0:
            raise MbrlError(f"CEM sigma must be non-negative, got {self.sigma}")
        if not self.mppi_noise > 0:
            raise MbrlError(f"MPPI noise must be positive, got {self.mppi_noise}")
        if not 0 <= self.mppi_proposal <= 1:
            raise MbrlError(f"MPPI proposal fraction must be in [0, 1], got {self.mppi_proposal}")
        if not 0 <= self.discount <= 1:
            raise MbrlError(f"planner discount must be in [0, 1], got {self.discount}")
        if self.terminated not in TERMINATED:
            raise MbrlError(f"planner terminated must be keep or drop, got {self.terminated!r}")
        if self.proposal_mode not in PROPOSAL_MODES:
            raise MbrlError(f"planner proposal_mode must be sample or mean, got {self.proposal_mode!r}")

    @property
    def num_elites(self) -> int:
        return max(1, int(round(self.elite * self.samples)))

    @property
    def num_proposal_sequences(self) -> int:
        """How many of MPPI's S sequences come from the proposal."""
        return int(round(self.mppi_proposal * self.samples))

    def keys(self) -> list[str]:
        """The parameters that matter to this planner (serialisation, tables)."""
        if self.planner == "none":
            return ["proposal_mode"] if self.proposal_mode != PlannerConfig.proposal_mode else []
        own = {"smc": ["temperature"], "cem": ["iterations", "elite", "sigma"],
               "mppi": ["mppi_temperature", "mppi_noise", "mppi_iterations", "mppi_proposal"]}[self.planner]
        optional = [k for k in ("discount", "terminated") if getattr(self, k) != getattr(PlannerConfig, k)]
        return ["samples", "horizon"] + own + optional

    def with_(self, **changes: Any) -> "PlannerConfig":
        return replace(self, **changes)


PARAMETERS = tuple(f.name for f in fields(PlannerConfig))
INT_PARAMETERS = ("samples", "horizon", "iterations", "mppi_iterations")
STR_PARAMETERS = ("planner", "terminated", "proposal_mode")
FLOAT_PARAMETERS = tuple(p for p in PARAMETERS if p not in INT_PARAMETERS + STR_PARAMETERS)
