"""The paper's agent variants (section 5.2): the objective α·J_MPO + β·J_BC and the actor's p_plan.

mpo and mpo-bc act with the policy; mpc-mpo and mpc-mpo-bc also learn a model and plan
with it (agents/mpc) at a step with probability p_plan. A variant is a row of this table;
the finetune stage, its CLI and the run tables read it from here.
"""

from __future__ import annotations

from dataclasses import dataclass

# β of mpo-bc when --bc-weight is not given. The paper tuned β per task over
# {0.001, 0.01, 0.1, 1} and does not list the winners. Without a planner (p_plan = 0) the
# BC term clones the replayed actions of older policies: a pull towards past behaviour,
# not towards a better teacher, so the default is small.
DEFAULT_BC_WEIGHT = 0.01


@dataclass(frozen=True)
class Variant:
    """One row of the paper's variants: objective α·J_MPO + β·J_BC, actor p_plan."""

    alpha: float
    bc_weight: float  # default β
    p_plan: float
    needs: str = ""  # why it cannot run yet (empty: it can)

    @property
    def mpc(self) -> bool:
        """An MPC variant: a model is learned and the actor plans (agents/mpc)."""
        return self.p_plan > 0


# The paper's section 5.2: p_plan 0.5 for the MPC variants (it beat 1.0), SMC S 250, H 10.
VARIANTS: dict[str, Variant] = {
    "mpo": Variant(alpha=1.0, bc_weight=0.0, p_plan=0.0),
    "mpo-bc": Variant(alpha=1.0, bc_weight=DEFAULT_BC_WEIGHT, p_plan=0.0),
    "mpc-mpo": Variant(alpha=1.0, bc_weight=0.0, p_plan=0.5),
    "mpc-mpo-bc": Variant(alpha=1.0, bc_weight=DEFAULT_BC_WEIGHT, p_plan=0.5),
}
