"""Policy and planner spec strings -> objects: the one parser of spec strings, and the one
place a spec string becomes a policy (`policy_from_spec`).

Behaviour-policy specs (`mbrl collect --policy`, plan-eval rows, episode jobs):

    gaussian:STD        zero-mean Gaussian, clipped to the action bounds
    uniform             uniform over the action bounds
    checkpoint:PATH     a trained proposal/policy checkpoint, sampled
    planner:NAME[,key=value...]   a planner acting over a model (below)

Planner spec: NAME one of the registered planners (`planners/registry.py`: smc, cem,
mppi, random-shooting, none), and keys

    model=ground-truth|CKPT   the simulator, or a learned dynamics checkpoint
    proposal=gaussian:STD|CKPT   zero-mean Gaussian, or a proposal/policy checkpoint
    reward=task|planner       score particles with the task or the planner reward; a learned
                              model predicts observations only, so on a task whose task reward
                              needs simulator state (GTTP) it needs reward=planner
    samples, horizon          S, H (every planner but none)
    temperature               τ (SMC)
    iterations, elite, sigma  I, E, σ_init (CEM)
    mppi_temperature, mppi_noise, mppi_iterations, mppi_proposal
                              λ, σ of the perturbations, I, fraction of proposal sequences (MPPI)
    discount                  γ (CEM's and MPPI's return; SMC with a value function)
    terminated=keep|drop      particles whose episode ended inside the plan (a fall) stay in
                              the pool with reward 0 (keep, the default) or get weight 0 (drop)
    proposal_mode=sample|mean none: sample the proposal (the default) or act with its mean
    threads                   MuJoCo threads of the ground-truth model (0: the worker's share)
    precision=fp32|bf16|auto  learned-model network precision (mbrl_tools/core/precision.py)
    compile=0|1               torch.compile the learned-model step (warm-up: seconds)
    device=cpu|cuda[:N]       where a learned model and its proposal run (ground truth: CPU)

e.g. `planner:smc,model=ground-truth,proposal=gaussian:1.0,samples=250,horizon=10`.
The planner's numbers are one `PlannerConfig` (every registered planner's parameters,
generated from the registry), parsed and validated once here; the spec string stays
the serialisation (workers and log metadata carry it). A value function
cannot come from a spec yet (the agent's critic will provide one); `value=` is refused.
The logged log-probability of a planner's action is the proposal's log-density at the
executed action at the current observation (the planner's own distribution has no
closed form); for `none` it is exactly the behaviour log-probability (with
proposal_mode=mean the behaviour is deterministic and it is the proposal's density).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, replace
from typing import Any, Callable

import numpy as np
import torch

from mbrl_tools.envs.base import Environment, Observation, Task
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.validation import check_plan_size
from mbrl_tools.planners import make_planner, registry
from mbrl_tools.planners.config import INT_PARAMETERS, PARAMETERS, STR_PARAMETERS, PlannerConfig
from mbrl_tools.models.interface import as_tensor_observation
from mbrl_tools.policies.noise import BehaviourPolicy, GaussianNoisePolicy, UniformPolicy

_SPEC_KEYS = ("model", "proposal", "reward", "threads", "precision", "compile", "device")
_INT_KEYS = set(INT_PARAMETERS) | {"threads", "compile"}
_OPTIONAL = (
    ("precision", "auto"),
    ("compile", 0),
    ("device", "cpu"),
)  # serialised only when not the default
_KNOWN = sorted((set(PARAMETERS) - {"planner"}) | set(_SPEC_KEYS))


@dataclass(frozen=True)
class PlannerSpec:
    """A parsed planner policy spec; `str(spec)` gives back the canonical spec string."""

    config: PlannerConfig = PlannerConfig()
    model: str = "ground-truth"
    proposal: str = "gaussian:1.0"
    reward: str = "task"
    threads: int = 0  # 0: the worker's share of the cores
    # learned models only. auto: bf16 where it measured faster on this CPU (tests/stages/test_bf16_agreement.py:
    # bf16 rows agree with fp32 ones within their standard errors); precision=fp32 reproduces results bit for bit
    precision: str = "auto"
    compile: int = 0
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.precision not in ("fp32", "bf16", "auto"):
            raise MbrlError(f"planner precision must be fp32, bf16 or auto, got {self.precision!r}")
        if self.compile not in (0, 1):
            raise MbrlError(f"planner compile must be 0 or 1, got {self.compile!r}")
        if not (self.device == "cpu" or self.device == "cuda" or self.device.startswith("cuda:")):
            raise MbrlError(f"planner device must be cpu, cuda or cuda:N, got {self.device!r}")
        if self.reward not in ("task", "planner"):
            raise MbrlError(f"planner reward must be task or planner, got {self.reward!r}")
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 0:
            raise MbrlError(f"planner threads must be a non-negative integer, got {self.threads!r}")
        gaussian_proposal_std(
            self.proposal
        )  # a Gaussian's std is checked here, a checkpoint where it is loaded
        if self.uses_model:  # the flags and a planner: spec's keys alike, before any episode
            check_plan_size(
                self.config.samples,
                self.config.horizon,
                "planner samples x horizon (--samples x --horizon, or samples= x horizon= in a spec)",
            )

    @property
    def planner(self) -> str:
        return self.config.planner

    @property
    def uses_model(self) -> bool:
        """The planner plans through `model` (every planner but `none`, the proposal alone)."""
        return registry.entry(self.planner).uses_model

    @classmethod
    def parse(cls, text: str) -> "PlannerSpec":
        name, *items = [part.strip() for part in text.split(",")] if text else [""]
        if name not in registry.names():
            raise MbrlError(
                f"planner spec must start with one of {', '.join(registry.names())} (got {name!r}), "
                "as in planner:smc,model=ground-truth,proposal=gaussian:1.0"
            )
        values: dict[str, Any] = {"planner": name}
        for item in items:
            key, sep, value = item.partition("=")
            if not sep:
                raise MbrlError(f"planner spec option {item!r} is not KEY=VALUE")
            if key == "value":
                raise MbrlError(
                    "planner spec option value=: a value function cannot be loaded from a spec yet "
                    "(pass one to the planner's class in code)"
                )
            if key not in _KNOWN:
                raise MbrlError(f"unknown planner spec option {key!r}; known: {', '.join(_KNOWN)}")
            try:
                values[key] = (
                    int(value)
                    if key in _INT_KEYS
                    else float(value)
                    if key in PARAMETERS and key not in STR_PARAMETERS
                    else value
                )
            except ValueError:
                raise MbrlError(f"planner spec option {key}={value!r} is not a number") from None
        return cls().with_(**values)

    def __str__(self) -> str:
        items = [f"model={self.model}", f"proposal={self.proposal}"]
        if self.uses_model:
            items.append(f"reward={self.reward}")
        items += [f"{k}={getattr(self.config, k)}" for k in self.config.keys()]
        if self.uses_model:
            items += [
                f"{k}={getattr(self, k)}" for k, default in _OPTIONAL if getattr(self, k) != default
            ]
        return "planner:" + ",".join([self.planner] + items)

    def with_(self, **changes: Any) -> "PlannerSpec":
        """A copy with some spec keys or planner parameters changed (validated)."""
        config = {k: changes.pop(k) for k in list(changes) if k in PARAMETERS}
        return replace(
            self, config=self.config.with_(**config) if config else self.config, **changes
        )

    def describe(self) -> dict[str, Any]:
        """The flat record of results rows: spec keys and every planner parameter."""
        return {
            "planner": self.planner,
            "model": self.model,
            "proposal": self.proposal,
            "reward": self.reward,
            **{k: v for k, v in asdict(self.config).items() if k != "planner"},
            "threads": self.threads,
            "precision": self.precision,
            "compile": self.compile,
            "device": self.device,
        }


def gaussian_proposal_std(text: str) -> float | None:
    """The std of a `gaussian:STD` proposal (refused unless finite and positive); None for a checkpoint."""
    if not text.startswith("gaussian:"):
        return None
    try:
        std = float(text.partition(":")[2])
    except ValueError:
        raise MbrlError(f"proposal {text!r}: expected gaussian:STD with a number") from None
    if not (np.isfinite(std) and std > 0):
        raise MbrlError(f"proposal {text!r}: needs a finite positive std")
    return std


def proposal_from_spec(text: str, spec: TaskSpec, device: str = "cpu") -> Any:
    """`gaussian:STD` -> a fixed zero-mean Gaussian; a path or `builtin:NAME` -> a proposal/policy checkpoint."""
    from mbrl_tools.policies.gaussian import FixedGaussianProposal

    std = gaussian_proposal_std(text)
    if std is not None:
        return FixedGaussianProposal(spec, std)
    from mbrl_tools.policies.bc_learner import load_proposal

    return load_proposal(text, spec, device)[0]


def model_from_spec(
    text: str,
    task: Task,
    reward: str,
    threads: int,
    precision: str = "fp32",
    compile: bool = False,
    device: str = "cpu",
) -> Any:
    """`ground-truth` -> the simulator; a path or `builtin:NAME` -> a learned dynamics checkpoint."""
    if text == "ground-truth":
        from mbrl_tools.models.simulator import SimulatorModel

        return SimulatorModel(task, reward=reward, threads=threads or None)
    from mbrl_tools.core.builtin import resolve
    from mbrl_tools.envs.registry import has_observation_task_reward
    from mbrl_tools.models.learned import LearnedModel

    text = resolve(text)  # builtin:NAME, a shipped checkpoint
    if not os.path.exists(text):
        raise MbrlError(f"model {text!r}: no such checkpoint (use ground-truth for the simulator)")
    # A learned model scores particles from predicted observations alone: the task reward
    # where observations determine it (walking), else the planner reward (GTTP).
    if reward == "task" and not has_observation_task_reward(task.spec):
        raise MbrlError(
            f"reward=task: the task reward of {task.spec.name} needs simulator state, which a "
            "learned model does not predict; use reward=planner (the observation-only planner reward)"
        )
    return LearnedModel(text, task.spec, device=device, precision=precision, compile=compile)


class PlannerPolicy:
    """Acts with a planner over a model, warm-started by a proposal."""

    def __init__(self, task: Task, spec: PlannerSpec, threads: int = 0):
        self.task, self.spec = task, spec
        # the simulator steps on the CPU: only learned models (and their proposals) move
        self.device = torch.device(
            "cpu" if not spec.uses_model or spec.model == "ground-truth" else spec.device
        )
        self.proposal = proposal_from_spec(spec.proposal, task.spec, str(self.device))
        self.model = None
        if spec.uses_model:
            threads = spec.threads or threads  # the spec's, else the worker's share (0: all)
            self.model = model_from_spec(
                spec.model,
                task,
                spec.reward,
                threads,
                spec.precision,
                bool(spec.compile),
                str(self.device),
            )
        self.planner = make_planner(self.proposal, spec.config)
        self._plan_ms: list[float] = []
        self._nonfinite = 0
        self._fallbacks = 0

    def reset(self, env: Environment) -> None:
        self._plan_ms, self._nonfinite, self._fallbacks = [], 0, 0
        self.planner.reset()  # MPPI's warm start belongs to one episode

    @torch.no_grad()
    def act(
        self, env: Environment, observation: Observation, rng: np.random.Generator
    ) -> tuple[np.ndarray, float]:
        generator = torch.Generator(device=self.device).manual_seed(int(rng.integers(0, 2**62)))
        action, info = self.planner.act(self.model, env, observation, generator)
        self._plan_ms.append(float(info["plan_ms"]))
        self._nonfinite += int(info.get("nonfinite", 0))
        self._fallbacks += int(bool(info.get("fallback", False)))
        obs = {k: v[None] for k, v in as_tensor_observation(observation, self.device).items()}
        log_prob = self.proposal.log_prob(
            obs, torch.as_tensor(action, dtype=torch.float32, device=self.device)[None]
        )
        return action, float(log_prob[0])

    def episode_stats(self) -> dict[str, Any]:
        return {
            "planning_ms_per_action": float(np.mean(self._plan_ms)) if self._plan_ms else 0.0,
            "precision": getattr(self.model, "precision", "fp32"),
            "nonfinite_particles": self._nonfinite,
            "planner_fallbacks": self._fallbacks,
        }


def _gaussian(task: Task, args: str, threads: int) -> BehaviourPolicy:
    try:
        std = float(args)
    except ValueError:
        raise MbrlError(
            f"gaussian policy spec needs a number, as in gaussian:1.0 (got {args!r})"
        ) from None
    if not (np.isfinite(std) and std > 0):
        raise MbrlError(f"gaussian policy spec gaussian:{args}: needs a finite positive std")
    return GaussianNoisePolicy(task.spec, std)


def _uniform(task: Task, args: str, threads: int) -> BehaviourPolicy:
    if args:
        raise MbrlError(f"the uniform policy takes no argument (got uniform:{args})")
    return UniformPolicy(task.spec)


def _checkpoint(task: Task, args: str, threads: int) -> BehaviourPolicy:
    if not args:
        raise MbrlError(
            "checkpoint policy spec needs a path, as in checkpoint:checkpoints/proposal.pt"
        )
    from mbrl_tools.policies.bc_learner import load_proposal
    from mbrl_tools.policies.checkpoint_policy import CheckpointPolicy

    return CheckpointPolicy(task.spec, load_proposal(args, task.spec)[0])


def _run(task: Task, args: str, threads: int) -> BehaviourPolicy:
    if not args:
        raise MbrlError(
            "run policy spec needs a run directory or policy checkpoint, as in run:runs/ant-mpo"
        )
    from mbrl_tools.policies.checkpoint_policy import CheckpointPolicy
    from mbrl_tools.policies.files import load_gaussian

    return CheckpointPolicy(task.spec, load_gaussian(args, task.spec)[0], sample=False)


def _planner(task: Task, args: str, threads: int) -> BehaviourPolicy:
    return PlannerPolicy(task, PlannerSpec.parse(args), threads)


PolicyFactory = Callable[[Task, str, int], BehaviourPolicy]
POLICY_KINDS: dict[str, PolicyFactory] = {
    "gaussian": _gaussian,
    "uniform": _uniform,
    "checkpoint": _checkpoint,
    "run": _run,
    "planner": _planner,
}


def policy_from_spec(policy_spec: str, task: Task, threads: int = 0) -> BehaviourPolicy:
    """The behaviour policy a spec string names, for `task`; `threads`: the worker's share of cores."""
    kind, _, args = policy_spec.partition(":")
    factory = POLICY_KINDS.get(kind)
    if factory is None:
        raise MbrlError(
            f"unknown policy spec {policy_spec!r}; known kinds: "
            f"{', '.join(k + ':...' if k != 'uniform' else k for k in sorted(POLICY_KINDS))}"
        )
    return factory(task, args, threads)


def policy_spec_help() -> str:
    """The spec grammar in one paragraph, for a command's --policy help: the policy kinds, the
    registered planners and every key of a planner spec (from the registry)."""
    return (
        "Behaviour policy spec: gaussian:STD (zero-mean, clipped to the action bounds), uniform, checkpoint:PATH "
        "(samples a proposal), run:DIR|POLICY.pt (the amortized policy's mean), or "
        f"planner:NAME[,KEY=VALUE...] with NAME one of {', '.join(registry.names())} and KEY one of "
        f"{', '.join(_KNOWN)} (the planner parameters as in `mbrl plan-eval --help`)."
    )


def validate_policy_spec(policy_spec: str, task: Task) -> None:
    """Fail early (in the parent process) on a spec that cannot be built."""
    policy_from_spec(policy_spec, task)
