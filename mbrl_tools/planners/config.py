"""`PlannerConfig`: the flat record of a planner and every registered planner's parameters.

Each planner reads its own config class (`SMCConfig`, `CEMConfig`, ... in its module);
this record is what specs, sweeps and results rows carry: the planner's name and one
value for every parameter any registered planner declares, so a `plan-eval` sweep
can set `--iterations` for SMC and CEM rows alike and every results row has the same
keys. It is a frozen dataclass generated from the registry (`registry.entries()`), so
a planner's new parameter appears here, in `PARAMETERS` and in the spec parser
without editing this file. `__post_init__` validates every value with the config
class that declares it (one `MbrlError` line naming the parameter); `own()` is the
named planner's config, `keys()` the parameters that matter to it (spec strings,
tables).
"""

from __future__ import annotations

from dataclasses import field, fields, make_dataclass, replace
from typing import Any

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.planners import registry
from mbrl_tools.planners.params import PlannerParams, kind_of

PLANNERS = registry.names()


class _Record:
    """The methods of the generated `PlannerConfig` (see the module docstring)."""

    planner: str

    def __post_init__(self) -> None:
        registry.entry(self.planner)  # a known planner, else one line listing them
        for e in registry.entries():
            own = e.config.from_values(self)  # validates the parameters that config declares
            for f in fields(own):
                object.__setattr__(
                    self, f.name, getattr(own, f.name)
                )  # ints stay int, 1 -> 1.0 for floats

    def own(self) -> PlannerParams:
        """The named planner's own config (its parameters, validated)."""
        return registry.entry(self.planner).config.from_values(self)

    def keys(self) -> list[str]:
        """The parameters that matter to this planner (spec strings, tables)."""
        return self.own().keys()

    def with_(self, **changes: Any) -> "PlannerConfig":
        return replace(self, **changes)  # type: ignore[type-var]


def _parameters() -> list[tuple[str, type, Any]]:
    """(name, kind, field) of every registered parameter: the required ones in rank order of
    their planners, then the optional ones (as in spec strings)."""
    seen: dict[str, Any] = {}
    for optional in (False, True):
        for e in registry.entries():
            for f in fields(e.config):
                if f.name not in seen and bool(f.metadata["optional"]) == optional:
                    seen[f.name] = f
    return [(name, kind_of(f), f) for name, f in seen.items()]


def _make_record() -> type:
    columns = [("planner", str, field(default=PLANNERS[0]))]
    columns += [
        (name, kind, field(default=f.default, metadata=f.metadata))
        for name, kind, f in _parameters()
    ]
    cls = make_dataclass("PlannerConfig", columns, bases=(_Record,), frozen=True)
    cls.__module__, cls.__doc__ = (
        __name__,
        "The planner's name and every registered planner parameter.",
    )
    return cls


PlannerConfig: Any = _make_record()

PARAMETERS = tuple(f.name for f in fields(PlannerConfig))
INT_PARAMETERS = tuple(name for name, kind, _ in _parameters() if kind is int)
STR_PARAMETERS = ("planner",) + tuple(name for name, kind, _ in _parameters() if kind is str)
FLOAT_PARAMETERS = tuple(name for name, kind, _ in _parameters() if kind is float)


def parameter_field(name: str) -> Any:
    """The dataclass field of parameter `name` (its symbol, help, choices, labels)."""
    for f in fields(PlannerConfig):
        if f.name == name:
            return f
    raise MbrlError(f"no planner parameter {name!r}; known: {', '.join(PARAMETERS[1:])}")


def table_parameters(config: Any) -> list[str]:
    """The parameters of a results-table row: `S=250 H=10 τ=0.1`, text values by their labels
    (`fallen dropped`), as `config.keys()` lists them."""
    parts = []
    for key in config.keys():
        value, meta = getattr(config, key), parameter_field(key).metadata
        parts.append(
            meta["labels"].get(value, value)
            if isinstance(value, str)
            else f"{meta['symbol']}={value:g}"
        )
    return parts
