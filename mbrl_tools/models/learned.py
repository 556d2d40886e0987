"""The learned model behind the planners' `Model` interface (mbrl_tools/models/interface.py).

`LearnedModel(checkpoint_or_module, spec, device)` starts S particles from the
environment's current observation, steps them all with one [S, nu] action batch per
call, and scores each step with the reward the task's registry entry names, computed from
the predicted observations (`envs.registry.observation_reward`; walking: v . e_target, OP3
adding its pose regulariser; GTTP: the task's observation-only planner reward; the point
mass: 1 - |p - goal| / |goal| from its position). State is the flat
observation [S, D] plus, for ensembles, each particle's member id: ids are dealt evenly
at `start` and travel with their trajectory through `reorder`, so every trajectory keeps
its member for the whole rollout (TS-infinity). Learned particles never terminate.
A stochastic model draws its output noise from a generator that `seed_noise` derives from the
planning call's own (the planners call it as they start), so an episode's plans do not
depend on what the process ran before it (another row, another episode, a worker's share).

`evaluation` picks how the per-group MLPs run: "fused" (default; one matmul + batched
matmuls) or "separate" (G nn.Linear stacks, same weights). On this shared 2-core CPU
benchmarks/models.py measured the two within 0.7x-1.4x of each other run to run, so
"auto" means fused until a clear winner is measured (CUDA: fused, fewer launches).

`precision` ("fp32" default, "bf16", "auto": `mbrl_tools.core.precision`) and `compile`: fp32
without compile is the eager step above, bit for bit; bf16 (or compile) runs
`fused_step.FusedStep` where the model supports it; otherwise `compile` runs the model's own
step under torch.compile (`fused_step.CompiledModelStep`: GTTP models) and bf16 alone the
eager step under autocast (ensembles stay eager).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.envs.registry import observation_reward
from mbrl_tools.models.interface import Transition
from mbrl_tools.models.loading import load_model
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.ensemble import Ensemble
from mbrl_tools.models.structure import ObsLayout

RewardFn = Callable[[dict[str, torch.Tensor]], torch.Tensor]


@dataclass
class LearnedState:
    observation: torch.Tensor  # [S, D] flat, ObsLayout order
    members: torch.Tensor | None  # [S] long, ensemble member of each particle

    def __len__(self) -> int:
        return int(self.observation.shape[0])


class LearnedModel:
    """A trained dynamics model as planners see it (implements models.interface.Model)."""

    def __init__(
        self,
        model: torch.nn.Module | str | os.PathLike,
        spec: TaskSpec,
        device: torch.device | str = "cpu",
        evaluation: str = "auto",
        sample: bool = True,
        reward: RewardFn | None = None,
        precision: str = "fp32",
        compile: bool = False,
    ):
        from mbrl_tools.core.precision import resolve_precision

        self.device = torch.device(device)
        self.precision = resolve_precision(precision, self.device)
        if isinstance(model, (str, os.PathLike)):
            model, _ = load_model(model, spec, self.device)
        self.net = model.to(self.device).eval()
        self.spec, self.layout = spec, ObsLayout.from_spec(spec)
        if evaluation not in ("auto", "fused", "separate"):
            raise ValueError(f"evaluation must be auto, fused or separate, not {evaluation!r}")
        if evaluation == "separate":
            members = self.net.members if isinstance(self.net, Ensemble) else [self.net]
            for m in members:
                m.net = m.net.separate()
        self.sample = sample
        self.noise: torch.Generator | None = None  # `seed_noise`; None: torch's global RNG
        self.reward_fn = reward or observation_reward(spec)
        self._fused = None
        self._compiled = (
            None  # models the fused step does not take, under compile: `CompiledModelStep`
        )
        if self.precision == "bf16" or compile:
            from mbrl_tools.models import fused_step

            if fused_step.supports(self.net):
                self._fused = fused_step.FusedStep(
                    self.net, self.reward_fn, self.precision, compile=compile
                )
            elif compile and isinstance(self.net, StructuredDynamics):
                self._compiled = fused_step.CompiledModelStep(self.net, self.precision)

    @property
    def fused(self) -> Any:
        """The prepared `fused_step.FusedStep` this model steps with, or None (the exact
        fp32 eager path, or a model the fused step does not support)."""
        return self._fused

    def _flat(self, observation: dict[str, Any]) -> torch.Tensor:
        obs = {
            k: torch.as_tensor(np.asarray(v) if not isinstance(v, torch.Tensor) else v)
            for k, v in observation.items()
        }
        return self.layout.flatten(obs).to(self.device, torch.float32)

    @property
    def stochastic(self) -> bool:
        """Whether steps draw output noise (a stochastic model, sampled)."""
        members = self.net.members if isinstance(self.net, Ensemble) else [self.net]
        return self.sample and any(getattr(m, "stochastic", False) for m in members)

    def seed_noise(self, generator: torch.Generator) -> None:
        """Draw this planning call's output noise from a generator seeded by `generator`'s seed
        (read, not drawn from: the planner's own stream is left as it is)."""
        if self.stochastic:
            seed = (generator.initial_seed() * 0x9E3779B1 + 0x7F4A7C15) % 2**63
            self.noise = torch.Generator(device=self.device).manual_seed(seed)

    def start(self, env: Any, observation: dict[str, Any], num_particles: int) -> LearnedState:
        flat = self._flat(observation).reshape(-1, self.layout.size)
        if flat.shape[0] == 1:
            flat = flat.expand(num_particles, -1).clone()
        members = None
        if isinstance(self.net, Ensemble):
            members = (
                torch.arange(num_particles, device=self.device) * self.net.size
            ) // num_particles
        return LearnedState(flat, members)

    @torch.no_grad()
    def step(self, state: LearnedState, actions: torch.Tensor):
        actions = torch.as_tensor(actions, device=self.device, dtype=torch.float32)
        if self._fused is not None or self._compiled is not None or self.precision != "fp32":
            return self._fast_step(state, actions)
        if isinstance(self.net, Ensemble):
            nxt = self.net.step(
                state.observation,
                actions,
                sample=self.sample,
                members=state.members,
                generator=self.noise,
            )
        else:
            nxt = self.net.step(state.observation, actions)
        obs = self.layout.unflatten(nxt)
        reward = self.reward_fn(obs)
        terminated = torch.zeros(nxt.shape[0], dtype=torch.bool, device=self.device)
        return Transition(LearnedState(nxt, state.members), obs, reward, terminated)

    def _fast_step(self, state: LearnedState, actions: torch.Tensor) -> Transition:
        """`step` off the exact-fp32 path: the fused step, the compiled model step (GTTP,
        under compile), or the eager step under bf16 autocast (ensembles, GTTP without
        compile); states and rewards stay fp32 either way."""
        from mbrl_tools.core.precision import autocast

        reward = None
        if self._fused is not None:
            nxt, reward = self._fused(state.observation, actions)
        elif self._compiled is not None:
            nxt = self._compiled(state.observation, actions)
        else:
            with autocast(self.precision, self.device):
                if isinstance(self.net, Ensemble):
                    nxt = self.net.step(
                        state.observation,
                        actions,
                        sample=self.sample,
                        members=state.members,
                        generator=self.noise,
                    )
                else:
                    nxt = self.net.step(state.observation, actions)
            nxt = nxt.float()
        obs = self.layout.unflatten(nxt)
        reward = self.reward_fn(obs) if reward is None else reward
        terminated = torch.zeros(nxt.shape[0], dtype=torch.bool, device=self.device)
        return Transition(LearnedState(nxt, state.members), obs, reward.float(), terminated)

    def observe(self, state: LearnedState) -> dict[str, torch.Tensor]:
        return self.layout.unflatten(state.observation)

    def reorder(self, state: LearnedState, indices: torch.Tensor) -> LearnedState:
        idx = indices.to(self.device)
        return LearnedState(
            state.observation[idx], None if state.members is None else state.members[idx]
        )
