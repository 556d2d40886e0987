"""The MPO agent's networks: a distributional critic over a task-derived support, and the policy.

Critic (paper figure 9b, Acme's control torso): all observation groups and the action,
Linear -> LayerNorm -> tanh, then Linear -> ELU layers, then a linear head to `bins`
logits over a fixed support z; Q(o, a) = sum softmax(logits) * z. The first layer is split
into an observation part and an action part (W [o; a] = W_o o + W_a a): the observation
part is computed once per state and broadcast over the N sampled actions of each state,
which is mathematically the same layer and saves most of the first layer's cost.

Policy: the existing `GaussianPolicy` over all groups (tanh-scaled mean, softplus std +
1e-4), so actors, planners and checkpoints load it unchanged. `make_policy` only changes
its initial head weights (small, zero bias), as Acme does, so a fresh policy has mean ~0
and std softplus(0) + 1e-4 ~ 0.69.

Critic support per task (`critic_support`): [r_min, r_max] / (1 - γ) from the task's
declared per-step reward bounds (`envs.registry`, where the bounds are derived).
Targets outside the support are clipped, counted (`support_clipped_fraction`) and warned
about once by the learner; `MPOConfig.critic_v_min/max` override the derived support.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import reward_bounds as declared_reward_bounds
from mbrl_tools.policies.gaussian import GaussianPolicy


def task_reward_bounds(spec: TaskSpec) -> tuple[float, float]:
    """Declared per-step reward bounds (r_min, r_max) of the task, from its registry entry."""
    return declared_reward_bounds(spec.name)


def critic_support(
    spec: TaskSpec,
    discount: float,
    reward_bounds: tuple[float, float] | None = None,
    bins: int = 101,
    v_min: float | None = None,
    v_max: float | None = None,
) -> torch.Tensor:
    """The critic's `bins` equally spaced values: [v_min, v_max] if given, else bounds / (1 - γ)."""
    if v_min is None or v_max is None:
        r_min, r_max = reward_bounds if reward_bounds is not None else task_reward_bounds(spec)
        v_min, v_max = r_min / (1.0 - discount), r_max / (1.0 - discount)
    if not (math.isfinite(v_min) and math.isfinite(v_max) and v_min < v_max):
        raise MbrlError(f"critic support needs finite v_min < v_max, got [{v_min}, {v_max}]")
    return torch.linspace(float(v_min), float(v_max), int(bins))


def flat_observation(
    spec: TaskSpec, observation: dict[str, torch.Tensor], batch_dims: int
) -> torch.Tensor:
    """All observation groups (spec order), flattened and concatenated: [*batch, D]."""
    parts = []
    for group in spec.observation_groups:
        value = observation[group.name]
        parts.append(value.reshape(*value.shape[:batch_dims], group.size))
    return torch.cat(parts, dim=-1)


class DistributionalCritic(nn.Module):
    """logits(o, a) over `support`; `q(...)` is the mean under softmax(logits)."""

    def __init__(
        self,
        spec: TaskSpec,
        support: torch.Tensor,
        hidden: Sequence[int] = (512, 512, 256),
        init_value: float | None = None,
        clip_actions: bool = True,
    ):
        super().__init__()
        # The environment executes clip(a) to the action bounds, so Q(o, a) = Q(o, clip(a)): the
        # critic sees the executed action (as Acme's ClipToSpec before its critic). Unclipped,
        # the N policy samples beyond the bounds (most of them once σ > 1) are valued where the
        # critic was never trained, and the E-step can favour them without limit.
        self.clip_actions = bool(clip_actions)
        self.register_buffer(
            "action_minimum",
            torch.tensor(spec.action_minimum, dtype=torch.float32),
            persistent=False,
        )
        self.register_buffer(
            "action_maximum",
            torch.tensor(spec.action_maximum, dtype=torch.float32),
            persistent=False,
        )
        hidden = [int(h) for h in hidden]
        obs_size = sum(g.size for g in spec.observation_groups)
        self.obs_in = nn.Linear(obs_size, hidden[0])
        self.action_in = nn.Linear(spec.action_size, hidden[0], bias=False)
        self.norm = nn.LayerNorm(hidden[0])
        layers: list[nn.Module] = []
        for a, b in zip(hidden[:-1], hidden[1:]):
            layers += [nn.Linear(a, b), nn.ELU()]
        self.torso = nn.Sequential(*layers)
        self.head = nn.Linear(hidden[-1], support.numel())
        nn.init.zeros_(self.head.bias)
        with torch.no_grad():  # small head: the initial distribution is near uniform
            self.head.weight.mul_(1e-2)
        self.register_buffer("support", support.clone().float())
        if init_value is not None:
            with torch.no_grad():
                self.head.bias.copy_(initial_logits(self.support, float(init_value)))
        # one Linear over [o; a] in effect: initialise it as such (fan-in of both parts)
        bound = 1.0 / math.sqrt(obs_size + spec.action_size)
        for layer in (self.obs_in, self.action_in):
            nn.init.uniform_(layer.weight, -bound, bound)
        nn.init.uniform_(self.obs_in.bias, -bound, bound)

    def forward(self, obs_flat: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Logits [*batch, bins] for obs [*batch, D] and actions [*batch, nu], or [S, *batch, bins]
        for actions [S, *batch, nu] (S actions per state; the observation part is shared).
        Actions are clipped to the task's bounds first unless `clip_actions` is off."""
        h_obs = self.obs_in(obs_flat)
        if self.clip_actions:
            actions = actions.clamp(self.action_minimum, self.action_maximum)
        h_act = self.action_in(actions.to(h_obs.dtype))
        x = torch.tanh(self.norm(h_obs + h_act))  # broadcasts over a leading sample dimension
        return self.head(self.torso(x))

    def mean(self, logits: torch.Tensor) -> torch.Tensor:
        """Q = sum softmax(logits) * z, in fp32."""
        return torch.softmax(logits.float(), dim=-1) @ self.support


def initial_logits(support: torch.Tensor, value: float, floor: float = 1e-3) -> torch.Tensor:
    """Logits whose softmax over `support` has mean `value` (clipped into the support; at its
    ends within `floor` x the support's range): two-hot at the value, mixed with `floor` of
    uniform so that every bin keeps a finite logit and a gradient."""
    z = support.double()
    lo, hi = float(z[0]), float(z[-1])
    value = min(max(value, lo), hi)
    centre = (value - floor * float(z.mean())) / (
        1.0 - floor
    )  # two-hot mean that the mixture moves to `value`
    centre = min(max(centre, lo), hi)
    k = int(
        torch.searchsorted(z, torch.tensor([centre], dtype=z.dtype), right=True).clamp(
            1, len(z) - 1
        )
    )
    w = (centre - float(z[k - 1])) / float(z[k] - z[k - 1])
    probs = torch.full_like(z, floor / len(z))
    probs[k - 1] += (1.0 - floor) * (1.0 - w)
    probs[k] += (1.0 - floor) * w
    return probs.log().float()


def make_policy(spec: TaskSpec, hidden: Sequence[int]) -> GaussianPolicy:
    """The agent's policy (all groups) with a small initial head: mean ~ center, std ~ 0.69."""
    policy = GaussianPolicy.policy(spec, hidden)
    with torch.no_grad():
        policy.head.weight.mul_(1e-2)
        policy.head.bias.zero_()
    return policy
