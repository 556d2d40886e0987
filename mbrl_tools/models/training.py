"""Offline training of a dynamics model from logs (`mbrl train-model`).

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

import copy
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from mbrl_tools.artifacts import make_metadata, parent_record, save_checkpoint
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.logs import LogFile
from mbrl_tools.data.sampler import SequenceBatch, SequenceSampler, split_episodes
from mbrl_tools.envs.spec import TaskSpec
from mbrl_tools.errors import MbrlError
from mbrl_tools.models.checkpoint import KIND, build_model
from mbrl_tools.models.ensemble import Ensemble, member_masks
from mbrl_tools.models.kinematics_model import KinematicsModel, kinematics_errors, kinematics_loss, torso_frame_poses
from mbrl_tools.models.losses import multistep_loss, one_step_nll
from mbrl_tools.models.normalizer import Normalizer, fit_normalizer
from mbrl_tools.training_run import EarlyStopping, open_checkpoint_for_run
from mbrl_tools.models.structure import ObsLayout, embodiment_groups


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
    precision: str = "fp32"  # fp32 | bf16 | auto: bf16 autocast of the losses (mbrl_tools/precision.py)

    def architecture(self) -> dict[str, Any]:
        return {"class": "Ensemble" if self.ensemble > 1 or self.stochastic else "StructuredDynamics",
                "hidden": list(self.hidden), "stochastic": self.stochastic, "ensemble": self.ensemble,
                "integration_scheme": self.integration_scheme, "activation": "elu"}


@dataclass
class TrainResult:
    step: int
    best_step: int
    best_validation_loss: float
    stopped_early: bool
    history: list[dict[str, float]] = field(default_factory=list)


def load_training_data(spec: TaskSpec, paths: Sequence[str | os.PathLike]) -> list[tuple[int, Episode]]:
    """(file position, episode) for every complete episode; refuses logs that don't fit `spec`."""
    if not paths:
        raise MbrlError("no --data files given")
    out: list[tuple[int, Episode]] = []
    for i, path in enumerate(paths):
        log = LogFile(path)
        errors = spec.compatibility_errors(log.spec)
        if errors:
            raise MbrlError(f"{path}: log of task {log.task!r} does not fit task {spec.name!r}: {'; '.join(errors)}")
        out.extend((i, e) for e in log.episodes())
    if not out:
        raise MbrlError(f"no complete episodes in {', '.join(map(str, paths))}")
    return out


def split(data: list[tuple[int, Episode]], fraction: float, seed: int) -> tuple[list[Episode], list[Episode], list[list[int]]]:
    """Episode-level train/validation split; also returns validation ids [file, index]."""
    tagged = [e for _, e in data]
    ids = {id(e): [f, int(e.index)] for f, e in data}
    train, val = split_episodes(tagged, fraction, seed)
    return train, val, [ids[id(e)] for e in val]


def kinematics_data(spec: TaskSpec, episodes: Sequence[Episode],
                    device: torch.device | str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joint angles [N, nj] (as observed) and exact torso-frame body poses [N, nb, 3/4]."""
    from mbrl_tools.envs.embodiment import get_embodiment

    body = get_embodiment(spec.embodiment, spec.config.get("model_path"))
    joints = embodiment_groups(spec).joint_angles
    q = np.concatenate([e.observations[joints] for e in episodes]).astype(np.float32)
    poses = [torso_frame_poses(body, e.physics_states) for e in episodes]
    pos = np.concatenate([p for p, _ in poses]).astype(np.float32)
    quat = np.concatenate([r for _, r in poses]).astype(np.float32)
    return tuple(torch.as_tensor(x, device=device) for x in (q, pos, quat))  # type: ignore[return-value]


def batch_tensors(batch: SequenceBatch, layout: ObsLayout, device: torch.device | str) -> tuple[torch.Tensor, torch.Tensor]:
    return layout.flatten(batch.observations).to(device), torch.as_tensor(batch.actions, device=device)


class Trainer:
    """Holds the model, optimiser, samplers and RNG state of one training run."""

    def __init__(self, spec: TaskSpec, data_paths: Sequence[str | os.PathLike], config: TrainConfig,
                 device: torch.device | str = "cpu", resume_from: dict[str, Any] | None = None):
        self.spec, self.config, self.device = spec, config, torch.device(device)
        from mbrl_tools.precision import resolve_precision

        self.precision = resolve_precision(config.precision, self.device)  # recorded in training.precision
        self.data_paths = [str(p) for p in data_paths]
        self.layout = ObsLayout.from_spec(spec)
        roles = embodiment_groups(spec)
        data = load_training_data(spec, data_paths)
        train, val, self.validation_ids = split(data, config.validation_fraction, config.seed)
        if not val:
            raise MbrlError("validation split is empty: give more episodes or a larger validation fraction")
        self.num_train_episodes, self.num_val_episodes = len(train), len(val)
        self.train_sampler = SequenceSampler(train, config.seq_len, seed=config.seed)
        val_sampler = SequenceSampler(val, config.seq_len, seed=config.seed + 1)
        n_val = min(config.validation_windows, val_sampler.num_windows)
        positions = np.random.default_rng(config.seed + 1).choice(val_sampler.num_windows, n_val, replace=False)
        self.val_obs, self.val_actions = batch_tensors(val_sampler.windows(np.sort(positions)), self.layout, self.device)
        if resume_from is not None:
            self.normalizer = Normalizer.from_json(resume_from["metadata"]["normalizer"])
        else:
            self.normalizer = fit_normalizer(train, self.layout, spec.control_dt, roles.joint_angles,
                                             roles.joint_velocities)
        torch.manual_seed(config.seed)
        self.model = build_model(spec, self.normalizer, config.architecture()).to(self.device)
        self.kinematics: KinematicsModel | None = getattr(self.model, "kinematics", None)
        kin_params = {id(p) for p in self.kinematics.parameters()} if self.kinematics is not None else set()
        self.optimizer = torch.optim.Adam([p for p in self.model.parameters() if id(p) not in kin_params],
                                          lr=config.learning_rate)
        self.kin_optimizer = None
        if self.kinematics is not None:
            self.kin_optimizer = torch.optim.Adam(self.kinematics.parameters(), lr=config.kinematics_learning_rate)
            self.kin_train = kinematics_data(spec, train, self.device)
            self.kin_val = kinematics_data(spec, val, self.device)
        self.rng = np.random.default_rng(config.seed)
        self.torch_rng = torch.Generator().manual_seed(config.seed)
        self.step = 0
        self.stopping = EarlyStopping(config.patience)
        self.best_state = copy.deepcopy(self.model.state_dict())
        self.history: list[dict[str, float]] = []
        if resume_from is not None:
            self._restore(resume_from["state"])

    # -- state ---------------------------------------------------------------------
    def _restore(self, state: dict[str, Any]) -> None:
        r = state["resume"]
        self.model.load_state_dict(r["model"])
        self.optimizer.load_state_dict(r["optimizer"])
        if self.kin_optimizer is not None:
            self.kin_optimizer.load_state_dict(r["kinematics_optimizer"])
        self.rng.bit_generator.state = r["numpy_rng"]
        self.torch_rng.set_state(r["torch_rng"])
        self.step, self.history = int(r["step"]), list(r["history"])
        self.stopping = EarlyStopping.from_state(r["early_stopping"])
        self.best_state = state["model"]

    def metadata(self) -> dict[str, Any]:
        cfg = asdict(self.config)
        cfg["hidden"] = list(cfg["hidden"])
        return make_metadata(
            KIND, self.spec.name, self.spec.to_json(), seeds={"train": self.config.seed},
            parents=[parent_record(p, "log") for p in self.data_paths],
            architecture={**self.config.architecture(),
                          **({"kinematics_hidden": list(self.model_kinematics_hidden())} if self.kinematics else {})},
            normalizer=self.normalizer.to_json(),
            observation_layout=[[g.name, g.size] for g in self.layout.groups],
            training={"config": cfg, "precision": self.precision, "step": self.step, "best_step": self.stopping.best_step,
                      "best_validation_loss": self.stopping.best, "stopped_early": self.stopping.stopped,
                      "train_episodes": self.num_train_episodes, "validation_episodes": self.validation_ids,
                      "history": self.history},
        )

    def model_kinematics_hidden(self) -> tuple[int, ...]:
        member = self.model.members[0] if isinstance(self.model, Ensemble) else self.model
        return member.kinematics_hidden

    def save(self, path: str | os.PathLike) -> None:
        resume = {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                  "numpy_rng": self.rng.bit_generator.state, "torch_rng": self.torch_rng.get_state(),
                  "step": self.step, "early_stopping": self.stopping.state(), "history": self.history}
        if self.kin_optimizer is not None:
            resume["kinematics_optimizer"] = self.kin_optimizer.state_dict()
        save_checkpoint(path, self.metadata(), {"model": self.best_state, "resume": resume})

    # -- losses --------------------------------------------------------------------
    def loss(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        model, cfg = self.model, self.config
        if not isinstance(model, Ensemble):
            return multistep_loss(model, obs, actions, model.loss_std)
        masks = member_masks(model.size, obs.shape[0], self.torch_rng, self.device)
        total = obs.new_zeros(())
        for member, mask in zip(model.members, masks):
            if cfg.stochastic:
                total = total + one_step_nll(member, obs, actions, mask)
            else:
                idx = torch.nonzero(mask).squeeze(1)
                total = total + multistep_loss(member, obs[idx], actions[idx], member.loss_std)
        return total

    @torch.no_grad()
    def validation_loss(self) -> float:
        """Multi-step loss of mean predictions on the fixed validation windows (members averaged)."""
        self.model.eval()
        members = self.model.members if isinstance(self.model, Ensemble) else [self.model]
        chunks = torch.split(torch.arange(self.val_obs.shape[0], device=self.device), 512)
        losses = []
        for m in members:
            total = sum(float(multistep_loss(m, self.val_obs[c], self.val_actions[c], m.loss_std)) * len(c)
                        for c in chunks)
            losses.append(total / self.val_obs.shape[0])
        self.model.train()
        return float(np.mean(losses))

    def kinematics_step(self) -> float:
        """One Adam step of the kinematics model on a random batch of training poses."""
        assert self.kinematics is not None and self.kin_optimizer is not None
        q, pos, quat = self.kin_train
        idx = torch.as_tensor(self.rng.integers(0, q.shape[0], size=self.config.batch_size), device=self.device)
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
        out.update({f"kinematics_validation_{k}": v for k, v in kinematics_errors(self.kinematics, q, pos, quat).items()})
        self.kinematics.train()
        return out

    # -- loop ----------------------------------------------------------------------
    def train(self, out: str | os.PathLike, callback: Callable[[str, dict[str, float]], None] | None = None) -> TrainResult:
        """Run until `config.steps` (total, counting resumed steps) or early stopping."""
        cfg = self.config
        self.model.train()
        running: list[float] = []
        kin_running: list[float] = []
        while self.step < cfg.steps and not self.stopping.stopped:
            positions = self.rng.integers(0, self.train_sampler.num_windows, size=cfg.batch_size)
            obs, actions = batch_tensors(self.train_sampler.windows(positions), self.layout, self.device)
            from mbrl_tools.precision import autocast

            with autocast(self.precision, self.device):
                loss = self.loss(obs, actions).float()
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            if self.kinematics is not None:
                kin_running.append(self.kinematics_step())
            self.step += 1
            running.append(float(loss.detach()))
            if callback:
                callback("step", {"step": self.step, "train_loss": running[-1]})
            if self.step % cfg.eval_every == 0 or self.step == cfg.steps:
                val = self.validation_loss()
                record = {"step": self.step, "train_loss": float(np.mean(running)), "validation_loss": val}
                if self.kinematics is not None:
                    record["kinematics_train_loss"] = float(np.mean(kin_running))
                    record.update(self.kinematics_validation())
                running, kin_running = [], []
                self.history.append(record)
                if self.stopping.update(self.step, val):
                    self.best_state = copy.deepcopy(self.model.state_dict())
                self.save(out)
                if callback:
                    callback("eval", record)
        return self.result()

    def result(self) -> TrainResult:
        return TrainResult(self.step, self.stopping.best_step, self.stopping.best, self.stopping.stopped,
                           list(self.history))


def train_model(spec: TaskSpec, data_paths: Sequence[str | os.PathLike], out: str | os.PathLike,
                config: TrainConfig, resume: bool = False, device: torch.device | str = "cpu",
                callback: Callable[[str, dict[str, float]], None] | None = None) -> TrainResult:
    """Train (or resume training of) a dynamics model; the checkpoint lands at `out`."""
    resume_from = open_checkpoint_for_run(
        out, KIND, resume, data_paths, asdict(config), task=spec.name,
        fixed_keys=("seq_len", "batch_size", "hidden", "ensemble", "stochastic", "seed",
                    "validation_fraction", "integration_scheme"))
    trainer = Trainer(spec, data_paths, config, device, resume_from)
    if resume and trainer.step >= config.steps:
        return trainer.result()
    return trainer.train(out, callback)
