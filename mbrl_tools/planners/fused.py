"""A planner's proposal + learned-model step as one prepared computation.

`fused_plan_step(model, proposal)` returns, for a `LearnedModel` that runs its fused
step (`precision=bf16`, or `compile`) and a proposal that samples exactly as one
Gaussian (`proposal.single_gaussian()`: the learned `GaussianPolicy`, the fixed-std
baseline, or a mixture that does not mix), a `FusedPlanStep`:

    step(obs [S, D], index [S], noise [S, nu]) -> (actions [S, nu], next_obs [S, D], reward [S])

which gathers the particles `index` (the previous step's resampling), samples the
proposal at their observations with the given standard-normal noise (the caller draws
it from the planner's generator with the shape and dtype `proposal.sample` would, so the
random stream is the one of the unfused path), clips to the action bounds, and steps
the model (`fused_step._step_core`) -- one generated computation under torch.compile,
the proposal's MLP in the model's compute dtype (bf16 weights cast once per weights
version, `policies.gaussian.PreparedGaussian`), its ELU the fast one. The reward is the
model's own (eager, on the step's output: a few small ops).

Anything else (no fused model step: the exact fp32 path; a mixing proposal; another
proposal class) gets None, and the planner keeps its unfused loop.
"""

from __future__ import annotations

from typing import Any, Callable

import torch

from mbrl_tools.models.fused_step import _step_core, compile_with_fallback
from mbrl_tools.policies.gaussian import (
    FixedGaussianProposal,
    GaussianPolicy,
    PreparedGaussian,
    gaussian_sample_core,
)


def _plan_core(
    obs, index, noise, low, high, columns, proposal: tuple | None, std: float, model: tuple
):
    """(actions, next_obs) of the gathered particles; see the module docstring."""
    obs = obs.index_select(0, index)
    if proposal is None:
        actions = std * noise
    else:
        x = (
            obs[:, columns[0] : columns[1]]
            if isinstance(columns, tuple)
            else obs.index_select(1, columns)
        )
        actions = gaussian_sample_core(x, noise, *proposal)
    actions = torch.maximum(torch.minimum(actions, high), low)
    return actions, _step_core(obs, actions, *model)


class FusedPlanStep:
    """`step(obs, index, noise) -> (actions, next_obs, reward)` for one model and proposal."""

    def __init__(self, model: Any, proposal: GaussianPolicy | FixedGaussianProposal):
        fused = model.fused
        self.fused, self.layout, self.reward_fn = fused, model.layout, fused.reward_fn
        self.device = model.device
        spec = model.spec
        self.low = torch.as_tensor(spec.action_minimum, device=self.device, dtype=torch.float32)
        self.high = torch.as_tensor(spec.action_maximum, device=self.device, dtype=torch.float32)
        self.action_size = spec.action_size
        self.prepared: PreparedGaussian | None = None
        self.std, self.columns = 0.0, (0, 0)
        if isinstance(proposal, GaussianPolicy):
            self.prepared = PreparedGaussian(proposal, fused.dtype)
            self.noise_dtype = proposal.head.weight.dtype
            self.columns = _columns(model.layout, proposal.groups, self.device)
        else:
            self.std, self.noise_dtype = proposal.std, torch.float32
        self._fn: Callable = _plan_core
        self.compiled = False
        if fused.compile_requested:
            self._fn = self._compile()

    def noise(self, count: int, generator: torch.Generator) -> torch.Tensor:
        """The standard-normal draw `proposal.sample` makes for `count` particles."""
        return torch.randn(
            (count, self.action_size),
            generator=generator,
            device=self.device,
            dtype=self.noise_dtype,
        )

    def __call__(
        self, obs: torch.Tensor, index: torch.Tensor, noise: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        proposal = self.prepared.params() if self.prepared is not None else None
        actions, nxt = self._fn(
            obs,
            index,
            noise,
            self.low,
            self.high,
            self.columns,
            proposal,
            self.std,
            self.fused.params(),
        )
        return actions, nxt, self.reward_fn(self.layout.unflatten(nxt)).float()

    def _compile(self) -> Callable:
        # CPU: the default mode; "max-autotune-no-cudagraphs" (inductor's AMX GEMM templates
        # with the bias + ELU fused in) measured no faster on S 250 and adds ~20 s of autotuning
        mode = "reduce-overhead" if self.device.type == "cuda" else None
        fn = compile_with_fallback(_plan_core, mode, "the eager fused planning step")
        self.compiled = fn is not _plan_core
        return fn


def _columns(
    layout: Any, groups: tuple[str, ...], device: torch.device
) -> tuple[int, int] | torch.Tensor:
    """The flat-observation columns of the proposal's input groups, in its order: a
    (start, stop) range where they are contiguous (a slice, no gather), else an index."""
    index = [i for g in groups for i in range(layout.slices[g].start, layout.slices[g].stop)]
    if index == list(range(index[0], index[0] + len(index))):
        return (index[0], index[0] + len(index))
    return torch.tensor(index, dtype=torch.long, device=device)


def fused_plan_step(model: Any, proposal: Any, cache: dict | None = None) -> FusedPlanStep | None:
    """The fused step of (model, proposal), or None where there is none (see the module
    docstring). `cache` (a planner's dict) keeps the last one built, so a planner that
    sees the same model and proposal again reuses it (and its cast weights)."""
    fused = getattr(model, "fused", None)
    single = getattr(proposal, "single_gaussian", None)
    if fused is None or single is None:
        return None
    gaussian = single()
    if not isinstance(gaussian, (GaussianPolicy, FixedGaussianProposal)):
        return None
    if isinstance(gaussian, GaussianPolicy) and not all(
        g in model.layout.slices for g in gaussian.groups
    ):
        return None
    if cache is not None and cache.get("fused") is fused and cache.get("proposal") is gaussian:
        return cache["step"]
    step = FusedPlanStep(model, gaussian)
    if cache is not None:
        cache.update(fused=fused, proposal=gaussian, step=step)
    return step
