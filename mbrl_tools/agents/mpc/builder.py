"""The builder of the MPC variants' agent (mpc-mpo, mpc-mpo-bc): options, learner, actor, metrics.

`stages/finetune/` owns the run directory and the loop (its config is duck-typed
here: the stage's `FinetuneConfig`); for a variant with p_plan > 0 it asks this module for
  - `validate_mpc_options`: one-line refusals (p_plan outside [0, 1], MPC options on a
    model-free variant, --freeze-model without --model, a bad planner or schedule);
  - `MPCBuilder`: the checkpoints (--model: a dynamics model of a fitting embodiment,
    --proposal: a task-agnostic proposal over the task's proprioception), their parent
    records, the `MPCLearner` factory and the `MPCActor`;
  - `model_record`: the model's open-loop error at horizons 1/5/10 on the episode that
    just arrived, BEFORE it enters the replay (so it is held out: the model has never
    trained on it), every `model_eval_every` learner steps (metrics kind "model"). That
    episode follows the actor, so its error also tracks how hard the states got; with
    --model-eval-data LOG the same errors on a fixed held-out set (up to
    FIXED_EPISODES episodes of that log, evenly spaced) say whether the model got better;
  - `export_proposal`: the trained task-agnostic proposal as a `proposal` checkpoint
    (proposal.pt; `plan-eval --proposal`, `collect --policy checkpoint:` and transfer load it).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from mbrl_tools.agents.mpc.actor import MPCActor, MPCSettings
from mbrl_tools.agents.mpc.learner import MPCLearner
from mbrl_tools.agents.mpc.model_learning import open_loop_errors
from mbrl_tools.agents.mpc.schedule import parse_schedule
from mbrl_tools.core.artifacts import parent_record, save_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.validation import check_plan_size
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import load_episodes
from mbrl_tools.models.loading import KIND as MODEL_KIND
from mbrl_tools.envs.registry import observation_reward
from mbrl_tools.models.loading import load_model
from mbrl_tools.models.structure import ObsLayout
from mbrl_tools.planners import registry
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.policies.bc_learner import KIND as PROPOSAL_KIND
from mbrl_tools.policies.bc_learner import load_proposal

MPC_ONLY = ("planner_temperature", "model", "proposal", "proposal_weight", "model_eval_data")
FIXED_EPISODES = (
    10  # episodes of --model-eval-data kept (evenly spaced): ~1-2 s per evaluation on the Ant
)
MPC_FLAGS = ("value_bootstrap", "freeze_model", "train_proposal")


def actor_planner_config(config: Any) -> PlannerConfig:
    """The actor's planner: --planner, any registered planner that plans through a model, with
    S, H and --planner-temperature, which sets the parameter the planner's registry entry
    names; none given, that parameter is the task's where the entry says so (SMC's τ,
    `registry.default_temperature`), else the planner's own (MPPI's λ)."""
    name = getattr(config, "planner", registry.DEFAULT_PLANNER)  # configs from before the option
    choices = registry.names(uses_model=True)
    if name not in choices:
        raise MbrlError(
            f"--planner must be {', '.join(choices[:-1])} or {choices[-1]}, got {name!r}"
        )
    entry = registry.entry(name)
    temperature = config.planner_temperature
    if temperature is None:
        temperature = registry.default_temperature(name, config.task)
    values: dict[str, Any] = {"samples": config.planner_samples, "horizon": config.planner_horizon}
    if temperature is not None:
        if entry.temperature is None:
            with_one = [e.title for e in registry.entries() if e.temperature is not None]
            raise MbrlError(
                f"--planner-temperature: {entry.title} has no temperature (it is for "
                f"{' and '.join(with_one)})"
            )
        values[entry.temperature] = temperature
    try:
        planner = PlannerConfig(name, **values)
    except MbrlError as exc:
        raise MbrlError(f"--planner-*: {exc}") from None
    check_plan_size(planner.samples, planner.horizon, "--planner-samples x --planner-horizon")
    return planner


def validate_mpc_options(config: Any, variant: Any) -> None:
    """Refuse bad MPC options in one line each (before any work)."""
    p = config.p_plan
    if p is not None:
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
            raise MbrlError(f"--p-plan must be in [0, 1], got {p}")
        if not variant.mpc and p != 0:
            raise MbrlError(
                f"variant {config.variant} has no planner (p_plan 0); use --variant "
                f"mpc-{config.variant} to plan"
            )
    if not variant.mpc:
        if getattr(config, "planner", registry.DEFAULT_PLANNER) != registry.DEFAULT_PLANNER:
            raise MbrlError("--planner needs an MPC variant (mpc-mpo, mpc-mpo-bc)")
        for name in MPC_ONLY:
            if getattr(config, name) is not None:
                raise MbrlError(
                    f"--{name.replace('_', '-')} needs an MPC variant (mpc-mpo, mpc-mpo-bc)"
                )
        for name in MPC_FLAGS:
            if getattr(config, name):
                raise MbrlError(
                    f"--{name.replace('_', '-')} needs an MPC variant (mpc-mpo, mpc-mpo-bc)"
                )
        return
    actor_planner_config(config)
    if config.freeze_model and config.model is None:
        raise MbrlError("--freeze-model needs a --model checkpoint to freeze")
    if not config.model_lr > 0:
        raise MbrlError(f"--model-lr must be positive, got {config.model_lr}")
    if config.model_eval_every < 1:
        raise MbrlError(f"--model-eval-every must be at least 1, got {config.model_eval_every}")
    if config.proposal_weight is not None:
        parse_schedule(config.proposal_weight)
        if config.proposal is None and not config.train_proposal:
            raise MbrlError(
                "--proposal-weight needs a task-agnostic proposal (--proposal CKPT or --train-proposal)"
            )


class MPCBuilder:
    """Builds one MPC run's agent: loads its checkpoints and records their parents, and makes
    its learner factory and actor (config: resolved)."""

    def __init__(self, config: Any, spec: TaskSpec):
        self.config, self.spec = config, spec
        self.parents: list[dict[str, Any]] = []
        try:  # the planner scores particles from predicted observations: refuse tasks it cannot score
            observation_reward(spec)
        except MbrlError as exc:
            raise MbrlError(f"variant {config.variant}: {exc}") from None
        if config.model is not None:
            model, _ = load_model(config.model, spec)  # refuses another embodiment / task layout
            if (
                getattr(model, "stochastic", False)
                or not hasattr(model, "architecture")
                or hasattr(model, "members")
            ):
                raise MbrlError(
                    f"{config.model}: the MPC agent needs a single deterministic model "
                    f"(not an ensemble or a stochastic model)"
                )
            self.parents.append(parent_record(config.model, MODEL_KIND))
        self.proposal_weights = None
        self.proposal_hidden: tuple[int, ...] | None = (256, 256) if config.train_proposal else None
        if config.proposal is not None:
            proposal, meta = load_proposal(config.proposal, spec)
            proprio = [g.name for g in spec.proprio_groups]
            if list(proposal.groups) != proprio:
                raise MbrlError(
                    f"{config.proposal}: is a policy over {list(proposal.groups)}, not a task-agnostic "
                    f"proposal over {spec.name}'s proprioception {proprio}"
                )
            self.proposal_weights = {
                k: v.detach().clone() for k, v in proposal.state_dict().items()
            }
            self.proposal_hidden = tuple(proposal.hidden)
            self.parents.append(parent_record(config.proposal, PROPOSAL_KIND))
        self.schedule = parse_schedule(config.proposal_weight or "0")
        self.fixed_episodes: list[Episode] | None = None
        if config.model_eval_data is not None:
            self.fixed_episodes = fixed_eval_episodes(config.model_eval_data, spec)
            self.parents.append(parent_record(config.model_eval_data, "log"))

    def learner_factory(self):
        c = self.config
        return functools.partial(
            _make_learner,
            model_hidden=c.model_hidden,
            model_lr=c.model_lr,
            model_checkpoint=c.model,
            freeze_model=c.freeze_model,
            train_proposal=c.train_proposal,
            proposal_hidden=self.proposal_hidden or (256, 256),
            proposal_weights=self.proposal_weights,
            proposal_schedule=self.schedule,
            publish_critic=c.value_bootstrap,
            replay_size=c.replay_size,
            batch_size=c.batch_size,
        )

    def settings(self) -> MPCSettings:
        c = self.config
        planner = actor_planner_config(c)
        if c.value_bootstrap:
            planner = planner.with_(discount=c.mpo_config().discount)
        return MPCSettings(
            p_plan=c.p_plan,
            planner=planner,
            value_bootstrap=c.value_bootstrap,
            critic_hidden=tuple(c.critic_hidden),
            proposal_hidden=self.proposal_hidden,
            precision=c.precision,
            compile=c.compile,
        )

    def actor(self) -> MPCActor:
        c = self.config
        return MPCActor(c.task, c.policy_hidden, c.seed, c.full_task_config(), self.settings())


def _make_learner(
    spec: TaskSpec, config: Any, device: str, precision: str, **kwargs: Any
) -> MPCLearner:
    return MPCLearner(spec, config, device=device, precision=precision, **kwargs)


def fixed_eval_episodes(path: str, spec: TaskSpec) -> list[Episode]:
    """Up to FIXED_EPISODES episodes of the log at `path` (evenly spaced), refused unless it fits the task."""
    logs = load_episodes([path], spec, purpose=f"--model-eval-data (task {spec.name!r})")
    episodes = [e for e in logs.episodes if e.length >= 2]
    if not episodes:
        raise MbrlError(f"--model-eval-data {path}: no episode of at least 2 steps")
    picks = np.unique(
        np.linspace(0, len(episodes) - 1, min(FIXED_EPISODES, len(episodes))).round().astype(int)
    )
    return [episodes[i] for i in picks]


def model_record(
    learner: Any, episode: Episode, env_steps: int, fixed: list[Episode] | None = None
) -> dict[str, Any] | None:
    """Open-loop errors on `episode` (not yet in the replay) and, given `fixed`, on that fixed
    held-out set (keys `fixed_model_error_h*`); None before the model exists."""
    models = getattr(learner, "models", None)
    model = getattr(models, "model", None)
    if model is None:
        return None
    layout = ObsLayout.from_spec(learner.spec)
    std = models.loss_std()  # a frozen transferred model's refit scales, like the finetuned rows'
    errors = open_loop_errors(model, layout, [episode], loss_std=std)
    if fixed:
        errors.update(
            {
                f"fixed_{k}": v
                for k, v in open_loop_errors(model, layout, fixed, loss_std=std).items()
            }
        )
    return {
        "kind": "model",
        "learner_steps": learner.steps,
        "env_steps": env_steps,
        "episode": episode.index,
        **errors,
    }


def export_proposal(path: Any, learner: Any, metadata: dict[str, Any]) -> None:
    """Write the learner's task-agnostic proposal as a `proposal` checkpoint."""
    weights = learner.proposal_weights()
    if weights is None:
        return
    meta = {**metadata, "policy": learner.task_proposal.config()}
    save_checkpoint(path, meta, {"policy": weights})
