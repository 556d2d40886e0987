"""`FinetuneRun`: one run's actor/learner loop, from a fresh start or a resume (the package docstring).

Setup checks the options against the task and the run directory, builds the variant's
builder (`agents/mpo/builder.py` or `agents/mpc/builder.py`: learner and actor), and either
starts fresh or restores the checkpoint (the replay refilled from episodes.h5, the
metrics cut back to the checkpoint's lines). The loop then runs episodes (in-process, or
on actor processes / Ray actors), learns while the rate limit allows, evaluates, exports
(`exports.py`) and checkpoints.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from mbrl_tools.agents.learner import Learner
from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.builder import MPOBuilder
from mbrl_tools.agents.variants import VARIANTS
from mbrl_tools.core.artifacts import make_metadata, save_checkpoint, state_mismatch
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.precision import bf16_warning
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogFile, LogWriter
from mbrl_tools.data.replay import RateLimiter, Replay, retained_suffix
from mbrl_tools.runners.backend import Backend
from mbrl_tools.runners.episode import cached_task
from mbrl_tools.stages.finetune.config import FinetuneConfig, validate
from mbrl_tools.stages.finetune.exports import RunExports
from mbrl_tools.stages.finetune.layout import (
    AGENT_KIND,
    FILES,
    RUN_KIND,
    SPREAD_KEYS,
    default_out,
    run_directory,
)
from mbrl_tools.stages.finetune.start_policy import load_start_policy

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

    def __init__(
        self,
        config: FinetuneConfig,
        out: str | os.PathLike | None = None,
        resume: bool = False,
        learner_factory: LearnerFactory | None = None,
        callback: Callback | None = None,
        extra_metadata: dict[str, Any] | None = None,
        prepared: tuple[str, ...] = (),
        force: bool = False,
    ):
        """`extra_metadata`: more run.json keys (transfer's lineage); `prepared`: files a calling
        stage already wrote into a fresh `out` (transfer's adapted model), not a reason to refuse it;
        `force`: start an existing run over (its files deleted). The caller holds `out`'s lock
        (`RunDirectory.lock`)."""
        validate(config)
        self.extra_metadata, self.prepared, self.force = (
            dict(extra_metadata or {}),
            tuple(prepared),
            force,
        )
        self.out = Path(out) if out is not None else default_out(config)
        self.callback = callback or (lambda kind, record: None)
        task = cached_task(
            config.task, config.full_task_config()
        )  # unknown task / bad task option: refused here
        self.spec = task.spec
        if config.sequence_length > self.spec.episode_steps + 1:
            raise MbrlError(
                f"--sequence-length {config.sequence_length} is longer than an episode "
                f"({self.spec.episode_steps} steps, {self.spec.episode_steps + 1} observations)"
            )
        if config.replay_size < self.spec.episode_steps:
            raise MbrlError(
                f"--replay-size {config.replay_size} is smaller than one episode "
                f"({self.spec.episode_steps} steps)"
            )
        start_weights, parents, policy_hidden = None, [], None
        if config.policy is not None:
            start_weights, policy_hidden, parent = load_start_policy(
                config.policy, self.spec, config.policy_hidden
            )
            parents.append(parent)
        self.run_dir = run_directory(self.out, self.prepared)
        if (
            resume and config.value_bootstrap is None
        ):  # not given: the run's own (its default may have changed)
            config = replace(
                config, value_bootstrap=self.run_dir.recorded_option("value_bootstrap")
            )
        self.config = config.resolved(policy_hidden)
        variant = VARIANTS[self.config.variant]
        if variant.mpc:  # the model, planner and proposal too (agents/mpc/builder.py)
            from mbrl_tools.agents.mpc.builder import MPCBuilder

            self.builder: MPOBuilder | Any = MPCBuilder(self.config, self.spec)
        else:
            self.builder = MPOBuilder(self.config, self.spec)
        parents = parents + self.builder.parents
        self.parents = parents
        mpo_config = self.config.mpo_config()  # validated by MPOConfig
        self.paths = self.run_dir.paths
        blob = self.run_dir.check(
            resume,
            force,
            self.config.task,
            self.config.variant,
            self.config.to_json(),
            FinetuneConfig.RESUMABLE,
            FinetuneConfig.FILE_OPTIONS,
            task_config_key="task_config",
        )
        # MPC actors plan on the CPU whatever the learner's --device: their bf16 is the CPU's
        device = "cpu" if variant.mpc else self.config.device
        if warning := bf16_warning(self.config.precision, device):
            self.callback("warning", {"message": warning})  # after the option and --out checks
        factory = learner_factory or self.builder.learner_factory()
        self.learner: Learner = factory(
            self.spec, mpo_config, self.config.device, self.config.precision
        )
        if self.config.compile:
            self.learner.enable_compile()
        if (
            start_weights is not None and not blob
        ):  # fresh (or restarted before its first checkpoint)
            self._load_start_weights(start_weights)
        self.limiter = RateLimiter(
            self.config.steps_per_update, self.config.min_replay, slack=self.config.steps_per_update
        )
        self.replay = Replay(
            self.config.replay_size, self.config.sequence_length, seed=self.config.seed
        )
        self.actor = self.builder.actor()
        self.next_model_eval = 0
        # counters (all in the checkpoint)
        self.env_steps = 0
        self.episodes = 0
        self.next_index = 0
        self.episode_order: list[int] = []
        self.episode_lengths: list[int] = []
        self.eval_count = 0
        self.last_snapshot = -1  # env steps // snapshot_every of the last snapshot
        self.last_spread: dict[
            str, float
        ] = {}  # the policy's std and entropy at the last learner step
        self.next_eval = 0
        self.last_eval: dict[str, Any] | None = None
        self.sums: dict[str, float] = {}
        self.sum_count = 0
        self.wall_offset = 0.0
        self._started = time.perf_counter()
        self._last_checkpoint = (
            self._started
        )  # (the setup below writes one when the run starts fresh)
        self._rate_start = (0, 0, self._started)
        self._weights_cache: tuple[int, Any] | None = None
        self.exports = RunExports(
            self.out, self.paths, self.config, self.spec, self.parents, self.extra_metadata
        )
        if blob is None:
            self._start_fresh()
        else:
            self._restore(blob)

    # ------------------------------------------------------------------ setup

    def _run_metadata(self) -> dict[str, Any]:
        return make_metadata(
            RUN_KIND,
            self.config.task,
            self.spec.to_json(),
            seeds={
                "seed": self.config.seed,
                "episodes": "SeedSequence([seed, index])",
                "evaluations": "SeedSequence([seed, 0xE7A1, eval_count])",
            },
            parents=self.parents,
            variant=self.config.variant,
            seed=self.config.seed,
            config=self.config.to_json(),
            mpo_config=self.config.mpo_config().to_json(),
            p_plan=self.config.p_plan,
            files=list(FILES),
            **self.extra_metadata,
        )

    def _load_start_weights(self, weights: dict[str, Any]) -> None:
        """Start policy (online and target) from a checkpoint's weights."""
        for module in (self.learner.policy, self.learner.target_policy):
            problem = state_mismatch(module.state_dict(), weights, "state/policy")
            if problem is not None:
                raise MbrlError(
                    f"{self.config.policy}: its policy weights do not fit the run's policy network "
                    f"({problem}); is it a damaged or hand-edited checkpoint?"
                )
            module.load_state_dict(
                {k: v.to(next(module.parameters()).device) for k, v in weights.items()}
            )

    def _log_metadata(self) -> dict[str, Any]:
        # a transfer run: its lineage (`transfer`) and the variant it stands for (MPO+BC runs as
        # mpc-mpo-bc with p_plan 0) travel with the log, for `mbrl data info`
        variant = (self.extra_metadata.get("transfer") or {}).get("variant") or self.config.variant
        return make_metadata(
            "log",
            self.config.task,
            self.spec.to_json(),
            seeds={"base_seed": self.config.seed, "derivation": "SeedSequence([seed, index])"},
            parents=[{"path": str(self.paths["run.json"]), "kind": RUN_KIND}],
            policy=f"mpo-actor:{variant}",
            finetune_run=str(self.out),
            **self.extra_metadata,
        )

    def _start_fresh(self) -> None:
        # stale files: only when restarting a run killed before its first checkpoint
        self.metrics = self.run_dir.start(
            self._run_metadata(),
            self.force,
            stale=("episodes.h5", "agent.pt", "policy.pt", "proposal.pt"),
        )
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
            problem = state_mismatch(
                self.learner.state_dict(), state.get("learner"), "state/learner"
            )
            raise MbrlError(
                f"{self.paths['agent.pt']}: does not fit this run's learner: "
                f"{problem or str(exc).splitlines()[0]}"
            ) from None
        c = state["counters"]
        self.env_steps, self.episodes, self.next_index = (
            c["env_steps"],
            c["episodes"],
            c["next_index"],
        )
        self.eval_count, self.next_eval, self.last_eval = (
            c["eval_count"],
            c["next_eval"],
            c["last_eval"],
        )
        self.wall_offset = c["wall_time"]
        self.next_model_eval = c.get("next_model_eval", 0)
        self.last_snapshot, self.last_spread = (
            c.get("last_snapshot", -1),
            dict(c.get("last_spread", {})),
        )
        self.episode_order, self.episode_lengths = (
            list(state["episode_order"]),
            list(state["episode_lengths"]),
        )
        self.sums, self.sum_count = dict(state["metric_sums"]), int(state["metric_count"])
        self.replay.set_state(state["replay"])
        # the log: keep exactly the checkpoint's episodes
        self.writer = LogWriter(self.paths["episodes.h5"], self._log_metadata(), resume=True)
        extra = self.writer.completed_indices() - set(self.episode_order)
        missing = set(self.episode_order) - self.writer.completed_indices()
        if missing:
            raise MbrlError(
                f"{self.paths['episodes.h5']}: lacks episodes {sorted(missing)[:5]} the checkpoint has seen"
            )
        self.writer.remove(extra)
        log = (
            LogFile(self.paths["episodes.h5"]) if self.episode_order else None
        )  # made with the first episode
        position = {index: p for p, index in enumerate(sorted(self.episode_order))}
        keep = retained_suffix(self.episode_lengths, self.config.replay_size)
        self.replay.fill(
            self._observed(log.episode(position[i]))
            for i in self.episode_order[len(self.episode_order) - keep :]
        )
        self.metrics = self.run_dir.resumed(
            int(state["metrics_lines"]),
            {
                "env_steps": self.env_steps,
                "learner_steps": self.learner.steps,
                "config": self.config.to_json(),
            },
        )

    def _observed(self, episode: Episode) -> Episode:
        self.learner.observe_episode(episode)
        return episode

    # ------------------------------------------------------------------ pieces of the loop

    def wall_time(self) -> float:
        return self.wall_offset + time.perf_counter() - self._started

    def weights(self) -> Any:
        """The published actor weights, recomputed only when the learner moved."""
        if self._weights_cache is None or self._weights_cache[0] != self.learner.steps:
            self._weights_cache = (
                self.learner.steps,
                self.learner.published(),
            )  # MPC: model, critic, ...
        return self._weights_cache[1]

    def _finish_episode(self, episode: Episode, weights_version: int, actor: int = 0) -> None:
        episode.info = {
            **episode.info,
            "weights_version": weights_version,
            **({"actor": actor} if self.config.actors > 1 else {}),
        }
        self.writer.write(episode)
        if self.learner.dynamics() is not None and self.learner.steps >= self.next_model_eval:
            from mbrl_tools.agents.mpc.builder import model_record

            record = model_record(
                self.learner,
                episode,
                self.env_steps + episode.length,
                fixed=self.builder.fixed_episodes,
            )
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
        record = {
            "kind": "episode",
            "env_steps": self.env_steps,
            "learner_steps": self.learner.steps,
            "episode": episode.index,
            "return": episode.episode_return,
            "length": episode.length,
            "terminated": episode.terminated,
            "weights_version": weights_version,
            **({"actor": actor} if self.config.actors > 1 else {}),
            **{
                k: v
                for k, v in episode.info.items()
                if k not in ("weights_version", "actor") and isinstance(v, (int, float))
            },
            "wall_time": self.wall_time(),
        }
        self.metrics.write(record)
        self.callback("episode", {**record, **self.rates()})

    def rates(self) -> dict[str, float]:
        env0, learn0, t0 = self._rate_start
        dt = max(time.perf_counter() - t0, 1e-9)
        return {
            "env_steps_per_second": (self.env_steps - env0) / dt,
            "learner_steps_per_second": (self.learner.steps - learn0) / dt,
        }

    def _learn(self) -> None:
        if self.replay.num_windows == 0:
            return
        for _ in range(self.limiter.updates_due(self.env_steps, self.learner.steps)):
            batch = self.replay.sample(self.config.batch_size)
            try:
                metrics = self.learner.step(batch)
            except MbrlError as exc:
                raise MbrlError(
                    f"{exc} (env step {self.env_steps}); the run stopped, "
                    f"{self.paths['agent.pt']} keeps the last good checkpoint"
                ) from None
            self.last_spread = {k: float(metrics[k]) for k in SPREAD_KEYS if k in metrics}
            for key, value in metrics.items():
                self.sums[key] = self.sums.get(key, 0.0) + float(value)
            self.sum_count += 1
            if self.learner.steps % self.config.metrics_every == 0:
                record = {
                    "kind": "learner",
                    "learner_steps": self.learner.steps,
                    "env_steps": self.env_steps,
                    **{k: v / self.sum_count for k, v in self.sums.items()},
                    "wall_time": self.wall_time(),
                }
                self.sums, self.sum_count = {}, 0
                self.metrics.write(record)
                self.callback("learner", record)

    def _maybe_eval(self, force: bool = False) -> bool:
        """Evaluate the policy mean when one is due (or `force`d and none at this step); True if it did."""
        if not (
            self.env_steps >= self.next_eval
            or (force and (self.last_eval or {}).get("env_steps") != self.env_steps)
        ):
            return False
        returns = self.actor.evaluate(
            self.weights(), self.config.eval_episodes, _eval_seed(self.config.seed, self.eval_count)
        )
        n = len(returns)
        record = {
            "kind": "eval",
            "env_steps": self.env_steps,
            "learner_steps": self.learner.steps,
            "return_mean": float(np.mean(returns)),
            "return_stderr": float(np.std(returns, ddof=1) / math.sqrt(n)) if n > 1 else None,
            "returns": [float(r) for r in returns],
            **self.last_spread,
            "wall_time": self.wall_time(),
        }
        self.eval_count += 1
        self.next_eval = (self.env_steps // self.config.eval_every + 1) * self.config.eval_every
        self.last_eval = record
        self.metrics.write(record)
        self.exports.write(self.learner, self.env_steps, self.last_eval)
        self.last_snapshot = self.exports.snapshot(self.env_steps, self.last_snapshot)
        self.callback("eval", record)
        return True

    def _checkpoint(self) -> None:
        counters = {
            "env_steps": self.env_steps,
            "episodes": self.episodes,
            "next_index": self.next_index,
            "eval_count": self.eval_count,
            "next_eval": self.next_eval,
            "last_eval": self.last_eval,
            "wall_time": self.wall_time(),
            "next_model_eval": self.next_model_eval,
            "last_snapshot": self.last_snapshot,
            "last_spread": self.last_spread,
        }
        state = {
            "learner": self.learner.state_dict(),
            "replay": self.replay.state(),
            "counters": counters,
            "actor": {
                "seed": self.config.seed,
                "next_index": self.next_index,
                "rng": "none: episode i draws from SeedSequence([seed, i])",
            },
            "episode_order": self.episode_order,
            "episode_lengths": self.episode_lengths,
            "metrics_lines": self.metrics.lines,
            "metric_sums": self.sums,
            "metric_count": self.sum_count,
        }
        meta = self.exports.metadata(
            AGENT_KIND,
            parents=self.parents,
            variant=self.config.variant,
            config=self.config.to_json(),
            env_steps=self.env_steps,
            learner_steps=self.learner.steps,
        )
        save_checkpoint(self.paths["agent.pt"], meta, state)
        self._last_checkpoint = time.perf_counter()

    # ------------------------------------------------------------------ loops

    def run(self) -> RunResult:
        longest = (
            -(-self.config.steps // self.spec.episode_steps) * self.spec.episode_steps
        )  # whole episodes
        if (
            longest < self.config.min_replay and self.learner.steps == 0
        ):  # after every check: the work starts
            self.callback(
                "warning",
                {
                    "message": f"warning: --steps {self.config.steps} is below --min-replay "
                    f"{self.config.min_replay}: the run collects episodes but makes "
                    f"no learner step (lower --min-replay to learn)"
                },
            )
        start = time.perf_counter()
        self._rate_start = (self.env_steps, self.learner.steps, start)
        try:
            if self.config.actors == 1 and self.config.ray is None:
                self._run_in_process()
            else:
                self._run_actors()
            self._maybe_eval(force=True)
            self._checkpoint()
            # the run's last line: every episode in, the last evaluation and checkpoint written (a
            # multi-actor run can evaluate past --steps while episodes are still out)
            self.metrics.write(
                {
                    "kind": "finished",
                    "env_steps": self.env_steps,
                    "learner_steps": self.learner.steps,
                    "episodes": self.episodes,
                    "wall_time": self.wall_time(),
                }
            )
        finally:
            self.metrics.close()
        return RunResult(
            str(self.out),
            self.env_steps,
            self.learner.steps,
            self.episodes,
            self.last_eval,
            time.perf_counter() - start,
        )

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
                while (
                    idle
                    and self.env_steps < self.config.steps
                    and (
                        self.replay.num_windows == 0
                        or self.limiter.actor_may_run(self.env_steps, self.learner.steps)
                    )
                ):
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
        record = {
            "kind": "fault",
            "env_steps": self.env_steps,
            "learner_steps": self.learner.steps,
            **record,
            "wall_time": self.wall_time(),
        }
        self.metrics.write(record)
        self.callback("fault", record)
