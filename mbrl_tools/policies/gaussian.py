"""Gaussian policies and proposals (the paper's figure 9).

`GaussianPolicy` is an MLP torso over a chosen set of observation groups with a
Gaussian head: mean = tanh(x) scaled to the action bounds, std = softplus(y) + 1e-4.
Over all groups it is the agent's policy; over the proprioceptive groups only
(`GaussianPolicy.proposal(spec)`) it is the task-agnostic proposal, which transfers
between tasks of one embodiment. `FixedGaussianProposal` is the zero-mean, fixed-std
baseline proposal; it ignores observations.

Both implement the planners' `Proposal` (`sample(obs, generator)`, `mean(obs)`) and
`log_prob(obs, actions)` for behavioural cloning. Observations are dicts of tensors
[*batch, *group shape]; any number of leading batch dimensions is accepted.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import torch
from torch import nn

from mbrl_tools.core.activations import elu
from mbrl_tools.core.spec import TaskSpec

MIN_STD = 1e-4
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def _batch_shape(
    spec: TaskSpec, observation: dict[str, torch.Tensor]
) -> tuple[torch.Size, torch.Tensor]:
    """Leading batch shape of an observation dict, and one of its tensors (device/dtype)."""
    name, value = next(iter(observation.items()))
    ndim = len(spec.group(name).shape)
    return value.shape[: value.dim() - ndim], value


def gaussian_log_prob(mean: torch.Tensor, std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Log-density of diagonal Gaussians, summed over the last (action) dimension."""
    z = (actions - mean) / std
    return (-0.5 * z.pow(2) - std.log() - _LOG_SQRT_2PI).sum(dim=-1)


class GaussianPolicy(nn.Module):
    """π(a | o) = N(center + half_range · tanh(x), (softplus(y) + 1e-4)²), [x, y] = MLP(o)."""

    def __init__(self, spec: TaskSpec, groups: Sequence[str], hidden: Sequence[int] = (256, 256)):
        super().__init__()
        if not groups:
            raise ValueError("a Gaussian policy needs at least one observation group")
        self.spec = spec
        self.groups = tuple(groups)
        self.hidden = tuple(int(h) for h in hidden)
        self._shapes = {g: spec.group(g).shape for g in self.groups}
        in_size = sum(spec.group(g).size for g in self.groups)
        layers: list[nn.Module] = []
        for width in self.hidden:
            layers += [nn.Linear(in_size, width), nn.ELU()]
            in_size = width
        self.torso = nn.Sequential(*layers)
        self.head = nn.Linear(in_size, 2 * spec.action_size)
        low = torch.as_tensor(spec.action_minimum, dtype=torch.float32)
        high = torch.as_tensor(spec.action_maximum, dtype=torch.float32)
        self.register_buffer("center", (high + low) / 2)
        self.register_buffer("half_range", (high - low) / 2)

    @classmethod
    def policy(cls, spec: TaskSpec, hidden: Sequence[int] = (256, 256)) -> "GaussianPolicy":
        """The agent's policy: all observation groups."""
        return cls(spec, [g.name for g in spec.observation_groups], hidden)

    @classmethod
    def proposal(cls, spec: TaskSpec, hidden: Sequence[int] = (256, 256)) -> "GaussianPolicy":
        """The task-agnostic proposal: proprioceptive groups only."""
        return cls(spec, [g.name for g in spec.proprio_groups], hidden)

    def config(self) -> dict[str, Any]:
        """JSON-able constructor arguments (with the spec), for checkpoints."""
        return {"groups": list(self.groups), "hidden": list(self.hidden)}

    @classmethod
    def from_config(cls, spec: TaskSpec, config: dict[str, Any]) -> "GaussianPolicy":
        return cls(spec, config["groups"], config["hidden"])

    def _inputs(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        parts = []
        for name in self.groups:
            value = observation[name]
            batch = value.shape[: value.dim() - len(self._shapes[name])]
            parts.append(value.reshape(*batch, -1))
        return torch.cat(parts, dim=-1).to(self.head.weight.dtype)

    def forward(self, observation: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std), each [*batch, action_size]."""
        out = self.head(self.torso(self._inputs(observation)))
        loc, scale = out.chunk(2, dim=-1)
        return self.center + self.half_range * torch.tanh(loc), nn.functional.softplus(
            scale
        ) + MIN_STD

    def distribution(
        self, observation: dict[str, torch.Tensor]
    ) -> torch.distributions.Distribution:
        mean, std = self(observation)
        return torch.distributions.Independent(torch.distributions.Normal(mean, std), 1)

    def log_prob(self, observation: dict[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        """log π(actions | observation), [*batch]."""
        mean, std = self(observation)
        return gaussian_log_prob(mean, std, actions.to(mean.dtype))

    def sample(
        self, observation: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        mean, std = self(observation)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        return mean + std * noise

    def mean(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        return self(observation)[0]

    def single_gaussian(self) -> "GaussianPolicy":
        """The policy `sample` draws from (itself), for planners' fused proposal paths."""
        return self


class FixedGaussianProposal:
    """a ~ N(0, std² I): the paper's baseline proposal (std 0.5, 1 or 2); ignores observations."""

    def __init__(self, spec: TaskSpec, std: float):
        if not std > 0:
            raise ValueError(f"the Gaussian proposal needs a positive std, got {std}")
        self.spec = spec
        self.std = float(std)

    def _zeros(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        batch, like = _batch_shape(self.spec, observation)
        dtype = like.dtype if like.is_floating_point() else torch.float32
        return torch.zeros(*batch, self.spec.action_size, device=like.device, dtype=dtype)

    def sample(
        self, observation: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        zeros = self._zeros(observation)
        return self.std * torch.randn(
            zeros.shape, generator=generator, device=zeros.device, dtype=zeros.dtype
        )

    def mean(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        return self._zeros(observation)

    def single_gaussian(self) -> "FixedGaussianProposal":
        """The proposal `sample` draws from (itself), for planners' fused proposal paths."""
        return self

    def log_prob(self, observation: dict[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        zeros = self._zeros(observation)
        return gaussian_log_prob(zeros, torch.full_like(zeros, self.std), actions.to(zeros.dtype))


class PreparedGaussian:
    """A `GaussianPolicy`'s weights in a compute dtype, for fused (planning) evaluation.

    Weights are cast once per weights version: `params()` compares each tensor's storage
    and in-place version counter (bumped by `load_state_dict`, the default optimiser steps,
    `copy_`) with the last cast and re-casts only when one changed, so a policy trained or
    reloaded in place is never stale and an unchanged one is never re-cast per call.
    Not seen (same storage and counter, or new Parameter objects): `p.data.copy_()`,
    fused/foreach-kernel optimisers such as `Adam(fused=True)`, `load_state_dict(assign=True)`;
    after those, build a new PreparedGaussian (the project's own code uses none of them).
    Torso weights are stored [in, out] for `addmm`; the head's bias stays fp32 (it is
    added after the bf16 matmul's output is converted, as are tanh/softplus).
    """

    def __init__(self, policy: GaussianPolicy, dtype: torch.dtype = torch.float32):
        self.policy, self.dtype = policy, dtype
        self._watched = list(policy.parameters()) + [policy.center, policy.half_range]
        self._key: tuple = ()
        self._params: tuple = ()

    def params(self) -> tuple:
        """(torso weights, torso biases, head weight, head bias, center, half_range)."""
        key = tuple((t.data_ptr(), t._version) for t in self._watched)
        if key != self._key:
            self._params = self._cast()
            self._key = key
        return self._params

    @torch.no_grad()
    def _cast(self) -> tuple:
        linears = [m for m in self.policy.torso if isinstance(m, nn.Linear)]
        dt = self.dtype
        ws = tuple(m.weight.detach().t().contiguous().to(dt) for m in linears)
        bs = tuple(m.bias.detach().to(dt).clone() for m in linears)
        head = self.policy.head
        return (
            ws,
            bs,
            head.weight.detach().t().contiguous().to(dt),
            head.bias.detach().float().clone(),
            self.policy.center.float().clone(),
            self.policy.half_range.float().clone(),
        )


def gaussian_sample_core(
    x: torch.Tensor,
    noise: torch.Tensor,
    ws: tuple,
    bs: tuple,
    head_w: torch.Tensor,
    head_b: torch.Tensor,
    center: torch.Tensor,
    half_range: torch.Tensor,
) -> torch.Tensor:
    """`GaussianPolicy.sample` on flat inputs x [B, in] with the noise given, from
    `PreparedGaussian.params()`: the same formulas, the torso in the weights' dtype
    (ELU via `core.activations.elu`), the head's output and the sample in fp32."""
    h = x.to(ws[0].dtype) if ws else x.to(head_w.dtype)
    for w, b in zip(ws, bs):  # traced: bias + ELU + cast fused into one loop after the matmul
        h = (
            elu(torch.mm(h, w).float() + b.float()).to(h.dtype)
            if torch.compiler.is_compiling()
            else elu(torch.addmm(b, h, w))
        )
    out = torch.mm(h, head_w).float() + head_b
    nu = out.shape[1] // 2
    mean = center + half_range * torch.tanh(out[:, :nu])
    std = nn.functional.softplus(out[:, nu:]) + MIN_STD
    return mean + std * noise
