"""A planner's own parameters: the base of every planner's config class, and `param`.

Each planner module declares a frozen dataclass of the parameters it reads (SMC's
`SMCConfig`: S, H, τ, γ, terminated), derived from `PlannerParams` (no parameters) or
`SampledParams` (S, H, γ, terminated: what every model-based planner shares). Each field
is made by `param`, which records what the rest of the toolkit needs to know about it:
its symbol in results tables (`S`, `τ`, ...), its help (plan-eval's sweep option
`--NAME` is made from it), the allowed values of a text parameter and how a table shows
the non-default ones, and whether it is optional (left out of spec strings while at its
default, so specs written before it existed read the same). The registry (`registry.py`) refuses a planner whose numeric
parameter has no symbol, so a table cannot fail to render later.

Validation is generic by the default's type, in `__post_init__`: an int is an integer of
at least 1, a float a finite number (stored as float: 1 and 1.0 serialise alike), a
text one of its choices; a config class adds its own range checks in `check()`. Bad
values raise `MbrlError` naming the parameter, so a config that exists is one that runs.
"""

from __future__ import annotations

import math
from dataclasses import Field, dataclass, field, fields, replace
from typing import Any, Mapping, Sequence

from mbrl_tools.core.errors import MbrlError


def param(
    default: Any,
    symbol: str = "",
    help: str = "",
    *,
    choices: Sequence[str] = (),
    labels: Mapping[str, str] | None = None,
    optional: bool = False,
) -> Any:
    """A planner parameter (a dataclass field): `symbol` names it in tables (numbers), `help` on
    the command line (a phrase, no final period), `labels` says how a table shows a text value
    other than the default, `optional` keeps it out of spec strings and tables while at its default."""
    metadata = {
        "symbol": symbol,
        "help": help,
        "choices": tuple(choices),
        "labels": dict(labels or {}),
        "optional": optional,
    }
    return field(default=default, metadata=metadata)


def kind_of(f: Field) -> type:
    """int, float or str: the kind of value a parameter holds (from its default)."""
    default = f.default
    if not isinstance(default, bool):
        for kind in (int, float, str):
            if isinstance(default, kind):
                return kind
    raise TypeError(
        f"planner parameter {f.name}: the default {default!r} is not an int, float or str"
    )


@dataclass(frozen=True)
class PlannerParams:
    """The parameters of a planner that has none (the proposal alone's base); see the module docstring."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value, kind = getattr(self, f.name), kind_of(f)
            if kind is int:
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise MbrlError(
                        f"planner {f.name} must be an integer of at least 1, got {value!r}"
                    )
            elif kind is float:
                if (
                    isinstance(value, bool)
                    or not isinstance(value, (int, float))
                    or not math.isfinite(value)
                ):
                    raise MbrlError(f"planner {f.name} must be a finite number, got {value!r}")
                object.__setattr__(self, f.name, float(value))
            elif value not in f.metadata["choices"]:
                raise MbrlError(
                    f"planner {f.name} must be {' or '.join(f.metadata['choices'])}, got {value!r}"
                )
        self.check()

    def check(self) -> None:
        """The class's own range checks (one `MbrlError` line each); none here."""

    @classmethod
    def parameters(cls) -> tuple[Field, ...]:
        return fields(cls)

    @classmethod
    def from_values(cls, values: Any) -> "PlannerParams":
        """This class's config from any object or mapping holding its parameters (the flat
        `PlannerConfig` of specs and results rows, or a config of this class)."""
        if isinstance(values, cls):
            return values
        get = (
            values.get
            if isinstance(values, Mapping)
            else lambda name, default: getattr(values, name, default)
        )
        return cls(**{f.name: get(f.name, f.default) for f in fields(cls)})

    def keys(self) -> list[str]:
        """The parameters that matter (spec strings, tables): the required ones in field order,
        then the optional ones that are not at their default."""
        required = [f.name for f in fields(self) if not f.metadata["optional"]]
        optional = [
            f.name
            for f in fields(self)
            if f.metadata["optional"] and getattr(self, f.name) != f.default
        ]
        return required + optional

    def with_(self, **changes: Any) -> "PlannerParams":
        return replace(self, **changes)


TERMINATED = ("keep", "drop")


@dataclass(frozen=True)
class SampledParams(PlannerParams):
    """What every model-based planner shares: S sequences or particles of H steps, their
    return's discount, and what becomes of those whose episode ended inside the plan."""

    samples: int = param(250, "S", "Particles / candidate sequences S")
    horizon: int = param(10, "H", "Planning horizon H")
    discount: float = param(
        1.0, "γ", "Discount γ of the return (SMC: with a value function only)", optional=True
    )
    terminated: str = param(
        "keep",
        help="Particles whose episode ended inside the plan (an OP3 fall in the "
        "simulator; learned models never end): keep (they stay in the resampling pool / among "
        "the sequences, with reward 0 from the fall) or drop (weight 0 while any other "
        "particle is left)",
        choices=TERMINATED,
        labels={"drop": "fallen dropped"},
        optional=True,
    )

    def check(self) -> None:
        if not 0 <= self.discount <= 1:
            raise MbrlError(f"planner discount must be in [0, 1], got {self.discount}")
