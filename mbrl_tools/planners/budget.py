"""Planner budgets: named presets of the planner compute and the sweeps of `plan-eval`.

`cheap` is the learning runs' budget (S 250, H 10, the task's τ, Gaussian std 1), `paper`
the paper's Table 1 (S 2000, H 30; inside `--table` τ ∈ {0.001, 0.01, 0.1} for SMC and
Gaussian std ∈ {0.5, 1, 2} swept, best per row). A results file records the resolved
budget (`resolve_budget`); `describe_budget` is its one-line name, shared by the Markdown
table, the plot and the report.
"""

from __future__ import annotations

from typing import Any, Sequence

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import default_planner_temperature

# name -> (samples, horizon, SMC τ values in --table (None: the task's τ), Gaussian stds in --table)
BUDGETS: dict[str, tuple[int, int, tuple[float, ...] | None, tuple[float, ...]]] = {
    "cheap": (250, 10, None, (1.0,)),  # the learning runs' budget (paper appendix E)
    "paper": (
        2000,
        30,
        (0.001, 0.01, 0.1),
        (0.5, 1.0, 2.0),
    ),  # Table 1 (appendix E.1: best of sweeps)
}


def resolve_budget(
    name: str,
    task: str,
    table: bool,
    *,
    samples: Sequence[int] | None = None,
    horizon: Sequence[int] | None = None,
    temperature: Sequence[float] | None = None,
    gaussian_std: Sequence[float] | None = None,
) -> dict[str, Any]:
    """The budget's S, H, τ and Gaussian-std lists; values given explicitly override it.

    Outside `--table` the paper budget sweeps nothing (τ: the task's default). CEM's and
    MPPI's own parameters keep their defaults under both budgets (the paper also swept
    CEM's E, I and σ_init; pass them as lists to sweep).
    """
    if name not in BUDGETS:
        raise MbrlError(f"--budget must be one of {', '.join(BUDGETS)}, got {name!r}")
    s, h, temperatures, stds = BUDGETS[name]
    preset = {
        "samples": [s],
        "horizon": [h],
        "temperature": list(temperatures)
        if table and temperatures
        else [default_planner_temperature(task)],
        "gaussian_std": list(stds),
    }
    given = {
        "samples": samples,
        "horizon": horizon,
        "temperature": temperature,
        "gaussian_std": gaussian_std,
    }
    resolved = {k: list(given[k]) if given[k] is not None else v for k, v in preset.items()}
    if not table:
        resolved.pop("gaussian_std")
    overridden = [k for k in resolved if given[k] is not None and list(given[k]) != preset[k]]
    return {"name": name, **resolved, "overridden": overridden}


def describe_budget(budget: dict[str, Any]) -> str:
    """One line: `paper (S 2000, H 30, τ 0.001/0.01/0.1, Gaussian std 0.5/1/2)`."""

    def values(key: str) -> str:
        return "/".join(f"{v:g}" for v in budget[key])

    parts = [f"S {values('samples')}", f"H {values('horizon')}", f"τ {values('temperature')}"]
    if "gaussian_std" in budget:
        parts.append(f"Gaussian std {values('gaussian_std')}")
    over = f"; overridden: {', '.join(budget['overridden'])}" if budget.get("overridden") else ""
    return f"{budget['name']} ({', '.join(parts)}{over})"
