"""The rows of the transfer comparison: the paper's eight ways to start a run on the target task.

Each row names its command (`finetune` from scratch, or `transfer`), its variant and what
it transfers from the source: the model (finetuned or frozen) and/or the proposal (paper
section 5.3, figure 5; the package docstring has the table).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Row:
    name: str
    label: str  # the paper's name
    variant: str
    model: str | None = None  # "finetune" | "frozen": model transfer
    proposal: bool = False  # proposal transfer

    @property
    def from_scratch(self) -> bool:
        """Whether the row takes nothing from the source (its runs are any comparison's on the target)."""
        return self.model is None and not self.proposal

    @property
    def command(self) -> str:
        return "finetune" if self.from_scratch else "transfer"


ROWS = (
    Row("mpo-bc", "MPO+BC", "mpo-bc"),
    Row("mpo-bc+proposal", "MPO+BC + proposal transfer", "mpo-bc", proposal=True),
    Row("mpc-mpo-bc", "MPC+MPO+BC (scratch)", "mpc-mpo-bc"),
    Row("mpc-mpo-bc+proposal", "MPC+MPO+BC + proposal transfer", "mpc-mpo-bc", proposal=True),
    Row("finetune", "+Finetune (model transfer)", "mpc-mpo-bc", model="finetune"),
    Row(
        "finetune+proposal",
        "+Finetune + proposal transfer",
        "mpc-mpo-bc",
        model="finetune",
        proposal=True,
    ),
    Row("frozen", "+Frozen (model transfer)", "mpc-mpo-bc", model="frozen"),
    Row(
        "frozen+proposal",
        "+Frozen + proposal transfer",
        "mpc-mpo-bc",
        model="frozen",
        proposal=True,
    ),
)


ROW_NAMES = tuple(r.name for r in ROWS)
