"""The planners' registry: every list of planners in the toolkit is read from here.

A planner is one module of this package that defines `PLANNER = PlannerEntry(...)`: its
name, its config class (`params.py`), how to build it, and what its callers need to
know about it (does it plan through a model; is its action one of S first actions
drawn from the proposal; which parameter the MPC actor's `--planner-temperature` sets, and
whether that parameter's default is the task's). `DEFAULT_PLANNER` is the planner a caller
uses when it is given none (the paper's SMC), so that no code outside this package tests a
planner's name.
The registry finds those modules itself (`entries()` imports each module of the package
once and keeps those with a `PLANNER`), so adding a planner is one new file: the CLI's
`--planner` lists, spec strings (`agents/policy_specs.py`), the flat `PlannerConfig` of specs
and results rows (`config.py`), the results tables' parameter symbols and the MPC actor
all follow. A planner module imports `params` and `base`, never `config` (the flat
record is made from the registry). `entries()` refuses a malformed entry (a numeric
parameter without a table symbol, a parameter two planners declare differently) the
first time any list is read, so a mistake fails at import, not when a table renders.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, fields
from typing import Any, Callable

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import default_planner_temperature
from mbrl_tools.planners.base import Planner, Proposal, ValueFunction
from mbrl_tools.planners.params import PlannerParams, kind_of

# the package's support modules, not imported by the search (no planner in them; `config` imports this module)
_SUPPORT = frozenset({"base", "budget", "config", "fused", "params", "particles", "registry"})


@dataclass(frozen=True)
class PlannerEntry:
    """One planner as the rest of the toolkit sees it."""

    name: str  # in specs and on the command line: planner:NAME, --planner NAME
    title: str  # in results-row labels: "ground truth + SMC, Gaussian proposal"
    config: type[PlannerParams]  # the planner's own parameters
    build: Callable[..., Any]  # (proposal, config, value function or None) -> a `base.Planner`
    rank: int  # where it comes in lists: the paper's SMC first, the proposal alone last
    uses_model: bool = True  # False: acts with the proposal alone (no model, no S x H)
    # the action is the first action of one of S particles whose first actions were drawn
    # i.i.d. from the proposal at the real state, so its density q(a) ≤ S·proposal(a): the MPC
    # actor stores log proposal(a) + log S for it (else a point mass's log-prob, cutting Retrace)
    samples_first_action: bool = False
    temperature: str | None = None  # the parameter the MPC actor's --planner-temperature sets
    # True: that parameter's default in the MPC actor is the task's (the envs registry's
    # `TaskEntry.planner_temperature`, the paper's per-task SMC τ), not the config's own
    task_temperature: bool = False


# The planner of a caller given none: the paper's (finetune's --planner, the MPC actor's settings)
DEFAULT_PLANNER = "smc"


_ENTRIES: tuple[PlannerEntry, ...] | None = None


def entries() -> tuple[PlannerEntry, ...]:
    """Every registered planner, in rank order (found and checked on the first call)."""
    global _ENTRIES
    if _ENTRIES is None:
        package = importlib.import_module(__name__.rpartition(".")[0])
        found = []
        for info in pkgutil.iter_modules(package.__path__):
            if info.name not in _SUPPORT:
                entry = getattr(
                    importlib.import_module(f"{package.__name__}.{info.name}"), "PLANNER", None
                )
                if isinstance(entry, PlannerEntry):
                    found.append(entry)
        checked = _checked(sorted(found, key=lambda e: (e.rank, e.name)))
        if not any(e.name == DEFAULT_PLANNER and e.uses_model for e in checked):
            raise TypeError(f"DEFAULT_PLANNER {DEFAULT_PLANNER!r} is no registered model planner")
        _ENTRIES = checked
    return _ENTRIES


def _checked(found: list[PlannerEntry]) -> tuple[PlannerEntry, ...]:
    names = [e.name for e in found]
    if len(set(names)) != len(names):
        raise TypeError(f"two planner modules register the same name: {names}")
    declared: dict[str, tuple[Any, str]] = {}
    for e in found:
        if not (isinstance(e.config, type) and issubclass(e.config, PlannerParams)):
            raise TypeError(f"planner {e.name}: config must be a PlannerParams dataclass")
        for f in fields(e.config):
            kind = kind_of(f)
            if kind is not str and not f.metadata.get("symbol"):
                raise TypeError(
                    f"planner {e.name}: parameter {f.name} has no table symbol (param(..., symbol))"
                )
            if kind is str and not f.metadata.get("choices"):
                raise TypeError(f"planner {e.name}: text parameter {f.name} lists no choices")
            first = declared.setdefault(f.name, (f.default, e.name))
            if first[0] != f.default or type(first[0]) is not type(f.default):
                raise TypeError(
                    f"parameter {f.name}: default {f.default!r} in {e.name}, {first[0]!r} in {first[1]}"
                )
        if e.temperature is not None and e.temperature not in {f.name for f in fields(e.config)}:
            raise TypeError(
                f"planner {e.name}: temperature names no parameter of its config ({e.temperature})"
            )
        if e.task_temperature and e.temperature is None:
            raise TypeError(f"planner {e.name}: task_temperature set but it names no temperature")
    return tuple(found)


def names(uses_model: bool | None = None) -> tuple[str, ...]:
    """The planners' names in rank order; `uses_model` True/False: only those that do / do not plan
    through a model (the MPC actor's choices are `names(uses_model=True)`)."""
    return tuple(e.name for e in entries() if uses_model is None or e.uses_model == uses_model)


def entry(name: str) -> PlannerEntry:
    """The planner called `name`; anything else is refused in one line."""
    for e in entries():
        if e.name == name:
            return e
    raise MbrlError(f"planner must be one of {', '.join(names())}, got {name!r}")


def default_temperature(name: str, task: str) -> float | None:
    """The temperature planner `name` gets on `task` when none is given: the task's for a planner
    whose entry says `task_temperature`, else None (the planner's config keeps its own default)."""
    return default_planner_temperature(task) if entry(name).task_temperature else None


def make_planner(proposal: Proposal, config: Any, value: ValueFunction | None = None) -> Planner:
    """The planner `config.planner` names (a flat `PlannerConfig`), built with its own config."""
    e = entry(config.planner)
    return e.build(proposal, e.config.from_values(config), value)
