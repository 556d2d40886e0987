"""Task-agnostic proposal by behavioural cloning (`mbrl train-proposal`).

The proposal is a `GaussianPolicy` over the proprioceptive groups only, so it can be
trained on logs of any task of one embodiment and transferred between them. Objective:
maximum log-likelihood of the logged actions, Adam 1e-4 (paper, appendix D.2). Whole
episodes are held out for validation; the weights with the best validation
log-likelihood are kept; checkpoints are written atomically at every evaluation, and
`resume` restores weights, optimiser, RNG and the step counter.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch

from mbrl_tools.core.artifacts import load_checkpoint, make_metadata, parent_record, save_checkpoint
from mbrl_tools.training.loop import LoopConfig, TrainingLoop
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import load_episodes
from mbrl_tools.data.sampler import split_episodes
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.validation import check_int, check_number, check_sizes
from mbrl_tools.policies.gaussian import GaussianPolicy

KIND = "proposal"


@dataclass
class ProposalConfig:
    steps: int = 20000
    batch_size: int = 256
    hidden: tuple[int, ...] = (256, 256)
    learning_rate: float = 1e-4
    weight_decay: float = 0.0  # decoupled (AdamW) weight decay; 0: plain Adam, as the paper
    validation_fraction: float = 0.1
    eval_every: int = 500
    patience: int = 10  # evaluations without improvement before stopping; 0: never
    seed: int = 0

    def __post_init__(self) -> None:
        for name, minimum in (
            ("steps", 1),
            ("batch_size", 1),
            ("eval_every", 1),
            ("patience", 0),
            ("seed", 0),
        ):
            check_int(f"proposal training {name}", getattr(self, name), minimum)
        self.hidden = check_sizes("proposal training hidden", self.hidden)
        check_number("proposal training learning_rate", self.learning_rate, 0.0, low_open=True)
        check_number("proposal training weight_decay", self.weight_decay, 0.0)
        check_number(
            "proposal training validation_fraction",
            self.validation_fraction,
            0.0,
            1.0,
            high_open=True,
        )


@dataclass
class ProposalResult:
    step: int
    best_step: int
    best_validation_nll: float
    stopped_early: bool
    history: list[dict[str, float]] = field(default_factory=list)


class StepData:
    """(proprioceptive observation, executed action) pairs of a set of episodes."""

    def __init__(self, episodes: Sequence[Episode], groups: Sequence[str], device: torch.device):
        self.observations = {
            g: torch.as_tensor(
                np.concatenate([e.observations[g][:-1] for e in episodes]), device=device
            )
            for g in groups
        }
        self.actions = torch.as_tensor(np.concatenate([e.actions for e in episodes]), device=device)

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    def take(self, index: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        return {g: v[index] for g, v in self.observations.items()}, self.actions[index]


class ProposalTrainer:
    def __init__(
        self,
        spec: TaskSpec,
        data_paths: Sequence[str | os.PathLike],
        config: ProposalConfig,
        device: torch.device | str = "cpu",
        resume_from: dict[str, Any] | None = None,
    ):
        self.spec, self.config, self.device = spec, config, torch.device(device)
        self.data_paths = [str(p) for p in data_paths]
        data = load_episodes(
            data_paths, spec, groups="proprioceptive", purpose=f"a proposal for {spec.name!r}"
        )
        train, val = split_episodes(data.episodes, config.validation_fraction, config.seed)
        if not val:
            raise MbrlError(
                "validation split is empty: give more episodes or a larger --validation-fraction"
            )
        self.num_episodes = (len(train), len(val))
        torch.manual_seed(config.seed)
        self.policy = GaussianPolicy.proposal(spec, config.hidden).to(self.device)
        self.train_data = StepData(train, self.policy.groups, self.device)
        self.val_data = StepData(val, self.policy.groups, self.device)
        if config.weight_decay > 0:  # a small data set: shrink the weights rather than stop early
            self.optimizer = torch.optim.AdamW(
                self.policy.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
            )
        else:
            self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.learning_rate)
        self.generator = torch.Generator(device=self.device).manual_seed(config.seed)
        self.policy.train()
        self.loop = TrainingLoop(
            self,
            self.sample_batch,
            LoopConfig(config.steps, config.eval_every, config.patience),
            evaluate=lambda: {"validation_nll": self.validation_nll()},
            metric="validation_nll",
            weights=self.policy.state_dict,
            train_key="train_nll",
        )
        if resume_from is not None:
            self.loop.restore(resume_from["state"]["resume"], resume_from["state"]["policy"])

    # -- Trainable interface (mbrl_tools.training.loop) --------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])

    def sample_batch(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        index = torch.randint(
            len(self.train_data),
            (self.config.batch_size,),
            generator=self.generator,
            device=self.device,
        )
        return self.train_data.take(index)

    def step(self, batch: tuple[dict[str, torch.Tensor], torch.Tensor]) -> dict[str, float]:
        """One Adam step on the negative log-likelihood of the logged actions."""
        obs, actions = batch
        loss = -self.policy.log_prob(obs, actions).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"train_nll": float(loss.detach())}

    @torch.no_grad()
    def validation_nll(self) -> float:
        self.policy.eval()
        total = 0.0
        for chunk in torch.split(torch.arange(len(self.val_data), device=self.device), 4096):
            obs, actions = self.val_data.take(chunk)
            total += float(-self.policy.log_prob(obs, actions).sum())
        self.policy.train()
        return total / len(self.val_data)

    def metadata(self) -> dict[str, Any]:
        config = asdict(self.config)
        config["hidden"] = list(config["hidden"])
        return make_metadata(
            KIND,
            self.spec.name,
            self.spec.to_json(),
            seeds={"train": self.config.seed},
            parents=[parent_record(p, "log") for p in self.data_paths],
            embodiment=self.spec.embodiment,
            policy=self.policy.config(),
            training={
                "config": config,
                "step": self.loop.step,
                "best_step": self.loop.stopping.best_step,
                "best_validation_nll": self.loop.stopping.best,
                "stopped_early": self.loop.stopping.stopped,
                "train_episodes": self.num_episodes[0],
                "validation_episodes": self.num_episodes[1],
                "history": self.loop.history,
            },
        )

    def save(self, path: str | os.PathLike) -> None:
        save_checkpoint(
            path,
            self.metadata(),
            {"policy": self.loop.best_state, "resume": self.loop.resume_state()},
        )

    def train(
        self,
        out: str | os.PathLike,
        callback: Callable[[str, dict[str, float]], None] | None = None,
    ) -> ProposalResult:
        self.loop.checkpoint = lambda loop: self.save(out)
        self.loop.callback = callback
        self.loop.run()
        return self.result()

    def result(self) -> ProposalResult:
        loop = self.loop
        return ProposalResult(
            loop.step,
            loop.stopping.best_step,
            loop.stopping.best,
            loop.stopping.stopped,
            list(loop.history),
        )


def load_proposal(
    path: str | os.PathLike, spec: TaskSpec | None = None, device: torch.device | str = "cpu"
) -> tuple[GaussianPolicy, dict[str, Any]]:
    """The best weights of a proposal checkpoint (eval mode) and its metadata.

    With `spec`, refuses a proposal whose proprioception or actions do not fit it.
    """
    blob = load_checkpoint(path, KIND)
    meta = blob["metadata"]
    try:
        trained = TaskSpec.from_json(meta["task_spec"])
        meta["task"]
    except (KeyError, TypeError, ValueError) as exc:
        raise MbrlError(f"{path}: damaged proposal checkpoint, its metadata lacks {exc}") from None
    if spec is not None:
        errors = spec.compatibility_errors(trained, proprio_only=True)
        if errors:
            raise MbrlError(
                f"{path}: proposal trained on task {meta['task']!r} does not fit task "
                f"{spec.name!r}: {'; '.join(errors)}"
            )
    try:
        policy = GaussianPolicy.from_config(trained, meta["policy"])
        policy.load_state_dict(blob["state"]["policy"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        reason = " ".join(str(exc).split())[:200]
        raise MbrlError(
            f"{path}: damaged proposal checkpoint, weights or metadata do not fit its "
            f"architecture ({type(exc).__name__}: {reason})"
        ) from None
    return policy.to(device).eval(), meta
