"""`mbrl finetune`: learn a policy with MPO(+BC) from actor data (paper section 4, Alg. 1).

The MPC variants (mpc-mpo, mpc-mpo-bc; `agents/mpc`) also learn a dynamics model (and
optionally a task-agnostic proposal) from the same replay, and their actor plans with
SMC over the published model with probability p_plan; `agents/mpc/parts.py` builds their
learner and actor and measures the model ("model" metric records).

One run lives in one directory:

    run.json        what was run: task, variant, seed, the full config, parents (with sha256),
                    code and package versions (artifacts.make_metadata); resumes appended
    agent.pt        resume state at an episode boundary, written atomically (temp file +
                    os.replace) at the first episode boundary at least checkpoint_every
                    seconds after the last one, at every evaluation and at the end:
                    learner.state_dict() (networks, optimisers, duals, torch RNG),
                    the replay's numpy RNG, counters, the order and lengths of the episodes
                    it has seen, the metrics line count and partial metric sums
    episodes.h5     every finished actor episode, in the log schema of `mbrl collect`
                    (so a run's data feeds train-model / train-proposal / data info)
    metrics.jsonl   one JSON object per line: "episode" (each finished episode), "eval"
                    (policy mean on fresh episodes, with the policy's std mean / min and
                    entropy at the last learner step), "learner" (means over the last
                    --metrics-every learner steps of every statistic learner.step returns);
                    non-finite numbers are null
    policy.pt       the actors' current policy as a `proposal` checkpoint (what
                    `plan-eval --proposal` and `collect --policy checkpoint:` load),
                    rewritten at every evaluation
    proposal.pt     (--train-proposal) the task-agnostic proposal, a `proposal` checkpoint,
                    rewritten at every evaluation
    model.pt        (mpc-* with planning) the learner's dynamics model, a `dynamics-model`
                    checkpoint (plan-eval --model, model-eval, transfer --model), rewritten
                    at every evaluation after the first learner step

The loop (one in-process actor, the default): run an episode with the latest published
weights -> append it to episodes.h5 and the replay -> run learner steps until
learner_steps == env_steps // steps_per_update (once min_replay transitions were seen)
-> write metrics -> evaluate the policy mean every eval_every env steps -> checkpoint
when one is due (checkpoint_every seconds; every evaluation; the end).
Everything is a function of the seed and the options (episode i's seeds derive from
(seed, i), the replay and learner own their generators), so a run is reproducible and a
`--resume` after a kill continues it bit-for-bit from its last checkpoint: episodes and
metric lines written after the checkpoint are dropped, the replay is refilled from
episodes.h5, and the dropped episodes run again, the same bits (a kill loses at most
checkpoint_every seconds of work plus the episode in flight, never data's consistency).
Where the checkpoints fall (a matter of wall time) never changes what the run computes.

With `actors >= 2`, that many actors run episodes with the latest published weights
(versioned: the learner's step count; each episode records the version it used) and
send them back; the rate limiter holds across them (an actor gets its next episode only
while the limit allows). Which weights an episode gets then depends on timing: such runs
are not reproducible. The actors are local processes, or Ray actors with `ray=ADDRESS`
(runners/backend.py, runners/ray_backend.py): the weights go through Ray's object store
once per version and an actor fetches them only when its version changed; an actor
whose process dies is restarted by Ray and its episode in flight runs again (a "fault"
line in metrics.jsonl). With `ray` and one actor, that actor runs remotely and the run is
the same as in-process. A killed learner leaves a run that `resume` continues, on either
backend.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mbrl_tools.agents.learner import Learner
from mbrl_tools.agents.mpo.parts import MPOParts
from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.core.artifacts import load_checkpoint, make_metadata, parent_record, save_checkpoint, state_mismatch
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogFile, LogWriter
from mbrl_tools.data.replay import RateLimiter, Replay, retained_suffix
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.outputs import json_safe
from mbrl_tools.core.precision import bf16_warning
from mbrl_tools.envs.registry import default_planner_temperature, default_steps_per_update, default_value_bootstrap
from mbrl_tools.runners.backend import Backend
from mbrl_tools.runners.episode import cached_task
from mbrl_tools.runs.directory import RunDirectory
from mbrl_tools.runs.metrics import read_metrics  # noqa: F401 - the reader of a run's metrics.jsonl, for callers

RUN_KIND = "run"
AGENT_KIND = "agent"
# Eval records carry these of the last learner step (the online policy on its batch), so
# that the std's course is read beside the returns it explains.
SPREAD_KEYS = ("policy_std_mean", "policy_std_min", "policy_entropy")
POLICY_KIND = "proposal"  # what load_proposal (plan-eval --proposal, collect checkpoint:) accepts
FILES = ("run.json", "agent.pt", "episodes.h5", "metrics.jsonl", "policy.pt")
# What a run directory may hold besides FILES: what --force deletes (anything else there is
# not the run's, and --force refuses to delete it)
RUN_EXTRAS = ("proposal.pt", "model.pt", "snapshots")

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
    checkpoint_every: float = 60.0  # seconds between agent.pt writes (0: every episode); also at evals and the end
    precision: str = "fp32"
    critic_hidden: tuple[int, ...] = _MPO_DEFAULTS.critic_hidden
    policy_hidden: tuple[int, ...] | None = None  # MPOConfig's, or the --policy checkpoint's
    actors: int = 1
    policy: str | None = None  # a policy checkpoint to start from
    device: str = "cpu"  # the learner's (--device / --learner-device)
    compile: bool = False  # target critic and MPC planning step under torch.compile (may change on --resume)
    ray: str | None = None  # None: local actor processes; else a Ray address (runners/ray_backend.py)
    actor_cpus: float | None = None  # Ray: CPUs per actor (None: 1)
    mpo: dict[str, Any] = field(default_factory=dict)  # other MPOConfig fields (--mpo KEY=VALUE)
    # MPC variants (agents/mpc): None means the variant's / task's default
    p_plan: float | None = None
    planner: str = "smc"  # the actor's planner: smc (the paper's), cem or mppi
    planner_samples: int = 250
    planner_horizon: int = 10
    planner_temperature: float | None = None
    value_bootstrap: bool | None = None  # None: the paper's per task (on for walking, off on GTTP, App. E.2)
    model: str | None = None  # a pre-trained dynamics checkpoint to start from
    freeze_model: bool = False
    model_hidden: tuple[int, ...] = (256, 256)
    model_lr: float = 1e-4  # the paper's Adam learning rate for the model
    model_eval_every: int = 1000  # learner steps between open-loop model errors
    model_eval_data: str | None = None  # an HDF5 log of the task: a fixed held-out set for those errors
    train_proposal: bool = False
    proposal: str | None = None  # a pre-trained task-agnostic proposal mixed into the actor's
    proposal_weight: str | None = None  # "W" or "linear:START,END,STEPS"; 0.5 with --proposal, else 0

    # options that may change on --resume (they do not change what the run computes,
    # except actors, whose runs are not reproducible anyway)
    RESUMABLE = ("steps", "actors", "device", "compile", "ray", "actor_cpus", "checkpoint_every")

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
            planner_temperature=(float(self.planner_temperature) if self.planner_temperature is not None else
                                 default_planner_temperature(self.task) if self.planner == "smc" else None),
            model_hidden=tuple(self.model_hidden),
            value_bootstrap=(bool(self.value_bootstrap) if self.value_bootstrap is not None
                             else variant.mpc and default_value_bootstrap(self.task)),
            proposal_weight=(self.proposal_weight if self.proposal_weight is not None
                             else ("0.5" if self.proposal is not None else "0")),
        )

    def mpo_config(self) -> MPOConfig:
        variant = VARIANTS[self.variant]
        return MPOConfig(**self.mpo, epsilon=self.epsilon, epsilon_mean=self.epsilon_mean,
                         epsilon_std=self.epsilon_std, alpha=variant.alpha, bc_weight=float(self.bc_weight),
                         policy_hidden=self.policy_hidden, critic_hidden=self.critic_hidden, seed=self.seed)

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
        raise MbrlError(f"variant {config.variant} (p_plan {variant.p_plan}) needs {variant.needs}; "
                        f"available now: {', '.join(k for k, v in VARIANTS.items() if not v.needs)}")
    for f in fields(config):
        value = getattr(config, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise MbrlError(f"--{f.name.replace('_', '-')} must be a finite number, got {value}")
    positive = ("steps", "batch_size", "replay_size", "eval_every", "eval_episodes", "metrics_every", "actors")
    for name in positive:
        if getattr(config, name) < 1:
            raise MbrlError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(config, name)}")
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
    if config.snapshot_every < 0 or (config.snapshot_every and config.snapshot_every % config.eval_every):
        raise MbrlError(f"--snapshot-every must be 0 or a positive multiple of --eval-every ({config.eval_every}): "
                        f"snapshots are taken at evaluations; got {config.snapshot_every}")
    if config.seed < 0:
        raise MbrlError(f"--seed must be >= 0, got {config.seed}")
    if config.min_replay > config.replay_size:
        raise MbrlError(f"--min-replay {config.min_replay} exceeds --replay-size {config.replay_size}")
    for name in ("epsilon", "epsilon_mean", "epsilon_std"):
        if not getattr(config, name) > 0:
            raise MbrlError(f"--{name.replace('_', '-')} must be positive, got {getattr(config, name)}")
    if config.bc_weight is not None:
        if config.bc_weight < 0:
            raise MbrlError(f"--bc-weight must be >= 0, got {config.bc_weight}")
        if variant.bc_weight == 0 and config.bc_weight != 0:
            raise MbrlError(f"variant {config.variant} has no BC term (β = 0); use --variant "
                            f"{config.variant}-bc to set --bc-weight")
    if config.precision not in ("fp32", "bf16"):
        raise MbrlError(f"--precision must be fp32 or bf16, got {config.precision!r}")
    own = {"epsilon", "epsilon_mean", "epsilon_std", "bc_weight", "policy_hidden", "critic_hidden", "seed", "alpha"}
    known = {f.name for f in fields(MPOConfig)}
    for key, value in config.mpo.items():
        if key in own:
            raise MbrlError(f"--mpo {key}=...: set it with its own option (--{key.replace('_', '-')}, --variant "
                            f"or --seed)")
        if key not in known:
            raise MbrlError(f"--mpo {key}=...: not an MPO config field; known: {', '.join(sorted(known - own))}")
    for name in ("critic_hidden", "policy_hidden", "model_hidden"):
        sizes = getattr(config, name)
        if sizes is not None and (not sizes or min(sizes) < 1):
            raise MbrlError(f"--{name.replace('_', '-')} needs positive layer sizes, got {list(sizes)}")
    Backend(ray=config.ray, actor_cpus=config.actor_cpus)  # --ray ADDRESS, --actor-cpus
    from mbrl_tools.agents.mpc.parts import validate_mpc_options

    validate_mpc_options(config, variant)


def load_start_policy(path: str | os.PathLike, spec: TaskSpec,
                      hidden: tuple[int, ...] | None) -> tuple[dict[str, Any], tuple[int, ...], dict[str, Any]]:
    """(weights, hidden sizes, parent record) of a --policy checkpoint that fits `spec`."""
    blob = load_checkpoint(path, POLICY_KIND)
    meta = blob["metadata"]
    trained = TaskSpec.from_json(meta["task_spec"])
    errors = spec.compatibility_errors(trained)
    if errors:
        raise MbrlError(f"{path}: policy of task {meta['task']!r} does not fit task {spec.name!r}: "
                        f"{'; '.join(errors)}")
    groups = [g.name for g in spec.observation_groups]
    if list(meta["policy"]["groups"]) != groups:
        raise MbrlError(f"{path}: is a policy over {meta['policy']['groups']}; finetune needs one over all "
                        f"observation groups of {spec.name} {groups} (a task-agnostic proposal does not fit)")
    trained_hidden = tuple(int(h) for h in meta["policy"]["hidden"])
    if hidden is not None and tuple(hidden) != trained_hidden:
        raise MbrlError(f"--policy-hidden {list(hidden)} differs from the --policy checkpoint's {list(trained_hidden)}")
    return blob["state"]["policy"], trained_hidden, parent_record(path, POLICY_KIND)


LearnerFactory = Callable[[TaskSpec, MPOConfig, str, str], Learner]
Callback = Callable[[str, dict[str, Any]], None]


def _eval_seed(seed: int, eval_count: int) -> int:
    """Seed of the eval_count-th evaluation: fresh episodes each time, disjoint from actor seeds."""
    return int(np.random.SeedSequence([seed, 0xE7A1, eval_count]).generate_state(1)[0] & 0x7FFFFFFF)


@dataclass
class RunResult:
    out: str
    env_steps: int
    learner_steps: int
    episodes: int
    last_eval: dict[str, Any] | None
    seconds: float


class FinetuneRun:
    """One run directory: setup (fresh or resumed), the loop, checkpoints."""

    def __init__(self, config: FinetuneConfig, out: str | os.PathLike | None = None, resume: bool = False,
                 learner_factory: LearnerFactory | None = None, callback: Callback | None = None,
                 extra_metadata: dict[str, Any] | None = None, prepared: tuple[str, ...] = (),
                 force: bool = False):
        """`extra_metadata`: more run.json keys (transfer's lineage); `prepared`: files a calling
        stage already wrote into a fresh `out` (transfer's adapted model), not a reason to refuse it;
        `force`: start an existing run over (its files deleted). The caller holds `out`'s OutputLock."""
        validate(config)
        self.extra_metadata, self.prepared, self.force = dict(extra_metadata or {}), tuple(prepared), force
        self.out = Path(out) if out is not None else default_out(config)
        self.callback = callback or (lambda kind, record: None)
        task = cached_task(config.task, config.full_task_config())  # unknown task / bad task option: refused here
        self.spec = task.spec
        if config.sequence_length > self.spec.episode_steps + 1:
            raise MbrlError(f"--sequence-length {config.sequence_length} is longer than an episode "
                            f"({self.spec.episode_steps} steps, {self.spec.episode_steps + 1} observations)")
        if config.replay_size < self.spec.episode_steps:
            raise MbrlError(f"--replay-size {config.replay_size} is smaller than one episode "
                            f"({self.spec.episode_steps} steps)")
        start_weights, parents, policy_hidden = None, [], None
        if config.policy is not None:
            start_weights, policy_hidden, parent = load_start_policy(config.policy, self.spec, config.policy_hidden)
            parents.append(parent)
        self.run_dir = RunDirectory(self.out, FILES, RUN_EXTRAS, self.prepared, checkpoint="agent.pt",
                                    log="episodes.h5", checkpoint_kind=AGENT_KIND)
        if resume and config.value_bootstrap is None:  # not given: the run's own (its default may have changed)
            config = replace(config, value_bootstrap=self.run_dir.recorded_option("value_bootstrap"))
        self.config = config.resolved(policy_hidden)
        variant = VARIANTS[self.config.variant]
        if variant.mpc:  # the model, planner and proposal parts (agents/mpc/parts)
            from mbrl_tools.agents.mpc.parts import MPCParts

            self.parts: MPOParts | Any = MPCParts(self.config, self.spec)
        else:
            self.parts = MPOParts(self.config, self.spec)
        parents = parents + self.parts.parents
        self.parents = parents
        mpo_config = self.config.mpo_config()  # validated by MPOConfig
        paths = {name: self.out / name for name in FILES}
        paths["proposal.pt"] = self.out / "proposal.pt"
        paths["model.pt"] = self.out / "model.pt"
        self.paths = paths
        blob = self.run_dir.check(resume, force, self.config.task, self.config.variant, self.config.to_json(),
                                  FinetuneConfig.RESUMABLE)
        # MPC actors plan on the CPU whatever the learner's --device: their bf16 is the CPU's
        device = "cpu" if variant.mpc else self.config.device
        if warning := bf16_warning(self.config.precision, device):
            self.callback("warning", {"message": warning})  # after the option and --out checks
        factory = learner_factory or self.parts.learner_factory()
        self.learner: Learner = factory(self.spec, mpo_config, self.config.device, self.config.precision)
        if self.config.compile:
            self.learner.enable_compile()
        if start_weights is not None and not blob:  # fresh (or restarted before its first checkpoint)
            self._load_start_weights(start_weights)
        self.limiter = RateLimiter(self.config.steps_per_update, self.config.min_replay,
                                   slack=self.config.steps_per_update)
        self.replay = Replay(self.config.replay_size, self.config.sequence_length, seed=self.config.seed)
        self.actor = self.parts.actor()
        self.next_model_eval = 0
        # counters (all in the checkpoint)
        self.env_steps = 0
        self.episodes = 0
        self.next_index = 0
        self.episode_order: list[int] = []
        self.episode_lengths: list[int] = []
        self.eval_count = 0
        self.last_snapshot = -1  # env steps // snapshot_every of the last snapshot
        self.last_spread: dict[str, float] = {}  # the policy's std and entropy at the last learner step
        self.next_eval = 0
        self.last_eval: dict[str, Any] | None = None
        self.sums: dict[str, float] = {}
        self.sum_count = 0
        self.wall_offset = 0.0
        self._started = time.perf_counter()
        self._last_checkpoint = self._started  # (the setup below writes one when the run starts fresh)
        self._rate_start = (0, 0, self._started)
        self._weights_cache: tuple[int, Any] | None = None
        self._metadata_cache: dict[str, dict[str, Any]] = {}
        if blob is None:
            self._start_fresh()
        else:
            self._restore(blob)

    # ------------------------------------------------------------------ setup

    def _run_metadata(self) -> dict[str, Any]:
        return make_metadata(RUN_KIND, self.config.task, self.spec.to_json(),
                             seeds={"seed": self.config.seed, "episodes": "SeedSequence([seed, index])",
                                    "evaluations": "SeedSequence([seed, 0xE7A1, eval_count])"},
                             parents=self.parents, variant=self.config.variant, seed=self.config.seed,
                             config=self.config.to_json(), mpo_config=self.config.mpo_config().to_json(),
                             p_plan=self.config.p_plan, files=list(FILES), **self.extra_metadata)

    def _load_start_weights(self, weights: dict[str, Any]) -> None:
        """Start policy (online and target) from a checkpoint's weights."""
        for module in (self.learner.policy, self.learner.target_policy):
            problem = state_mismatch(module.state_dict(), weights, "state/policy")
            if problem is not None:
                raise MbrlError(f"{self.config.policy}: its policy weights do not fit the run's policy network "
                                f"({problem}); is it a damaged or hand-edited checkpoint?")
            module.load_state_dict({k: v.to(next(module.parameters()).device) for k, v in weights.items()})

    def _log_metadata(self) -> dict[str, Any]:
        # a transfer run: its lineage (`transfer`) and the variant it stands for (MPO+BC runs as
        # mpc-mpo-bc with p_plan 0) travel with the log, for `mbrl data info`
        variant = (self.extra_metadata.get("transfer") or {}).get("variant") or self.config.variant
        return make_metadata("log", self.config.task, self.spec.to_json(),
                             seeds={"base_seed": self.config.seed, "derivation": "SeedSequence([seed, index])"},
                             parents=[{"path": str(self.paths["run.json"]), "kind": RUN_KIND}],
                             policy=f"mpo-actor:{variant}", finetune_run=str(self.out), **self.extra_metadata)

    def _start_fresh(self) -> None:
        # stale files: only when restarting a run killed before its first checkpoint
        self.metrics = self.run_dir.start(self._run_metadata(), self.force,
                                          stale=("episodes.h5", "agent.pt", "policy.pt", "proposal.pt"))
        self.writer = LogWriter(self.paths["episodes.h5"], self._log_metadata())
        self._maybe_eval()
        self._checkpoint()

    def _restore(self, blob: dict[str, Any]) -> None:
        if not blob:  # run.json but no checkpoint
            self._start_fresh()
            return
        state = blob["state"]
        try:
            self.learner.load_state_dict(state["learner"])
        except (MbrlError, RuntimeError, KeyError, TypeError, ValueError) as exc:
            problem = state_mismatch(self.learner.state_dict(), state.get("learner"), "state/learner")
            raise MbrlError(f"{self.paths['agent.pt']}: does not fit this run's learner: "
                            f"{problem or str(exc).splitlines()[0]}") from None
        c = state["counters"]
        self.env_steps, self.episodes, self.next_index = c["env_steps"], c["episodes"], c["next_index"]
        self.eval_count, self.next_eval, self.last_eval = c["eval_count"], c["next_eval"], c["last_eval"]
        self.wall_offset = c["wall_time"]
        self.next_model_eval = c.get("next_model_eval", 0)
        self.last_snapshot, self.last_spread = c.get("last_snapshot", -1), dict(c.get("last_spread", {}))
        self.episode_order, self.episode_lengths = list(state["episode_order"]), list(state["episode_lengths"])
        self.sums, self.sum_count = dict(state["metric_sums"]), int(state["metric_count"])
        self.replay.set_state(state["replay"])
        # the log: keep exactly the checkpoint's episodes
        self.writer = LogWriter(self.paths["episodes.h5"], self._log_metadata(), resume=True)
        extra = self.writer.completed_indices() - set(self.episode_order)
        missing = set(self.episode_order) - self.writer.completed_indices()
        if missing:
            raise MbrlError(f"{self.paths['episodes.h5']}: lacks episodes {sorted(missing)[:5]} the checkpoint has seen")
        self.writer.remove(extra)
        log = LogFile(self.paths["episodes.h5"]) if self.episode_order else None  # made with the first episode
        position = {index: p for p, index in enumerate(sorted(self.episode_order))}
        keep = retained_suffix(self.episode_lengths, self.config.replay_size)
        self.replay.fill(self._observed(log.episode(position[i]))
                         for i in self.episode_order[len(self.episode_order) - keep:])
        self.metrics = self.run_dir.resumed(int(state["metrics_lines"]), {
            "env_steps": self.env_steps, "learner_steps": self.learner.steps, "config": self.config.to_json()})

    def _observed(self, episode: Episode) -> Episode:
        self.learner.observe_episode(episode)
        return episode

    # ------------------------------------------------------------------ pieces of the loop

    def wall_time(self) -> float:
        return self.wall_offset + time.perf_counter() - self._started

    def weights(self) -> Any:
        """The published actor weights, recomputed only when the learner moved."""
        if self._weights_cache is None or self._weights_cache[0] != self.learner.steps:
            self._weights_cache = (self.learner.steps, self.learner.published())  # MPC: model, critic, ...
        return self._weights_cache[1]

    def _finish_episode(self, episode: Episode, weights_version: int, actor: int = 0) -> None:
        episode.info = {**episode.info, "weights_version": weights_version,
                        **({"actor": actor} if self.config.actors > 1 else {})}
        self.writer.write(episode)
        if self.learner.dynamics() is not None and self.learner.steps >= self.next_model_eval:
            from mbrl_tools.agents.mpc.parts import model_record

            record = model_record(self.learner, episode, self.env_steps + episode.length,
                                  fixed=self.parts.fixed_episodes)
            if record is not None:  # measured before the episode enters the replay: held out
                k = self.config.model_eval_every
                self.next_model_eval = (self.learner.steps // k + 1) * k
                self.metrics.write({**record, "wall_time": self.wall_time()})
                self.callback("model", record)
        self.replay.add(episode)
        self.learner.observe_episode(episode)  # MPC on GTTP: poses for the kinematics model
        self.env_steps += episode.length
        self.episodes += 1
        self.episode_order.append(episode.index)
        self.episode_lengths.append(episode.length)
        record = {"kind": "episode", "env_steps": self.env_steps, "learner_steps": self.learner.steps,
                  "episode": episode.index, "return": episode.episode_return, "length": episode.length,
                  "terminated": episode.terminated, "weights_version": weights_version,
                  **({"actor": actor} if self.config.actors > 1 else {}),
                  **{k: v for k, v in episode.info.items()
                     if k not in ("weights_version", "actor") and isinstance(v, (int, float))},
                  "wall_time": self.wall_time()}
        self.metrics.write(record)
        self.callback("episode", {**record, **self.rates()})

    def rates(self) -> dict[str, float]:
        env0, learn0, t0 = self._rate_start
        dt = max(time.perf_counter() - t0, 1e-9)
        return {"env_steps_per_second": (self.env_steps - env0) / dt,
                "learner_steps_per_second": (self.learner.steps - learn0) / dt}

    def _learn(self) -> None:
        if self.replay.num_windows == 0:
            return
        for _ in range(self.limiter.updates_due(self.env_steps, self.learner.steps)):
            batch = self.replay.sample(self.config.batch_size)
            try:
                metrics = self.learner.step(batch)
            except MbrlError as exc:
                raise MbrlError(f"{exc} (env step {self.env_steps}); the run stopped, "
                                f"{self.paths['agent.pt']} keeps the last good checkpoint") from None
            self.last_spread = {k: float(metrics[k]) for k in SPREAD_KEYS if k in metrics}
            for key, value in metrics.items():
                self.sums[key] = self.sums.get(key, 0.0) + float(value)
            self.sum_count += 1
            if self.learner.steps % self.config.metrics_every == 0:
                record = {"kind": "learner", "learner_steps": self.learner.steps, "env_steps": self.env_steps,
                          **{k: v / self.sum_count for k, v in self.sums.items()}, "wall_time": self.wall_time()}
                self.sums, self.sum_count = {}, 0
                self.metrics.write(record)
                self.callback("learner", record)

    def _maybe_eval(self, force: bool = False) -> bool:
        """Evaluate the policy mean when one is due (or `force`d and none at this step); True if it did."""
        if not (self.env_steps >= self.next_eval or (force and (self.last_eval or {}).get("env_steps") != self.env_steps)):
            return False
        returns = self.actor.evaluate(self.weights(), self.config.eval_episodes,
                                      _eval_seed(self.config.seed, self.eval_count))
        n = len(returns)
        record = {"kind": "eval", "env_steps": self.env_steps, "learner_steps": self.learner.steps,
                  "return_mean": float(np.mean(returns)),
                  "return_stderr": float(np.std(returns, ddof=1) / math.sqrt(n)) if n > 1 else None,
                  "returns": [float(r) for r in returns], **self.last_spread, "wall_time": self.wall_time()}
        self.eval_count += 1
        self.next_eval = (self.env_steps // self.config.eval_every + 1) * self.config.eval_every
        self.last_eval = record
        self.metrics.write(record)
        self._export_policy()
        self._maybe_snapshot()
        self.callback("eval", record)
        return True

    def _metadata(self, kind: str, **extra: Any) -> dict[str, Any]:
        """Artifact metadata; the expensive part (versions, git) is computed once per run."""
        if kind not in self._metadata_cache:
            self._metadata_cache[kind] = make_metadata(kind, self.config.task, self.spec.to_json(),
                                                       seeds={"seed": self.config.seed},
                                                       **self.extra_metadata)  # a transfer's lineage
        saved = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        return json_safe({**self._metadata_cache[kind], "saved": saved, **extra})

    def _export_policy(self) -> None:
        meta = self._metadata(POLICY_KIND,
                              parents=[parent_record(self.paths["run.json"], RUN_KIND)] + self.parents,
                              embodiment=self.spec.embodiment,
                              policy={"groups": [g.name for g in self.spec.observation_groups],
                                      "hidden": list(self.config.policy_hidden)},
                              finetune={"run": str(self.out), "variant": self.config.variant,
                                        "env_steps": self.env_steps, "learner_steps": self.learner.steps,
                                        "weights": "the actors' (target) policy",
                                        "eval_return_mean": (self.last_eval or {}).get("return_mean")})
        weights = {k: v.detach().to("cpu").float().clone() for k, v in self.learner.actor_weights().items()}
        save_checkpoint(self.paths["policy.pt"], meta, {"policy": weights})
        if self.config.train_proposal and self.learner.proposal_weights() is not None:
            from mbrl_tools.agents.mpc.parts import export_proposal

            meta = self._metadata(POLICY_KIND, parents=[parent_record(self.paths["run.json"], RUN_KIND)] + self.parents,
                                  embodiment=self.spec.embodiment,
                                  finetune={"run": str(self.out), "variant": self.config.variant,
                                            "env_steps": self.env_steps, "learner_steps": self.learner.steps,
                                            "weights": "the task-agnostic proposal (BC on executed actions)"})
            export_proposal(self.paths["proposal.pt"], self.learner, meta)
        models = self.learner.dynamics()
        if self.config.p_plan and self.learner.steps > 0 and models is not None and models.model is not None:
            self._export_model()  # not at step 0 (a transfer's loss scales are refit on the first batch)

    def _maybe_snapshot(self) -> None:
        """Copy the exports just written (policy.pt; mpc-*: model.pt, proposal.pt) to
        snapshots/NAME-ENVSTEPS.pt when a snapshot is due. Their metadata name the env step;
        small (about 0.3 MB a policy), they are what outlives a machine."""
        every = self.config.snapshot_every
        if not every or self.env_steps // every <= self.last_snapshot:
            return
        folder = self.out / "snapshots"
        folder.mkdir(exist_ok=True)
        for name in ("policy.pt", "proposal.pt", "model.pt"):
            source = self.paths.get(name)
            if source is not None and source.exists():
                target = folder / f"{source.stem}-{self.env_steps:08d}.pt"
                shutil.copyfile(source, target.with_suffix(".tmp"))
                os.replace(target.with_suffix(".tmp"), target)
        self.last_snapshot = self.env_steps // every

    def _export_model(self) -> None:
        """model.pt: the learner's dynamics model as a `dynamics-model` checkpoint (plan-eval
        --model, model-eval, transfer --model), with the loss scales its errors are reported on."""
        from mbrl_tools.models.loading import KIND as MODEL_KIND
        from mbrl_tools.models.normalizer import Normalizer

        models = self.learner.dynamics()
        state = {k: v.detach().to("cpu", copy=True) for k, v in models.model.state_dict().items()}
        state["loss_std"] = models.loss_std().detach().to("cpu", copy=True)  # a frozen transfer's refit scales
        normalizer = Normalizer(**{f.name: state[f.name].numpy() for f in fields(Normalizer)}).to_json()
        meta = self._metadata(MODEL_KIND, parents=[parent_record(self.paths["run.json"], RUN_KIND)] + self.parents,
                              normalizer=normalizer, architecture=models.model.architecture(),
                              kinematics_trained=True, loss_std_refit=list(models.refit_loss_std),
                              finetune={"run": str(self.out), "variant": self.config.variant,
                                        "env_steps": self.env_steps, "learner_steps": self.learner.steps,
                                        "weights": ("the frozen --model's networks (unchanged), with the loss "
                                                    "scales and any new kinematics model fitted in this run")
                                        if self.config.freeze_model else "the learner's dynamics model"})
        save_checkpoint(self.paths["model.pt"], meta, {"model": state})

    def _checkpoint(self) -> None:
        counters = {"env_steps": self.env_steps, "episodes": self.episodes, "next_index": self.next_index,
                    "eval_count": self.eval_count, "next_eval": self.next_eval, "last_eval": self.last_eval,
                    "wall_time": self.wall_time(), "next_model_eval": self.next_model_eval,
                    "last_snapshot": self.last_snapshot, "last_spread": self.last_spread}
        state = {"learner": self.learner.state_dict(), "replay": self.replay.state(), "counters": counters,
                 "actor": {"seed": self.config.seed, "next_index": self.next_index,
                           "rng": "none: episode i draws from SeedSequence([seed, i])"},
                 "episode_order": self.episode_order, "episode_lengths": self.episode_lengths,
                 "metrics_lines": self.metrics.lines, "metric_sums": self.sums, "metric_count": self.sum_count}
        meta = self._metadata(AGENT_KIND, parents=self.parents, variant=self.config.variant,
                              config=self.config.to_json(), env_steps=self.env_steps,
                              learner_steps=self.learner.steps)
        save_checkpoint(self.paths["agent.pt"], meta, state)
        self._last_checkpoint = time.perf_counter()

    # ------------------------------------------------------------------ loops

    def run(self) -> RunResult:
        longest = -(-self.config.steps // self.spec.episode_steps) * self.spec.episode_steps  # whole episodes
        if longest < self.config.min_replay and self.learner.steps == 0:  # after every check: the work starts
            self.callback("warning", {"message": f"warning: --steps {self.config.steps} is below --min-replay "
                                                 f"{self.config.min_replay}: the run collects episodes but makes "
                                                 f"no learner step (lower --min-replay to learn)"})
        start = time.perf_counter()
        self._rate_start = (self.env_steps, self.learner.steps, start)
        try:
            if self.config.actors == 1 and self.config.ray is None:
                self._run_in_process()
            else:
                self._run_actors()
            self._maybe_eval(force=True)
            self._checkpoint()
        finally:
            self.metrics.close()
        return RunResult(str(self.out), self.env_steps, self.learner.steps, self.episodes, self.last_eval,
                         time.perf_counter() - start)

    def _after_episode(self) -> None:
        """Learn, evaluate when due, checkpoint when due: at an evaluation (policy.pt, proposal.pt
        and agent.pt then agree) or checkpoint_every seconds after the last one."""
        self._learn()
        evaluated = self._maybe_eval()
        if evaluated or time.perf_counter() - self._last_checkpoint >= self.config.checkpoint_every:
            self._checkpoint()

    def _run_in_process(self) -> None:
        while self.env_steps < self.config.steps:
            index, version = self.next_index, self.learner.steps
            episode = self.actor.run_episode(self.weights(), index)
            self.next_index += 1
            self._finish_episode(episode, version)
            self._after_episode()

    def _run_actors(self) -> None:
        """`actors` actor processes or Ray actors (runners/backend.py), fed while the rate limit allows."""
        n = self.config.actors
        backend = Backend(ray=self.config.ray, actor_cpus=self.config.actor_cpus)
        with backend.actors(self.actor, n, on_fault=self._actor_fault) as actors:
            idle, in_flight = list(range(n)), 0
            while True:
                while idle and self.env_steps < self.config.steps and (
                        self.replay.num_windows == 0 or self.limiter.actor_may_run(self.env_steps, self.learner.steps)):
                    actors.submit(idle.pop(0), self.next_index, self.learner.steps, self.weights())
                    in_flight += 1
                    self.next_index += 1
                if not in_flight:
                    break
                w, version, episode = actors.receive()
                in_flight -= 1
                idle.append(w)
                self._finish_episode(episode, version, actor=w)
                self._after_episode()

    def _actor_fault(self, record: dict[str, Any]) -> None:
        """A Ray actor's process died: Ray restarts it and its episode runs again (a "fault" line)."""
        record = {"kind": "fault", "env_steps": self.env_steps, "learner_steps": self.learner.steps, **record,
                  "wall_time": self.wall_time()}
        self.metrics.write(record)
        self.callback("fault", record)


def default_out(config: FinetuneConfig) -> Path:
    """The run directory when --out is not given: runs/TASK-VARIANT-seedSEED."""
    return Path("runs") / f"{config.task}-{config.variant}-seed{config.seed}"


def finetune(config: FinetuneConfig, out: str | os.PathLike | None = None, resume: bool = False,
             callback: Callback | None = None, learner_factory: LearnerFactory | None = None,
             extra_metadata: dict[str, Any] | None = None, prepared: tuple[str, ...] = (),
             force: bool = False, locked: bool = False) -> RunResult:
    """Run (or resume) a finetune run to `config.steps` env steps; see the module docstring.

    One writer per run directory: the run holds `out`'s OutputLock from before its first
    look at the directory to its end, so a second run (fresh or --resume) on the same `out`
    is refused in one line instead of deleting what the first writes. `locked`: the caller
    (transfer) already holds that lock. `force`: delete an existing run and start over."""
    validate(config)  # bad options are refused before the lock file is made
    out = Path(out) if out is not None else default_out(config)
    if locked:
        return FinetuneRun(config, out, resume, learner_factory, callback, extra_metadata, prepared, force).run()
    with RunDirectory(out, FILES).lock():
        return FinetuneRun(config, out, resume, learner_factory, callback, extra_metadata, prepared, force).run()
