"""The dynamics learner: offline training of a dynamics model from logs (`mbrl train-model`).

Data: the episodes of one or more logs whose spec fits the task, split by whole
episodes into training and validation sets. Objective: the open-loop multi-step loss
over windows of T observations (deterministic members; each member of a deterministic
ensemble on its own half of every batch), or the one-step Gaussian NLL (stochastic,
PETS). Adam, lr 1e-4, batch 256. Every `eval_every` steps the validation multi-step
loss (mean predictions) is measured, the best weights are kept, a checkpoint is written
atomically, and training stops early after `patience` evaluations without improvement.
`resume=True` restores the latest weights, optimiser, RNG states and step counter.

GTTP: the model's kinematics model (joint angles -> torso-frame body poses) trains beside
the dynamics with its own Adam (lr `kinematics_learning_rate`, 1e-4) on the squared
position error + quaternion distance against exact poses computed from the logged
physics states (`torso_frame_poses`); the dynamics' multi-step loss does not update it.
Its training / validation losses (and validation position RMSE, mean rotation error)
join every history record.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch

from mbrl_tools.core.activations import check_activation
from mbrl_tools.core.artifacts import make_metadata, parent_record, save_checkpoint
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import load_episodes
from mbrl_tools.data.sampler import SequenceBatch, SequenceSampler, split_episodes
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.precision import autocast
from mbrl_tools.core.validation import check_int, check_number, check_sizes
from mbrl_tools.models.loading import KIND, build_model
from mbrl_tools.models.ensemble import Ensemble, member_masks
from mbrl_tools.models.kinematics_model import (
    KinematicsModel,
    kinematics_errors,
    kinematics_loss,
    torso_frame_poses,
)
from mbrl_tools.models.losses import multistep_loss, one_step_nll
from mbrl_tools.models.normalizer import Normalizer, fit_normalizer
from mbrl_tools.training.loop import LoopConfig, TrainingLoop
from mbrl_tools.models.structure import ObsLayout, embodiment_groups


INTEGRATION_SCHEMES = ("midpoint", "next")


@dataclass
class TrainConfig:
    steps: int = 5000
    seq_len: int = 10
    batch_size: int = 256
    hidden: tuple[int, ...] = (256, 256)
    learning_rate: float = 1e-4
    ensemble: int = 1
    stochastic: bool = False
    validation_fraction: float = 0.1
    validation_windows: int = 1024
    eval_every: int = 250
    patience: int = 10  # evaluations without improvement before stopping; 0: never stop early
    seed: int = 0
    integration_scheme: str = "midpoint"
    kinematics_learning_rate: float = 1e-4
    precision: str = (
        "fp32"  # fp32 | bf16 | auto: bf16 autocast of the losses (mbrl_tools/core/precision.py)
    )
    compile: bool = False  # the multi-step loss (forward and backward) under torch.compile; may change on resume
    # of the group MLPs: core.activations.ACTIVATIONS. SiLU, not the paper's ELU: on the Ant walking
    # data at equal steps its open-loop errors were lower and its planner rows within their standard
    # errors, and its model step is faster (results/table1-round2/README.md, "Activation")
    activation: str = "silu"

    def __post_init__(self) -> None:
        for name, minimum in (
            ("steps", 1),
            ("seq_len", 2),
            ("batch_size", 1),
            ("ensemble", 1),
            ("validation_windows", 1),
            ("eval_every", 1),
            ("patience", 0),
            ("seed", 0),
        ):
            check_int(f"model training {name}", getattr(self, name), minimum)
        self.hidden = check_sizes("model training hidden", self.hidden)
        check_activation(self.activation)
        for name in ("learning_rate", "kinematics_learning_rate"):
            check_number(f"model training {name}", getattr(self, name), 0.0, low_open=True)
        check_number(
            "model training validation_fraction", self.validation_fraction, 0.0, 1.0, high_open=True
        )
        if self.integration_scheme not in INTEGRATION_SCHEMES:
            raise MbrlError(
                f"integration scheme must be {' or '.join(INTEGRATION_SCHEMES)}, "
                f"got {self.integration_scheme!r}"
            )

    def architecture(self) -> dict[str, Any]:
        return {
            "class": "Ensemble" if self.ensemble > 1 or self.stochastic else "StructuredDynamics",
            "hidden": list(self.hidden),
            "stochastic": self.stochastic,
            "ensemble": self.ensemble,
            "integration_scheme": self.integration_scheme,
            "activation": self.activation,
        }


@dataclass
class TrainResult:
    step: int
    best_step: int
    best_validation_loss: float
    stopped_early: bool
    history: list[dict[str, float]] = field(default_factory=list)


def kinematics_data(
    spec: TaskSpec, episodes: Sequence[Episode], device: torch.device | str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joint angles [N, nj] (as observed) and exact torso-frame body poses [N, nb, 3/4]."""
    from mbrl_tools.envs.embodiments import get_embodiment

    body = get_embodiment(spec.embodiment, spec.config.get("model_path"))
    joints = embodiment_groups(spec).joint_angles
    q = np.concatenate([e.observations[joints] for e in episodes]).astype(np.float32)
    poses = [torso_frame_poses(body, e.physics_states) for e in episodes]
    pos = np.concatenate([p for p, _ in poses]).astype(np.float32)
    quat = np.concatenate([r for _, r in poses]).astype(np.float32)
    return tuple(torch.as_tensor(x, device=device) for x in (q, pos, quat))  # type: ignore[return-value]


def batch_tensors(
    batch: SequenceBatch, layout: ObsLayout, device: torch.device | str
) -> tuple[torch.Tensor, torch.Tensor]:
    return layout.flatten(batch.observations).to(device), torch.as_tensor(
        batch.actions, device=device
    )


class Trainer:
    """The dynamics learner (a `training.loop.Trainable`): model, optimisers, samplers, RNG state.

    `initial` (path, model, metadata), from `loading.load_initial_model`: a fresh run starts
    from that model's weights and normaliser instead of a new initialisation.
    """

    def __init__(
        self,
        spec: TaskSpec,
        data_paths: Sequence[str | os.PathLike],
        config: TrainConfig,
        device: torch.device | str = "cpu",
        resume_from: dict[str, Any] | None = None,
        initial: tuple[str, torch.nn.Module, dict[str, Any]] | None = None,
    ):
        self.spec, self.config, self.device = spec, config, torch.device(device)
        from mbrl_tools.core.precision import resolve_precision

        self.precision = resolve_precision(
            config.precision, self.device
        )  # recorded in training.precision
        self.data_paths = [str(p) for p in data_paths]
        self.layout = ObsLayout.from_spec(spec)
        roles = embodiment_groups(spec)
        data = load_episodes(data_paths, spec)
        train, val = split_episodes(data.episodes, config.validation_fraction, config.seed)
        self.validation_ids = data.ids(val)
        if not val:
            raise MbrlError(
                "validation split is empty: give more episodes or a larger validation fraction"
            )
        self.num_train_episodes, self.num_val_episodes = len(train), len(val)
        self.train_sampler = SequenceSampler(train, config.seq_len, seed=config.seed)
        val_sampler = SequenceSampler(val, config.seq_len, seed=config.seed + 1)
        n_val = min(config.validation_windows, val_sampler.num_windows)
        positions = np.random.default_rng(config.seed + 1).choice(
            val_sampler.num_windows, n_val, replace=False
        )
        self.val_obs, self.val_actions = batch_tensors(
            val_sampler.windows(np.sort(positions)), self.layout, self.device
        )
        self.init_from = None if initial is None else initial[0]
        # the starting checkpoint's record, hashed once: a resumed run keeps the one it began with
        self.init_parent = None if initial is None else parent_record(initial[0], KIND)
        if resume_from is not None:
            self.normalizer = Normalizer.from_json(resume_from["metadata"]["normalizer"])
            self.init_from = resume_from["metadata"].get("training", {}).get("init_from")
            self.init_parent = next(
                (p for p in resume_from["metadata"]["parents"] if p["kind"] == KIND), None
            )
        elif initial is not None:  # its weights were fitted in its normaliser's coordinates
            self.normalizer = Normalizer.from_json(initial[2]["normalizer"])
        else:
            self.normalizer = fit_normalizer(
                train, self.layout, spec.control_dt, roles.joint_angles, roles.joint_velocities
            )
        torch.manual_seed(config.seed)
        self.model = build_model(spec, self.normalizer, config.architecture()).to(self.device)
        if initial is not None and resume_from is None:
            self.model.load_state_dict(initial[1].state_dict())
        self.kinematics: KinematicsModel | None = getattr(self.model, "kinematics", None)
        kin_params = (
            {id(p) for p in self.kinematics.parameters()} if self.kinematics is not None else set()
        )
        self.optimizer = torch.optim.Adam(
            [p for p in self.model.parameters() if id(p) not in kin_params], lr=config.learning_rate
        )
        self.kin_optimizer = None
        if self.kinematics is not None:
            self.kin_optimizer = torch.optim.Adam(
                self.kinematics.parameters(), lr=config.kinematics_learning_rate
            )
            self.kin_train = kinematics_data(spec, train, self.device)
            self.kin_val = kinematics_data(spec, val, self.device)
        self.rng = np.random.default_rng(config.seed)
        self.torch_rng = torch.Generator().manual_seed(config.seed)
        self.multistep_loss = multistep_loss
        if (
            config.compile
        ):  # one graph per member module; eager (with a warning) where compiling fails
            from mbrl_tools.models.fused_step import compile_with_fallback

            self.multistep_loss = compile_with_fallback(
                multistep_loss, None, "the eager multi-step loss"
            )
        self.model.train()
        self.loop = TrainingLoop(
            self,
            self.sample_batch,
            LoopConfig(config.steps, config.eval_every, config.patience),
            evaluate=self.evaluate,
            metric="validation_loss",
            weights=self.model.state_dict,
            checkpoint=None,
            train_key="train_loss",
        )
        if resume_from is not None:
            self.loop.restore(resume_from["state"]["resume"], resume_from["state"]["model"])

    # -- Trainable interface (mbrl_tools.training.loop) --------------------------------
    def state_dict(self) -> dict[str, Any]:
        state = {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": self.torch_rng.get_state(),
        }
        if self.kin_optimizer is not None:
            state["kinematics_optimizer"] = self.kin_optimizer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.kin_optimizer is not None:
            self.kin_optimizer.load_state_dict(state["kinematics_optimizer"])
        self.rng.bit_generator.state = state["numpy_rng"]
        self.torch_rng.set_state(state["torch_rng"])

    def sample_batch(self) -> tuple[torch.Tensor, torch.Tensor]:
        positions = self.rng.integers(
            0, self.train_sampler.num_windows, size=self.config.batch_size
        )
        return batch_tensors(self.train_sampler.windows(positions), self.layout, self.device)

    def step(self, batch: tuple[torch.Tensor, torch.Tensor]) -> dict[str, float]:
        """One Adam step of the dynamics (and one of the kinematics model, when there is one)."""
        with autocast(self.precision, self.device):
            loss = self.loss(*batch).float()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        metrics = {}
        if self.kinematics is not None:
            metrics["kinematics_train_loss"] = self.kinematics_step()
        return {"train_loss": float(loss.detach()), **metrics}

    def evaluate(self) -> dict[str, float]:
        out = {"validation_loss": self.validation_loss()}
        if self.kinematics is not None:
            out.update(self.kinematics_validation())
        return out

    def metadata(self) -> dict[str, Any]:
        cfg = asdict(self.config)
        cfg["hidden"] = list(cfg["hidden"])
        return make_metadata(
            KIND,
            self.spec.name,
            self.spec.to_json(),
            seeds={"train": self.config.seed},
            parents=[parent_record(p, "log") for p in self.data_paths]
            + ([] if self.init_parent is None else [self.init_parent]),
            architecture={
                **self.config.architecture(),
                **(
                    {"kinematics_hidden": list(self.model_kinematics_hidden())}
                    if self.kinematics
                    else {}
                ),
            },
            normalizer=self.normalizer.to_json(),
            observation_layout=[[g.name, g.size] for g in self.layout.groups],
            training={
                "config": cfg,
                "precision": self.precision,
                "step": self.loop.step,
                "best_step": self.loop.stopping.best_step,
                "best_validation_loss": self.loop.stopping.best,
                "stopped_early": self.loop.stopping.stopped,
                "train_episodes": self.num_train_episodes,
                "validation_episodes": self.validation_ids,
                "history": self.loop.history,
                "init_from": self.init_from,
            },
        )

    def model_kinematics_hidden(self) -> tuple[int, ...]:
        member = self.model.members[0] if isinstance(self.model, Ensemble) else self.model
        return member.kinematics_hidden

    def save(self, path: str | os.PathLike) -> None:
        save_checkpoint(
            path,
            self.metadata(),
            {"model": self.loop.best_state, "resume": self.loop.resume_state()},
        )

    # -- losses --------------------------------------------------------------------
    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        model, cfg = self.model, self.config
        if not isinstance(model, Ensemble):
            return self.multistep_loss(model, obs, actions, model.loss_std)
        masks = member_masks(model.size, obs.shape[0], self.torch_rng, self.device)
        total = obs.new_zeros(())
        for member, mask in zip(model.members, masks):
            if cfg.stochastic:
                total = total + one_step_nll(member, obs, actions, mask)
            else:
                idx = torch.nonzero(mask).squeeze(1)
                total = total + self.multistep_loss(member, obs[idx], actions[idx], member.loss_std)
        return total

    @torch.no_grad()
    def validation_loss(self) -> float:
        """Multi-step loss of mean predictions on the fixed validation windows (members averaged)."""
        self.model.eval()
        members = self.model.members if isinstance(self.model, Ensemble) else [self.model]
        chunks = torch.split(torch.arange(self.val_obs.shape[0], device=self.device), 512)
        losses = []
        for m in members:
            total = sum(
                float(multistep_loss(m, self.val_obs[c], self.val_actions[c], m.loss_std)) * len(c)
                for c in chunks
            )
            losses.append(total / self.val_obs.shape[0])
        self.model.train()
        return float(np.mean(losses))

    def kinematics_step(self) -> float:
        """One Adam step of the kinematics model on a random batch of training poses."""
        assert self.kinematics is not None and self.kin_optimizer is not None
        q, pos, quat = self.kin_train
        idx = torch.as_tensor(
            self.rng.integers(0, q.shape[0], size=self.config.batch_size), device=self.device
        )
        self.kin_optimizer.zero_grad(set_to_none=True)  # drops the dynamics loss's gradients too
        loss = kinematics_loss(self.kinematics, q[idx], pos[idx], quat[idx])
        loss.backward()
        self.kin_optimizer.step()
        return float(loss.detach())

    @torch.no_grad()
    def kinematics_validation(self) -> dict[str, float]:
        assert self.kinematics is not None
        q, pos, quat = self.kin_val
        self.kinematics.eval()
        out = {"kinematics_validation_loss": float(kinematics_loss(self.kinematics, q, pos, quat))}
        out.update(
            {
                f"kinematics_validation_{k}": v
                for k, v in kinematics_errors(self.kinematics, q, pos, quat).items()
            }
        )
        self.kinematics.train()
        return out

    # -- running -------------------------------------------------------------------
    def train(
        self,
        out: str | os.PathLike,
        callback: Callable[[str, dict[str, float]], None] | None = None,
    ) -> TrainResult:
        """Run until `config.steps` (total, counting resumed steps) or early stopping."""
        self.loop.checkpoint = lambda loop: self.save(out)
        self.loop.callback = callback
        self.loop.run()
        return self.result()

    def result(self) -> TrainResult:
        loop = self.loop
        return TrainResult(
            loop.step,
            loop.stopping.best_step,
            loop.stopping.best,
            loop.stopping.stopped,
            list(loop.history),
        )
