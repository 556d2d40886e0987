"""`planner:...` behaviour policies: a planner (or a proposal alone) acting in an episode.

Spec: `planner:NAME[,key=value...]` with NAME one of smc, cem, none and keys

    model=ground-truth|CKPT   the simulator, or a learned dynamics checkpoint
    proposal=gaussian:STD|CKPT   zero-mean Gaussian, or a proposal/policy checkpoint
    reward=task|planner       score particles with the task or the planner reward
    samples, horizon          S, H (both planners)
    temperature               τ (SMC)
    iterations, elite, sigma  I, E, σ_init (CEM)
    threads                   MuJoCo threads of the ground-truth model
    precision=fp32|bf16|auto  learned-model network precision (mbrl_tools/precision.py)
    compile=0|1               torch.compile the learned-model step (warm-up: seconds)
    device=cpu|cuda[:N]       where a learned model and its proposal run (ground truth: CPU)

e.g. `planner:smc,model=ground-truth,proposal=gaussian:1.0,samples=250,horizon=10`.
The logged log-probability of a planner's action is the proposal's log-density at the
executed action at the current observation (the planner's own distribution has no
closed form); for `none` it is exactly the behaviour log-probability.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.envs.spec import TaskSpec
from mbrl_tools.errors import MbrlError
from mbrl_tools.planners.cem import CEMConfig, CEMPlanner
from mbrl_tools.planners.model import as_tensor_observation
from mbrl_tools.planners.proposal_only import ProposalOnly
from mbrl_tools.planners.smc import SMCConfig, SMCPlanner
from mbrl_tools.policies.behaviour import register_policy

PLANNERS = ("smc", "cem", "none")
_INT_KEYS = {"samples", "horizon", "iterations", "threads", "compile"}
_FLOAT_KEYS = {"temperature", "elite", "sigma"}
_STR_KEYS = {"model", "proposal", "reward", "precision", "device"}


@dataclass(frozen=True)
class PlannerSpec:
    """A parsed planner policy spec; `str(spec)` gives back a canonical spec string."""

    planner: str = "smc"
    model: str = "ground-truth"
    proposal: str = "gaussian:1.0"
    reward: str = "task"
    samples: int = 250
    horizon: int = 10
    temperature: float = 0.1
    iterations: int = 2
    elite: float = 0.15
    sigma: float = 0.5
    threads: int = 0  # 0: as many as the process may use
    precision: str = "fp32"  # learned models only; fp32 keeps earlier results bit for bit
    compile: int = 0
    device: str = "cpu"

    @classmethod
    def parse(cls, text: str) -> "PlannerSpec":
        name, *items = [part.strip() for part in text.split(",")] if text else [""]
        if name not in PLANNERS:
            raise MbrlError(f"planner spec must start with one of {', '.join(PLANNERS)} (got {name!r}), "
                            "as in planner:smc,model=ground-truth,proposal=gaussian:1.0")
        values: dict[str, Any] = {}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep:
                raise MbrlError(f"planner spec option {item!r} is not KEY=VALUE")
            try:
                if key in _INT_KEYS:
                    values[key] = int(value)
                elif key in _FLOAT_KEYS:
                    values[key] = float(value)
                elif key in _STR_KEYS:
                    values[key] = value
                else:
                    known = ", ".join(sorted(_INT_KEYS | _FLOAT_KEYS | _STR_KEYS))
                    raise MbrlError(f"unknown planner spec option {key!r}; known: {known}")
            except ValueError:
                raise MbrlError(f"planner spec option {key}={value!r} is not a number") from None
        spec = cls(planner=name, **values)
        spec.check()
        return spec

    def check(self) -> None:
        if self.reward not in ("task", "planner"):
            raise MbrlError(f"planner reward must be task or planner, got {self.reward!r}")
        if self.samples < 1 or self.horizon < 1 or self.iterations < 1:
            raise MbrlError("planner samples, horizon and iterations must be at least 1")
        if not self.temperature > 0:
            raise MbrlError(f"SMC temperature must be positive, got {self.temperature}")
        if not 0 < self.elite <= 1:
            raise MbrlError(f"CEM elite fraction must be in (0, 1], got {self.elite}")
        if self.sigma < 0:
            raise MbrlError(f"CEM sigma must be non-negative, got {self.sigma}")
        if self.precision not in ("fp32", "bf16", "auto"):
            raise MbrlError(f"planner precision must be fp32, bf16 or auto, got {self.precision!r}")

    def __str__(self) -> str:
        keys = ["model", "proposal"]
        if self.planner != "none":
            keys += ["reward", "samples", "horizon"]
            keys += ["temperature"] if self.planner == "smc" else ["iterations", "elite", "sigma"]
            keys += [k for k, d in (("precision", "fp32"), ("compile", 0), ("device", "cpu")) if getattr(self, k) != d]
        return "planner:" + ",".join([self.planner] + [f"{k}={getattr(self, k)}" for k in keys])

    def with_(self, **changes: Any) -> "PlannerSpec":
        new = replace(self, **changes)
        new.check()
        return new


def build_proposal(text: str, spec: TaskSpec, device: str = "cpu") -> Any:
    """`gaussian:STD` -> a fixed zero-mean Gaussian; a path -> a proposal/policy checkpoint."""
    from mbrl_tools.policies.gaussian import FixedGaussianProposal

    if text.startswith("gaussian:"):
        try:
            std = float(text.partition(":")[2])
        except ValueError:
            raise MbrlError(f"proposal {text!r}: expected gaussian:STD with a number") from None
        if not std > 0:
            raise MbrlError(f"proposal {text!r}: the std must be positive")
        return FixedGaussianProposal(spec, std)
    from mbrl_tools.policies.proposal_training import load_proposal

    return load_proposal(text, spec, device)[0]


def build_model(text: str, task: Task, reward: str, threads: int, precision: str = "fp32",
                compile: bool = False, device: str = "cpu") -> Any:
    """`ground-truth` -> the simulator; a path -> a learned dynamics checkpoint."""
    if text == "ground-truth":
        from mbrl_tools.planners.simulator import SimulatorModel

        return SimulatorModel(task, reward=reward, threads=threads or None)
    from mbrl_tools.models.planner_model import LearnedModel

    if not os.path.exists(text):
        raise MbrlError(f"model {text!r}: no such checkpoint (use ground-truth for the simulator)")
    # A learned model scores particles from predicted observations alone (the planner
    # reward where the task reward needs simulator state), whatever `reward` says.
    return LearnedModel(text, task.spec, device=device, precision=precision, compile=compile)


class PlannerPolicy:
    """Acts with a planner over a model, warm-started by a proposal."""

    def __init__(self, task: Task, spec: PlannerSpec):
        self.task, self.spec = task, spec
        # the simulator steps on the CPU: only learned models (and their proposals) move
        self.device = torch.device("cpu" if spec.planner == "none" or spec.model == "ground-truth" else spec.device)
        self.proposal = build_proposal(spec.proposal, task.spec, str(self.device))
        if spec.planner == "none":
            self.model, self.planner = None, ProposalOnly(self.proposal)
        else:
            threads = spec.threads or int(os.environ.get("MBRL_WORKER_THREADS", "0"))
            self.model = build_model(spec.model, task, spec.reward, threads, spec.precision, bool(spec.compile),
                                     str(self.device))
            if spec.planner == "smc":
                config = SMCConfig(samples=spec.samples, horizon=spec.horizon, temperature=spec.temperature)
                self.planner = SMCPlanner(self.proposal, config)
            else:
                config = CEMConfig(samples=spec.samples, horizon=spec.horizon, iterations=spec.iterations,
                                   elite_fraction=spec.elite, init_std=spec.sigma)
                self.planner = CEMPlanner(self.proposal, config)
        self._plan_ms: list[float] = []
        self._nonfinite = 0
        self._fallbacks = 0

    def reset(self, env: Environment) -> None:
        self._plan_ms, self._nonfinite, self._fallbacks = [], 0, 0

    @torch.no_grad()
    def act(self, env: Environment, observation: Observation,
            rng: np.random.Generator) -> tuple[np.ndarray, float]:
        generator = torch.Generator(device=self.device).manual_seed(int(rng.integers(0, 2**62)))
        action, info = self.planner.act(self.model, env, observation, generator)
        self._plan_ms.append(float(info["plan_ms"]))
        self._nonfinite += int(info.get("nonfinite", 0))
        self._fallbacks += int(bool(info.get("fallback", False)))
        obs = {k: v[None] for k, v in as_tensor_observation(observation, self.device).items()}
        log_prob = self.proposal.log_prob(obs, torch.as_tensor(action, dtype=torch.float32, device=self.device)[None])
        return action, float(log_prob[0])

    def episode_stats(self) -> dict[str, Any]:
        return {"planning_ms_per_action": float(np.mean(self._plan_ms)) if self._plan_ms else 0.0,
                "precision": getattr(self.model, "precision", "fp32"),
                "nonfinite_particles": self._nonfinite, "planner_fallbacks": self._fallbacks}


def _from_spec(spec: TaskSpec, args: str, task: Any) -> PlannerPolicy:
    return PlannerPolicy(task, PlannerSpec.parse(args))


register_policy("planner", _from_spec)
