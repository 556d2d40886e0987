"""`MPOConfig`: the MPO learner's hyper-parameters, validated when built.

Defaults are the paper's (appendix D.3) and Acme's where the paper is silent:
N = 20 target-policy samples per state, ε = 0.1 (the paper sweeps 0.1, 0.5),
ε_Σ = 1e-5, ε_μ = 1e-2 (the top of the paper's sweep 5e-4..1e-2; with a per-dimension
constraint Acme's rule of thumb is ε_μ / action-dims, so 1e-2 is the least restrictive
per-dimension choice and lets a freshly initialised policy move), duals as softplus
parameters initialised at θ_η 10, θ_μ 10, θ_Σ 10 (see below), Adam 3e-4 for policy and
critic, hard target copies every 200 steps, a 101-bin critic. The duals' Adam uses
Acme's 1e-2, not the paper's 1e-4: with θ_η initialised at 10, 1e-4 moves the temperature
about 0.01 per 100 steps, so the E-step weights stayed uniform and the policy did not move
in 1,000 learner steps of a walker-walk run (measured; about 90k learner steps would pass
before η fell below 1), while 1e-2 brought η to 0.4 in 1,300 steps and the run learned.
The paper's value is one `--mpo dual_lr=1e-4` away.

The std's multiplier starts at α_Σ = softplus(10) ≈ 10, not Acme's softplus(1000). The
M-step's pull on the std balances the KL penalty where KL_Σ ≈ ((1 - ρ) / (2 α_Σ))² per
dimension (ρ: the E-step weights' variance over σ², below 1 where the improved policy
is narrower), so at α_Σ = 1000 KL_Σ sits near 1e-8-1e-7, a hundredth of ε_Σ, and the
dual climbs down at Adam's ~dual_lr per step: about 1e5 learner steps before the
constraint is the one in force (measured: the std stayed at softplus(0) = 0.69 in every
run of 10-50k learner steps). From α_Σ ≈ 10 the dual reaches the equilibrium (tens) in
a few thousand steps and then holds KL_Σ at ε_Σ. Even then the std moves slowly by design:
KL_Σ ≈ δ² for a relative change δ of σ, the KL is measured against the target policy,
which is copied every `target_update_period` (P) steps, so after N learner steps
σ_N / σ_0 ≥ (1 - √ε_Σ)^(N/P) (about; the constraint is soft). With the paper's ε_Σ = 1e-5
and P = 200, 20k learner steps allow σ to fall by at most a quarter; runs that must see
the std settle within a few 10k learner steps need a larger ε_Σ (`--mpo epsilon_std=1e-4`
allows a factor of e per 100 target copies).
`critic_v_min/max = None` derives the critic support from the task (see
`networks.critic_support`). `critic_init_value` sets where a fresh critic's Q starts. By
default the head is near zero, so the initial distribution is near uniform and Q starts at
the middle of the support: 300 on GTTP's [0, 600], where the returns the agents see are
about 40. Hard target copies every P steps, with Retrace traces c cut to ~0.3 by
off-policy data, shrink that error by about γ^(1 + c + c² ...) = γ^1.4 a copy (measured
on ant-gttp: Q 300 -> 114 in 16.7k learner steps, 0.985 a copy), so it takes ~4e4
learner steps to fall to a twentieth. A number v starts the distribution two-hot at v (mean v) for every state and
action, as DreamerV3 and TD-MPC2 start their critics at 0. `critic_clip_actions` (on)
values an action as the environment executes it, clipped to the bounds; runs made before
it existed evaluated the N policy samples unclipped (their run.json lacks the key), and on
walker-walk with ε_Σ 1e-4 the mean std then grew 0.69 -> 1.4 in 145k env steps while the
MPO run's evaluations collapsed (338 -> 42). `small()` is a preset for the 2-core machines.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from mbrl_tools.core.errors import MbrlError


@dataclass(frozen=True)
class MPOConfig:
    discount: float = 0.99
    num_samples: int = 20
    epsilon: float = 0.1
    epsilon_mean: float = 1e-2
    epsilon_std: float = 1e-5
    init_log_temperature: float = 10.0
    init_log_alpha_mean: float = 10.0
    init_log_alpha_std: float = 10.0  # Acme: 1000, which freezes the std for ~1e5 steps (above)
    alpha: float = 1.0  # weight of J_MPO
    bc_weight: float = 0.0  # β, weight of J_BC
    retrace_lambda: float = 1.0
    target_update_period: int = 200
    policy_lr: float = 3e-4
    critic_lr: float = 3e-4
    dual_lr: float = 1e-2  # Acme's; the paper's 1e-4 stalls short runs (see above)
    grad_clip: float = 40.0  # global grad-norm clip per optimiser (Acme: 40); 0 disables
    critic_bins: int = 101
    critic_v_min: float | None = None
    critic_v_max: float | None = None
    critic_init_value: float | None = (
        None  # None: the initial distribution is near uniform (Acme); see below
    )
    critic_clip_actions: bool = (
        True  # Q(o, clip(a)): the executed action (networks.DistributionalCritic)
    )
    policy_hidden: tuple[int, ...] = (256, 256, 256)
    critic_hidden: tuple[int, ...] = (512, 512, 256)
    seed: int = 0  # the learner's torch generator (action samples) and network init

    def __post_init__(self) -> None:
        object.__setattr__(self, "policy_hidden", tuple(int(h) for h in self.policy_hidden))
        object.__setattr__(self, "critic_hidden", tuple(int(h) for h in self.critic_hidden))
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in (
                "policy_hidden",
                "critic_hidden",
                "critic_v_min",
                "critic_v_max",
                "critic_init_value",
            ):
                continue
            if f.name == "critic_clip_actions":
                if not isinstance(value, bool):
                    raise MbrlError(
                        f"MPO config: critic_clip_actions must be true or false, got {value!r}"
                    )
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise MbrlError(f"MPO config: {f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise MbrlError(f"MPO config: {f.name} must be finite, got {value}")
        if not 0.0 < self.discount < 1.0:
            raise MbrlError(f"MPO config: discount must be in (0, 1), got {self.discount}")
        for name in ("num_samples", "target_update_period"):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise MbrlError(
                    f"MPO config: {name} must be a positive integer, got {getattr(self, name)}"
                )
        if int(self.critic_bins) != self.critic_bins or self.critic_bins < 2:
            raise MbrlError(
                f"MPO config: critic_bins must be an integer >= 2, got {self.critic_bins}"
            )
        for name in ("epsilon", "epsilon_mean", "epsilon_std", "policy_lr", "critic_lr", "dual_lr"):
            if not getattr(self, name) > 0:
                raise MbrlError(f"MPO config: {name} must be positive, got {getattr(self, name)}")
        for name in ("alpha", "bc_weight", "grad_clip"):
            if getattr(self, name) < 0:
                raise MbrlError(f"MPO config: {name} must be >= 0, got {getattr(self, name)}")
        if self.alpha == 0 and self.bc_weight == 0:
            raise MbrlError(
                "MPO config: alpha and bc_weight are both 0, the policy would never learn"
            )
        if not 0.0 <= self.retrace_lambda <= 1.0:
            raise MbrlError(
                f"MPO config: retrace_lambda must be in [0, 1], got {self.retrace_lambda}"
            )
        for name in ("policy_hidden", "critic_hidden"):
            sizes = getattr(self, name)
            if not sizes or any(h < 1 for h in sizes):
                raise MbrlError(
                    f"MPO config: {name} must be a non-empty list of positive sizes, got {list(sizes)}"
                )
        if (self.critic_v_min is None) != (self.critic_v_max is None):
            raise MbrlError("MPO config: give both critic_v_min and critic_v_max, or neither")
        if self.critic_v_min is not None:
            lo, hi = float(self.critic_v_min), float(self.critic_v_max)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise MbrlError(
                    f"MPO config: critic support needs finite v_min < v_max, got [{lo}, {hi}]"
                )
        if self.critic_init_value is not None and (
            isinstance(self.critic_init_value, bool)
            or not isinstance(self.critic_init_value, (int, float))
            or not math.isfinite(self.critic_init_value)
        ):
            raise MbrlError(
                f"MPO config: critic_init_value must be a finite number, got {self.critic_init_value!r}"
            )

    @classmethod
    def small(cls, **overrides: Any) -> "MPOConfig":
        """A preset for 2-core CPU machines: smaller networks, the paper's losses."""
        base = {"policy_hidden": (256, 256), "critic_hidden": (256, 256)}
        base.update(overrides)
        return cls(**base)

    def replace(self, **changes: Any) -> "MPOConfig":
        return replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["policy_hidden"] = list(self.policy_hidden)
        out["critic_hidden"] = list(self.critic_hidden)
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "MPOConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MbrlError(f"MPO config: unknown fields {unknown}")
        return cls(**data)
