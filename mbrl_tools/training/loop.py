"""The one training loop, and what every training stage shares: output/resume checks, early stopping.

`TrainingLoop` runs any `Trainable` (step(batch) -> metrics, state_dict, load_state_dict):
model training, proposal training, the model-eval baseline and, next, the agent's learner.

`open_checkpoint_for_run` refuses an existing `--out` without `--resume`, and on resume
refuses a checkpoint of another kind, task, data or fixed option, naming the mismatch.
`EarlyStopping` keeps the best validation value and counts evaluations without
improvement.
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from mbrl_tools.core.artifacts import load_checkpoint, parent_record
from mbrl_tools.core.errors import MbrlError


def open_checkpoint_for_run(
    out: str | os.PathLike,
    kind: str,
    resume: bool,
    data_paths: Sequence[str | os.PathLike],
    config: dict[str, Any],
    fixed_keys: Sequence[str],
    task: str | None = None,
    force: bool = False,
    added_later: dict[str, Any] | None = None,
) -> dict[str, Any] | None:
    """The checkpoint to resume from (None for a fresh run), after checking it fits.

    `force`: a fresh run whose first checkpoint replaces the existing `out` (atomically).
    `added_later`: fixed keys that checkpoints made before them lack, with the value those
    checkpoints were trained with.
    """
    out = Path(out)
    if out.is_dir():
        raise MbrlError(f"--out {out} is a directory; give a checkpoint file path")
    if out.exists() and not resume and not force:
        raise MbrlError(
            f"{out} exists; pass --resume to continue it, --force to replace it, or choose another --out"
        )
    if not resume:
        return None
    if not out.exists():
        raise MbrlError(f"{out}: nothing to resume (no such checkpoint)")
    blob = load_checkpoint(out, kind)
    meta = blob["metadata"]
    if (
        "resume" not in blob["state"]
        or not isinstance(meta.get("training"), dict)
        or not isinstance(meta.get("parents"), list)
    ):
        raise MbrlError(
            f"{out}: cannot resume, it holds no training state (an exported or shipped checkpoint?); "
            "train a new one with another --out"
        )
    if task is not None and meta["task"] != task:
        raise MbrlError(
            f"{out}: cannot resume, it was trained on task {meta['task']!r}, not {task!r}"
        )
    # the logs only: a run begun with --init-from also names its starting checkpoint
    if [p["sha256"] for p in meta["parents"] if p["kind"] == "log"] != [
        parent_record(p, "log")["sha256"] for p in data_paths
    ]:
        raise MbrlError(
            f"{out}: cannot resume with different --data (checkpoint was trained on "
            f"{[p['path'] for p in meta['parents']]} with other contents or order)"
        )
    old = meta["training"].get("config", {})
    for key in fixed_keys:
        new = list(config[key]) if isinstance(config[key], tuple) else config[key]
        used = old.get(key, (added_later or {}).get(key))
        if used != new:
            raise MbrlError(
                f"{out}: cannot resume with {key}={new!r}; the checkpoint used {used!r}"
            )
    return blob


@dataclass
class EarlyStopping:
    """Best validation value so far, and whether `patience` evaluations passed without it improving."""

    patience: int
    best: float = float("inf")
    best_step: int = 0
    bad_evals: int = 0
    stopped: bool = False

    def update(self, step: int, value: float) -> bool:
        """Record an evaluation; True when it is the best so far."""
        if value < self.best:
            self.best, self.best_step, self.bad_evals = value, step, 0
            return True
        self.bad_evals += 1
        self.stopped = bool(self.patience and self.bad_evals >= self.patience)
        return False

    def state(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> "EarlyStopping":
        return cls(**state)


class Trainable(Protocol):
    """What `TrainingLoop` trains: one update per batch; its whole state as a dict (RNGs included).

    (Not the agent's `agents.learner.Learner`, which an actor/learner loop asks more of.)"""

    def step(self, batch: Any) -> dict[str, float]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass
class LoopConfig:
    steps: int  # total steps, counting steps done before a resume
    eval_every: int = 0  # 0: never evaluate (no early stopping, no checkpoints)
    patience: int = 0  # evaluations without improvement before stopping; 0: never stop early


class TrainingLoop:
    """The one training loop: steps, evaluation every K steps, early stopping, checkpoints.

    `batches()` gives the next batch (drawn from the learner's own RNG, so its state is in
    `learner.state_dict()`); `evaluate()` returns validation metrics, of which `metric`
    is minimised; `weights()` is what is kept as the best; `checkpoint(loop)` writes the
    checkpoint (atomically) after every evaluation, from `loop.best_state` and
    `loop.resume_state()`. Resume rule, the same for every learner: a resumed run that has
    reached `steps` or stopped early returns as it is and writes nothing.
    """

    def __init__(
        self,
        learner: Trainable,
        batches: Callable[[], Any],
        config: LoopConfig,
        *,
        evaluate: Callable[[], dict[str, float]] | None = None,
        metric: str = "validation_loss",
        weights: Callable[[], dict[str, Any]] | None = None,
        checkpoint: Callable[["TrainingLoop"], None] | None = None,
        callback: Callable[[str, dict[str, float]], None] | None = None,
        train_key: str = "train_loss",
    ):
        if config.steps < 1 or config.eval_every < 0 or config.patience < 0:
            raise MbrlError(f"training needs steps >= 1, eval_every >= 0, patience >= 0: {config}")
        self.learner, self.batches, self.config = learner, batches, config
        self.evaluate, self.metric, self.weights = evaluate, metric, weights
        self.checkpoint, self.callback, self.train_key = checkpoint, callback, train_key
        self.step = 0
        self.history: list[dict[str, float]] = []
        self.stopping = EarlyStopping(config.patience)
        self.best_state = copy.deepcopy(weights()) if weights is not None else None

    # -- state ---------------------------------------------------------------------
    def resume_state(self) -> dict[str, Any]:
        return {
            **self.learner.state_dict(),
            "step": self.step,
            "early_stopping": self.stopping.state(),
            "history": self.history,
        }

    def restore(self, resume: dict[str, Any], best_state: Any) -> None:
        self.learner.load_state_dict(resume)
        self.step, self.history = int(resume["step"]), list(resume["history"])
        self.stopping = EarlyStopping.from_state(resume["early_stopping"])
        self.best_state = best_state

    @property
    def done(self) -> bool:
        return self.step >= self.config.steps or self.stopping.stopped

    # -- loop ----------------------------------------------------------------------
    def run(self) -> None:
        """Train until `steps` (total) or early stopping."""
        cfg = self.config
        running: dict[str, list[float]] = {}
        while not self.done:
            metrics = self.learner.step(self.batches())
            self.step += 1
            for key, value in metrics.items():
                if not math.isfinite(value):
                    kept = (
                        f"the checkpoint keeps the last good evaluation (step {self.history[-1]['step']})"
                        if self.history
                        else "nothing was written (before the first evaluation)"
                    )
                    paths = getattr(getattr(self.batches, "__self__", None), "data_paths", None)
                    where = (
                        f" on a batch from {', '.join(map(str, paths))}"
                        if paths
                        else " on a training batch"
                    )
                    raise MbrlError(
                        f"training step {self.step}: {key} is {value} (not finite){where}; stopped, "
                        f"{kept} (try a smaller --lr)"
                    )
                running.setdefault(key, []).append(value)
            if self.callback:
                self.callback("step", {"step": self.step, self.train_key: metrics[self.train_key]})
            if cfg.eval_every and (self.step % cfg.eval_every == 0 or self.step == cfg.steps):
                means = {k: float(np.mean(v)) for k, v in running.items()}
                record = {"step": self.step, self.train_key: means.pop(self.train_key)}
                evaluation = self.evaluate() if self.evaluate is not None else {}
                record[self.metric] = evaluation.pop(self.metric)
                record.update(means)
                record.update(evaluation)
                running = {}
                self.history.append(record)
                if (
                    self.stopping.update(self.step, record[self.metric])
                    and self.weights is not None
                ):
                    self.best_state = copy.deepcopy(self.weights())
                if self.checkpoint is not None:
                    self.checkpoint(self)
                if self.callback:
                    self.callback("eval", record)
