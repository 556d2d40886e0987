"""`FinetuneConfig`: every option of a finetune run, and `validate`, its one-line refusals before any work."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.learner import PRECISIONS
from mbrl_tools.agents.variants import VARIANTS
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.envs.registry import default_steps_per_update, default_value_bootstrap
from mbrl_tools.planners import registry
from mbrl_tools.runners.backend import Backend

_MPO_DEFAULTS = MPOConfig()


@dataclass(frozen=True)
class FinetuneConfig:
    """Every option of a run. None means 'derive it' (see `resolved`)."""

    task: str
    variant: str = "mpo"
    steps: int = 1_000_000  # env steps to run to (counting steps before a resume)
    seed: int = 0
    episode_steps: int | None = None  # task default when None
    task_config: dict[str, Any] = field(default_factory=dict)
    epsilon: float = _MPO_DEFAULTS.epsilon
    epsilon_mean: float = _MPO_DEFAULTS.epsilon_mean
    epsilon_std: float = _MPO_DEFAULTS.epsilon_std
    bc_weight: float | None = None  # the variant's β when None
    batch_size: int = 256
    sequence_length: int = 10
    steps_per_update: int | None = None  # 16 on GTTP tasks, else 8
    replay_size: int = 1_000_000
    min_replay: int = 1000
    eval_every: int = 10_000
    eval_episodes: int = 5
    snapshot_every: int = 0  # env steps between snapshots (a multiple of eval_every; 0: none)
    metrics_every: int = 100
    checkpoint_every: float = (
        60.0  # seconds between agent.pt writes (0: every episode); also at evals and the end
    )
    precision: str = "fp32"
    critic_hidden: tuple[int, ...] = _MPO_DEFAULTS.critic_hidden
    policy_hidden: tuple[int, ...] | None = None  # MPOConfig's, or the --policy checkpoint's
    actors: int = 1
    policy: str | None = None  # a policy checkpoint to start from
    device: str = "cpu"  # the learner's (--device / --learner-device)
    compile: bool = (
        False  # target critic and MPC planning step under torch.compile (may change on --resume)
    )
    ray: str | None = (
        None  # None: local actor processes; else a Ray address (runners/ray_backend.py)
    )
    actor_cpus: float | None = None  # Ray: CPUs per actor (None: 1)
    mpo: dict[str, Any] = field(default_factory=dict)  # other MPOConfig fields (--mpo KEY=VALUE)
    # MPC variants (agents/mpc): None means the variant's / task's default
    p_plan: float | None = None
    planner: str = registry.DEFAULT_PLANNER  # the actor's planner (the paper's SMC by default)
    planner_samples: int = 250
    planner_horizon: int = 10
    planner_temperature: float | None = None
    value_bootstrap: bool | None = (
        None  # None: the paper's per task (on for walking, off on GTTP, App. E.2)
    )
    model: str | None = None  # a pre-trained dynamics checkpoint to start from
    freeze_model: bool = False
    model_hidden: tuple[int, ...] = (256, 256)
    model_lr: float = 1e-4  # the paper's Adam learning rate for the model
    model_eval_every: int = 1000  # learner steps between open-loop model errors
    model_eval_data: str | None = (
        None  # an HDF5 log of the task: a fixed held-out set for those errors
    )
    train_proposal: bool = False
    proposal: str | None = None  # a pre-trained task-agnostic proposal mixed into the actor's
    proposal_weight: str | None = (
        None  # "W" or "linear:START,END,STEPS"; 0.5 with --proposal, else 0
    )

    # options that may change on --resume (they do not change what the run computes,
    # except actors, whose runs are not reproducible anyway)
    RESUMABLE = ("steps", "actors", "device", "compile", "ray", "actor_cpus", "checkpoint_every")
    # options that name a file: a --resume may name it by another path (same file or content)
    FILE_OPTIONS = ("policy", "model", "model_eval_data", "proposal")

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        for key in ("critic_hidden", "policy_hidden", "model_hidden"):
            out[key] = list(out[key]) if out[key] is not None else None
        return out

    def resolved(self, policy_hidden: tuple[int, ...] | None = None) -> "FinetuneConfig":
        """Defaults filled in; `policy_hidden` is the --policy checkpoint's when there is one."""
        variant = VARIANTS[self.variant]
        return replace(
            self,
            bc_weight=variant.bc_weight if self.bc_weight is None else self.bc_weight,
            steps_per_update=self.steps_per_update or default_steps_per_update(self.task),
            policy_hidden=tuple(self.policy_hidden or policy_hidden or _MPO_DEFAULTS.policy_hidden),
            critic_hidden=tuple(self.critic_hidden),
            p_plan=variant.p_plan if self.p_plan is None else float(self.p_plan),
            planner_temperature=(
                float(self.planner_temperature)
                if self.planner_temperature is not None
                else registry.default_temperature(self.planner, self.task)
            ),
            model_hidden=tuple(self.model_hidden),
            value_bootstrap=(
                bool(self.value_bootstrap)
                if self.value_bootstrap is not None
                else variant.mpc and default_value_bootstrap(self.task)
            ),
            proposal_weight=(
                self.proposal_weight
                if self.proposal_weight is not None
                else ("0.5" if self.proposal is not None else "0")
            ),
        )

    def mpo_config(self) -> MPOConfig:
        """The learner's MPOConfig (validated there); a config not yet `resolved` gets the
        variant's β and MPOConfig's policy sizes where it names none."""
        variant = VARIANTS[self.variant]
        bc_weight = variant.bc_weight if self.bc_weight is None else self.bc_weight
        return MPOConfig(
            **self.mpo,
            epsilon=self.epsilon,
            epsilon_mean=self.epsilon_mean,
            epsilon_std=self.epsilon_std,
            alpha=variant.alpha,
            bc_weight=float(bc_weight),
            policy_hidden=self.policy_hidden or _MPO_DEFAULTS.policy_hidden,
            critic_hidden=self.critic_hidden,
            seed=self.seed,
        )

    def full_task_config(self) -> dict[str, Any]:
        config = dict(self.task_config)
        if self.episode_steps is not None:
            config["episode_steps"] = self.episode_steps
        return config


def validate(config: FinetuneConfig) -> None:
    """Refuse bad options with one line each, before any work."""
    if config.variant not in VARIANTS:
        raise MbrlError(f"unknown variant {config.variant!r}; known: {', '.join(VARIANTS)}")
    variant = VARIANTS[config.variant]
    if variant.needs:
        raise MbrlError(
            f"variant {config.variant} (p_plan {variant.p_plan}) needs {variant.needs}; "
            f"available now: {', '.join(k for k, v in VARIANTS.items() if not v.needs)}"
        )
    for f in fields(config):
        value = getattr(config, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise MbrlError(f"--{f.name.replace('_', '-')} must be a finite number, got {value}")
    positive = (
        "steps",
        "batch_size",
        "replay_size",
        "eval_every",
        "eval_episodes",
        "metrics_every",
        "actors",
    )
    for name in positive:
        if getattr(config, name) < 1:
            raise MbrlError(
                f"--{name.replace('_', '-')} must be at least 1, got {getattr(config, name)}"
            )
    if config.episode_steps is not None and config.episode_steps < 1:
        raise MbrlError(f"--episode-steps must be at least 1, got {config.episode_steps}")
    if config.steps_per_update is not None and config.steps_per_update < 1:
        raise MbrlError(f"--steps-per-update must be at least 1, got {config.steps_per_update}")
    if config.sequence_length < 2:
        raise MbrlError(f"--sequence-length must be at least 2, got {config.sequence_length}")
    if config.checkpoint_every < 0:
        raise MbrlError(f"--checkpoint-every must be >= 0 seconds, got {config.checkpoint_every}")
    if config.min_replay < 0:
        raise MbrlError(f"--min-replay must be >= 0, got {config.min_replay}")
    if config.snapshot_every < 0 or (
        config.snapshot_every and config.snapshot_every % config.eval_every
    ):
        raise MbrlError(
            f"--snapshot-every must be 0 or a positive multiple of --eval-every ({config.eval_every}): "
            f"snapshots are taken at evaluations; got {config.snapshot_every}"
        )
    if config.seed < 0:
        raise MbrlError(f"--seed must be >= 0, got {config.seed}")
    if config.min_replay > config.replay_size:
        raise MbrlError(
            f"--min-replay {config.min_replay} exceeds --replay-size {config.replay_size}"
        )
    if config.bc_weight is not None and config.bc_weight > 0 and variant.bc_weight == 0:
        raise MbrlError(
            f"variant {config.variant} has no BC term (β = 0); use --variant "
            f"{config.variant}-bc to set --bc-weight"
        )
    if config.precision not in PRECISIONS:
        raise MbrlError(f"--precision must be {' or '.join(PRECISIONS)}, got {config.precision!r}")
    own = {
        "epsilon",
        "epsilon_mean",
        "epsilon_std",
        "bc_weight",
        "policy_hidden",
        "critic_hidden",
        "seed",
        "alpha",
    }
    known = {f.name for f in fields(MPOConfig)}
    for key, value in config.mpo.items():
        if key in own:
            raise MbrlError(
                f"--mpo {key}=...: set it with its own option (--{key.replace('_', '-')}, --variant "
                f"or --seed)"
            )
        if key not in known:
            raise MbrlError(
                f"--mpo {key}=...: not an MPO config field; known: {', '.join(sorted(known - own))}"
            )
    _check_mpo_config(config)
    if not config.model_hidden or min(config.model_hidden) < 1:
        raise MbrlError(
            f"--model-hidden needs positive layer sizes, got {list(config.model_hidden)}"
        )
    Backend(ray=config.ray, actor_cpus=config.actor_cpus)  # --ray ADDRESS, --actor-cpus
    from mbrl_tools.agents.mpc.builder import validate_mpc_options

    validate_mpc_options(config, variant)


# the options that set an MPOConfig field of the same name (the rest come from --mpo KEY=VALUE)
_OWN_MPO_OPTIONS = (
    "epsilon",
    "epsilon_mean",
    "epsilon_std",
    "bc_weight",
    "policy_hidden",
    "critic_hidden",
)


def _check_mpo_config(config: FinetuneConfig) -> None:
    """MPOConfig's own checks (agents/mpo/config.py, the one place they are written), its
    refusals naming the option that set the field (`--epsilon must be positive, got 0.0`)."""
    try:
        config.mpo_config()
    except MbrlError as exc:
        text = str(exc)
        for name in _OWN_MPO_OPTIONS:
            prefix = f"MPO config: {name} "
            if text.startswith(prefix):
                raise MbrlError(f"--{name.replace('_', '-')} {text[len(prefix) :]}") from None
        raise
