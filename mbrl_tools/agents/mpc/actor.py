"""The MPC actor of Alg. 1: per step, the planner's action with probability p_plan, else π's.

`MPCActor(task, policy_hidden, seed, task_config, settings)` is the MPO agent's `Actor`
(`agents/mpo/actor.py`: its own environment, episode seeds, the evaluation of π's mean)
acting with another behaviour policy, and holds its own copies of everything the learner publishes (`MPCLearner.published()`): the
(target) policy π_θ, the dynamics model m_φ, optionally the (target) critic Q_ψ and the
task-agnostic proposal ρ_ω with its mixture weight w. Each episode loads them first, so
planning and acting use the latest published weights. The planner is the ordinary
`SMCPlanner` over a `LearnedModel` wrapping the actor's model copy (one batched model
call per horizon step, the task's observation reward), proposing from
`MixtureProposal(π, ρ, w)`; with `value_bootstrap` it scores advantages
r + γV(s') − V(s) with V(s) = mean of Q(s, a_i) over 10 actions a_i ~ π(·|s).
`MPCSettings.planner` may name any registered planner that plans through a model instead
(`finetune --planner`: CEM, MPPI, random shooting; the same model, proposal and value
function: their terminal value). MPPI's warm start
is reset at each episode and shifted by one step per planning call, whichever steps π
took in between.

At each step x ~ U[0, 1] (the episode's numpy generator): x < p_plan and a model exists ->
plan (torch generator seeded from the same numpy generator); otherwise sample the
proposal mixture (for w = 0: a ~ π, exactly the MPO actor). Until the learner has
fitted its first model (from-scratch runs: before learning starts) every step is a π
step. Per episode, `info` holds the per-step sources ("action_sources": "0"/"1" per step,
1 = planner) and the MPC metrics (planner share, ms per plan, SMC's ESS, non-finite
particles, fallbacks).

The behaviour log-prob (what Retrace's c = λ min(1, π/μ) divides by). The true behaviour
density is the mixture (1-p) π_b(a) + p q(a), and the planner's q has no closed form. We
store the density of the component that acted, conditional on the recorded source:
  - proposal step: log π_b(a), the exact density it was sampled from (π_b = the mixture
    w ρ + (1-w) π_θ, = π_θ when w = 0);
  - planner step: log π_b(a) + log S, an upper bound of log q(a): SMC returns the first
    action of one of S particles whose first actions were drawn i.i.d. from π_b at the
    real state s_t (resampling only chooses among them), so q(a) ≤ S π_b(a) for any
    resampling weights.
Both give c ≤ π/(component density); averaged over the source given the action,
E[c | a] ≤ λ π(a)/μ(a), Retrace's condition for a safe (contracting) operator, so the
weights stay in [0, λ] and never over-trust a planner action. In practice planner steps
get c ≈ λ/S · π/π_b (near zero for S = 250): the trace is cut at planner actions and the
target bootstraps from V there, while proposal steps keep their ordinary traces. (The
log-densities are of the executed, clipped action, as for the MPO actor.) A planner
fallback (every particle non-finite: the proposal's mean, a point mass) stores
`FALLBACK_LOG_PROB` (1e6, finite so logs stay checkable), which cuts the trace (c = 0).
So does every CEM or MPPI action: theirs is the first action of an optimised mean
(a point mass given the samples), whose density has no bound like SMC's S π_b(a).
Which planners have the bound is their registry entry's `samples_first_action` (SMC,
and random shooting, whose action is also one of S first actions drawn from π_b).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from mbrl_tools.agents.mpo.actor import Actor
from mbrl_tools.agents.mpo.networks import DistributionalCritic, flat_observation
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.base import Environment, Observation
from mbrl_tools.models.learned import LearnedModel
from mbrl_tools.models.loading import build_model
from mbrl_tools.planners import make_planner, registry
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.policies.gaussian import GaussianPolicy, gaussian_log_prob
from mbrl_tools.agents.mpc.model_learning import placeholder_normalizer
from mbrl_tools.models.structure import ObsLayout

VALUE_SAMPLES = 10  # the paper's V(s): mean Q over 10 policy actions
FALLBACK_LOG_PROB = 1e6  # "log μ = +∞" for a deterministic fallback action, kept finite


@dataclass(frozen=True)
class MPCSettings:
    """What the actor needs besides the published weights (picklable)."""

    p_plan: float = 0.5
    planner: PlannerConfig = field(
        default_factory=lambda: PlannerConfig(registry.DEFAULT_PLANNER, samples=250, horizon=10)
    )
    value_bootstrap: bool = False
    critic_hidden: tuple[int, ...] = (512, 512, 256)
    proposal_hidden: tuple[int, ...] | None = (
        None  # the task-agnostic proposal's, when there is one
    )
    # the planner's rollouts: fp32, or bf16 (LearnedModel's fused step; SMC then also samples the
    # proposal in bf16 inside it, planners/fused.py: actions within ~0.01 of fp32's on the shipped
    # checkpoints. The planner step's stored log-prob, log π(a) + log S, is computed in fp32: a bound
    # that was already approximate, now for a proposal evaluated at bf16 precision.)
    precision: str = "fp32"
    # the planner's learned-model step under torch.compile (`LearnedModel(compile=True)`: the
    # compiled fused step on walking models, `CompiledModelStep` on GTTP's); `finetune --compile`
    compile: bool = False


class MixtureProposal:
    """w ρ(a|proprio) + (1 - w) π(a|o), batched; w = 0 or no ρ: π alone."""

    def __init__(
        self, policy: GaussianPolicy, proposal: GaussianPolicy | None = None, weight: float = 0.0
    ):
        self.policy, self.proposal, self.weight = policy, proposal, float(weight)

    @property
    def mixes(self) -> bool:
        return self.proposal is not None and self.weight > 0.0

    def sample(
        self, observation: dict[str, torch.Tensor], generator: torch.Generator
    ) -> torch.Tensor:
        a = self.policy.sample(observation, generator)
        if not self.mixes:
            return a
        b = self.proposal.sample(observation, generator)
        pick = torch.rand(a.shape[:-1], generator=generator, device=a.device) < self.weight
        return torch.where(pick[..., None], b, a)

    def single_gaussian(self) -> GaussianPolicy | None:
        """π when the mixture does not mix (`sample` is then π's own draw), else None:
        planners fuse a single Gaussian's sampling into their model step."""
        return None if self.mixes else self.policy

    def mean(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        m = self.policy.mean(observation)
        return (
            m
            if not self.mixes
            else self.weight * self.proposal.mean(observation) + (1 - self.weight) * m
        )

    def log_prob(self, observation: dict[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
        lp = self.policy.log_prob(observation, actions)
        if not self.mixes:
            return lp
        if self.weight >= 1.0:
            return self.proposal.log_prob(observation, actions)
        lr = self.proposal.log_prob(observation, actions)
        return torch.logaddexp(lp + math.log1p(-self.weight), lr + math.log(self.weight))


class CriticValue:
    """V(s) = mean_i Q(s, a_i), a_i ~ π(·|s), i = 1..10 (a `ValueFunction`; the critic values
    each a_i clipped to the action bounds, as executed).

    SMC calls it once per horizon step on all S particles (S x 10 critic forwards): with
    the value bootstrap it was 59 % of an eager fp32 planning call. `compile=True`
    (`finetune --compile`) runs everything after the noise draw under torch.compile."""

    def __init__(
        self,
        spec: Any,
        critic: DistributionalCritic,
        policy: GaussianPolicy,
        samples: int = VALUE_SAMPLES,
        compile: bool = False,
    ):
        self.spec, self.critic, self.policy, self.samples = spec, critic, policy, samples
        self.generator = torch.Generator()
        self._values = self._values_core
        if compile:
            from mbrl_tools.models.fused_step import compile_with_fallback

            self._values = compile_with_fallback(
                self._values_core, None, "the eager value function"
            )

    @torch.no_grad()
    def __call__(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        batch = next(iter(observation.values())).shape[:1]
        noise = torch.randn((self.samples, *batch, self.spec.action_size), generator=self.generator)
        return self._values(observation, noise)

    def _values_core(
        self, observation: dict[str, torch.Tensor], noise: torch.Tensor
    ) -> torch.Tensor:
        mean, std = self.policy(observation)
        q = self.critic.mean(
            self.critic(flat_observation(self.spec, observation, 1), mean + std * noise)
        )
        return q.mean(0)


class _Behaviour:
    """The per-step mixture of planner and proposal (the behaviour-policy interface)."""

    def __init__(self, actor: "MPCActor"):
        self.actor = actor
        self.reset(None)

    def reset(self, env: Environment | None) -> None:
        self.actor.planner.reset()  # MPPI's warm start belongs to one episode
        self.sources: list[str] = []
        self.plan_ms: list[float] = []
        self.ess: list[float] = []
        self.nonfinite = 0
        self.fallbacks = 0
        self.start = time.perf_counter()  # the episode's first step is next

    @torch.no_grad()
    def act(
        self, env: Environment, observation: Observation, rng: np.random.Generator
    ) -> tuple[np.ndarray, float]:
        a = self.actor
        x = rng.uniform()
        obs = {
            g: torch.as_tensor(np.asarray(observation[g]), dtype=torch.float32)[None]
            for g in a.groups
        }
        if a.model is not None and x < a.settings.p_plan:
            generator = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
            if a.value is not None:
                a.value.generator.manual_seed(int(rng.integers(0, 2**62)))
            action, info = a.planner.act(a.model, env, observation, generator)
            self.plan_ms.append(float(info["plan_ms"]))
            self.ess.append(float(info.get("ess_mean", float("nan"))))
            self.nonfinite += int(info.get("nonfinite", 0))
            self.fallbacks += int(bool(info.get("fallback", False)))
            log_prob = float(
                a.proposal.log_prob(obs, torch.as_tensor(action, dtype=torch.float32)[None])[0]
            )
            self.sources.append("1")
            if info.get("fallback", False) or not a.samples_first_action:
                return (
                    action,
                    FALLBACK_LOG_PROB,
                )  # a point mass, or a density with no bound: cut the trace
            return action, log_prob + math.log(a.settings.planner.samples)
        self.sources.append("0")
        mean, std = a.policy(obs)
        if a.proposal.mixes and rng.uniform() < a.proposal.weight:
            mean, std = a.task_proposal(obs)
        mean, std = mean[0].double().numpy(), std[0].double().numpy()
        action = np.clip(mean + std * rng.normal(size=mean.shape), a.low, a.high)
        if not a.proposal.mixes:
            log_prob = float(
                gaussian_log_prob(
                    torch.from_numpy(mean), torch.from_numpy(std), torch.from_numpy(action)
                )
            )
        else:
            log_prob = float(
                a.proposal.log_prob(obs, torch.as_tensor(action, dtype=torch.float32)[None])[0]
            )
        return action, log_prob

    def episode_stats(self) -> dict[str, Any]:
        n = len(self.sources)
        plans = len(self.plan_ms)
        actor_ms = (time.perf_counter() - self.start) * 1e3 / max(n, 1)
        return {
            "action_sources": "".join(self.sources),
            "planner_share": plans / n if n else 0.0,
            "planner_steps": plans,
            "plan_ms": float(np.mean(self.plan_ms)) if plans else float("nan"),
            "ess_mean": float(np.nanmean(self.ess))
            if plans and np.isfinite(self.ess).any()
            else float("nan"),
            "nonfinite_particles": self.nonfinite,
            "planner_fallbacks": self.fallbacks,
            "proposal_weight": self.actor.proposal.weight
            if self.actor.proposal.proposal is not None
            else 0.0,
            "actor_ms_per_step": actor_ms,
        }


class MPCActor(Actor):
    """The MPO `Actor` (its environment, policy copy, seeds and evaluation of π's mean) whose
    episodes act with the per-step mixture of planner and proposal, and which holds copies of
    the model, critic and proposal the learner publishes."""

    def __init__(
        self,
        task: str,
        policy_hidden: Sequence[int],
        seed: int,
        task_config: Mapping[str, Any] | None = None,
        settings: MPCSettings = MPCSettings(),
    ):
        super().__init__(task, policy_hidden, seed, task_config)
        self.settings = settings
        self.groups = [g.name for g in self.spec.observation_groups]
        self.layout = ObsLayout.from_spec(self.spec)
        self.low, self.high = (
            np.asarray(self.spec.action_minimum),
            np.asarray(self.spec.action_maximum),
        )
        self.task_proposal: GaussianPolicy | None = None
        if settings.proposal_hidden is not None:
            self.task_proposal = GaussianPolicy.proposal(self.spec, settings.proposal_hidden).eval()
        self.proposal = MixtureProposal(self.policy, self.task_proposal, 0.0)
        self.critic: DistributionalCritic | None = None
        self.value: CriticValue | None = None
        self.net: torch.nn.Module | None = None
        self.model: LearnedModel | None = None
        self._architecture: dict[str, Any] | None = None
        self.planner = make_planner(
            self.proposal, settings.planner
        )  # SMC unless --planner names another
        self.samples_first_action = registry.entry(settings.planner.planner).samples_first_action
        self._sampler = _Behaviour(
            self
        )  # the episodes' behaviour policy (`Actor.run_episode` acts with it)

    def __reduce__(self):
        return (
            MPCActor,
            (self.task_name, self.policy_hidden, self.seed, self.task_config, self.settings),
        )

    # ------------------------------------------------------------------ weights

    def load_weights(self, weights: Mapping[str, Any] | None) -> None:
        """Load `MPCLearner.published()` (or a plain policy state dict); None keeps the current ones."""
        if weights is None:
            return
        if "policy" not in weights:  # a bare policy state dict
            weights = {"policy": weights}
        _load(self.policy, weights["policy"], "policy")
        model = weights.get("model")
        if model is not None:
            arch = dict(weights["model_architecture"])
            if self.net is None or arch != self._architecture:
                self.net = build_model(
                    self.spec, placeholder_normalizer(self.layout, self.spec.action_size), arch
                )
                self._architecture = arch
            _load(self.net, model, "model")
            self.model = LearnedModel(
                self.net,
                self.spec,
                precision=self.settings.precision,
                compile=self.settings.compile,
            )
        if self.settings.value_bootstrap and weights.get("critic") is not None:
            if self.critic is None:
                support = torch.as_tensor(weights["critic"]["support"], dtype=torch.float32)
                self.critic = DistributionalCritic(
                    self.spec, support, self.settings.critic_hidden
                ).eval()
                self.value = CriticValue(
                    self.spec, self.critic, self.policy, compile=self.settings.compile
                )
            _load(self.critic, weights["critic"], "critic")
        self.planner.value = self.value
        if self.task_proposal is not None and weights.get("proposal") is not None:
            _load(self.task_proposal, weights["proposal"], "task-agnostic proposal")
        self.proposal.weight = (
            float(weights.get("proposal_weight", 0.0)) if self.task_proposal is not None else 0.0
        )

    # ------------------------------------------------------------------ episodes
    # `run_episode(weights, index)` (planner with probability p_plan, else the proposal: `_Behaviour`)
    # and `evaluate(weights, episodes, seed)` (π's mean, no planning) are the `Actor`'s.


def _load(module: torch.nn.Module, state: Mapping[str, Any], what: str) -> None:
    """Load published weights (any device / float dtype) into an actor copy; refuse ones that do not fit."""
    state = {
        k: (
            torch.as_tensor(v).detach().to("cpu", torch.float32)
            if torch.as_tensor(v).is_floating_point()
            else torch.as_tensor(v).detach().cpu()
        )
        for k, v in state.items()
    }
    try:
        missing, unexpected = module.load_state_dict(state, strict=False)
    except RuntimeError as exc:
        raise MbrlError(
            f"published {what} weights do not fit the actor's copy: {str(exc).splitlines()[0]}"
        ) from None
    params = {name for name, _ in module.named_parameters()}
    if unexpected or params & set(missing):
        raise MbrlError(
            f"published {what} weights do not fit the actor's copy: missing "
            f"{sorted(params & set(missing))[:3]}, unexpected {sorted(unexpected)[:3]}"
        )
