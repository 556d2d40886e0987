"""The structured dynamics model learned while acting (Alg. 1's model update) and its checks.

`ModelLearner` owns one `StructuredDynamics`, trained on the agent's replay batches with
the paper's open-loop multi-step loss (T = the batch's sequence length, 10 by default)
and Adam 1e-4, the offline `mbrl train-model` objective on the same `SequenceBatch`es the
critic and policy use. A from-scratch model needs normalisation statistics before its
first step: they are fitted once, on the first batch the learner sees (`normalizer_from_arrays`,
the statistics `fit_normalizer` computes over episodes, here over the batch's windows),
and travel in the model's buffers (state dict, checkpoints, actors). `--model CKPT`
starts from a trained checkpoint (its normaliser); `freeze=True` never updates it.

GTTP: the kinematics model inside the dynamics (joint angles -> torso-frame body poses)
trains beside it, as in `mbrl train-model`: its own Adam (1e-4), one step per learner
step on a batch of exact poses computed from the physics states of the episodes the
run has seen (`observe_episode`; replay batches carry no physics states). The pose pool
drops whole episodes oldest first like the replay (`capacity` transitions), so a resumed
run that re-observes the replay's episodes has the same pool.

`open_loop_errors` is the validation metric: from every start of an episode, roll the
model open-loop through the logged actions and report the loss-normalised squared error
at horizons 1, 5, 10 (mean over starts).
"""

from __future__ import annotations

import copy
from typing import Any, Sequence

import numpy as np
import torch

from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.data.episode import Episode
from mbrl_tools.data.sampler import SequenceBatch
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.dynamics_learner import kinematics_data
from mbrl_tools.models.kinematics_model import kinematics_loss
from mbrl_tools.models.loading import build_model, load_model
from mbrl_tools.models.losses import multistep_loss, open_loop
from mbrl_tools.models.normalizer import MIN_LOSS_STD, Normalizer, normalizer_statistics
from mbrl_tools.models.structure import ObsLayout, embodiment_groups

HORIZONS = (1, 5, 10)


def normalizer_from_arrays(
    obs: np.ndarray,
    actions: np.ndarray,
    layout: ObsLayout,
    dt: float,
    joint_angles: str,
    joint_velocities: str,
) -> Normalizer:
    """`fit_normalizer`'s statistics over windows: obs [B, T, D] (flat), actions [B, T-1, nu]."""
    obs = np.asarray(obs, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.float64)
    cur = obs[:, :-1].reshape(-1, obs.shape[-1])
    nxt = obs[:, 1:].reshape(-1, obs.shape[-1])
    return normalizer_statistics(
        cur,
        nxt,
        actions.reshape(-1, actions.shape[-1]),
        obs.reshape(-1, obs.shape[-1]),
        layout,
        dt,
        joint_angles,
        joint_velocities,
    )


def placeholder_normalizer(layout: ObsLayout, action_size: int) -> Normalizer:
    """Unit statistics: only to build a model whose buffers a state dict then overwrites."""
    p, d = layout.proprio_size, layout.size
    z, o = np.zeros, np.ones
    return Normalizer(
        z(p + action_size, np.float32),
        o(p + action_size, np.float32),
        z(p, np.float32),
        o(p, np.float32),
        o(d, np.float32),
    )


def build_agent_model(
    spec: TaskSpec,
    hidden: Sequence[int],
    normalizer: Normalizer | None = None,
    architecture: dict[str, Any] | None = None,
) -> StructuredDynamics:
    """The agent's deterministic structured model (placeholder statistics when none are given):
    the default one of `hidden`, or a recorded `architecture` (a --model checkpoint's integration
    scheme and kinematics sizes)."""
    layout = ObsLayout.from_spec(spec)
    normalizer = normalizer or placeholder_normalizer(layout, spec.action_size)
    return build_model(
        spec,
        normalizer,
        dict(architecture)
        if architecture is not None
        else {"class": "StructuredDynamics", "hidden": list(hidden)},
    )


def model_from_state(spec: TaskSpec, state: dict[str, Any]) -> StructuredDynamics:
    """The model a `ModelLearner.state_dict()` holds, rebuilt with its recorded architecture
    (states saved before it was recorded: the default architecture of their hidden sizes)."""
    model = build_agent_model(spec, tuple(state["hidden"]), architecture=state.get("architecture"))
    model.load_state_dict(state["model"])
    return model


def architecture_of(model: torch.nn.Module) -> dict[str, Any]:
    if not isinstance(model, StructuredDynamics) or model.stochastic:
        raise MbrlError(
            "the MPC agent learns a deterministic structured model (not an ensemble); "
            "give a --model checkpoint of a single deterministic model"
        )
    return model.architecture()


class ModelLearner:
    """Multi-step-loss Adam updates of one structured model from replay batches."""

    def __init__(
        self,
        spec: TaskSpec,
        hidden: Sequence[int] = (256, 256),
        learning_rate: float = 1e-4,
        seed: int = 0,
        checkpoint: str | None = None,
        freeze: bool = False,
        device: str | torch.device = "cpu",
        capacity: int = 1_000_000,
        batch_size: int = 256,
    ):
        self.spec, self.device = spec, torch.device(device)
        self.layout = ObsLayout.from_spec(spec)
        self.hidden, self.learning_rate, self.seed, self.freeze = (
            tuple(hidden),
            float(learning_rate),
            seed,
            freeze,
        )
        self.checkpoint = checkpoint
        self.multistep_loss = multistep_loss  # `enable_compile` swaps in the compiled one
        # --freeze-model with task groups the source lacked: their refit scales, kept beside the
        # model (whose buffers stay bit-identical) for the reported loss and errors only
        self.report_loss_std: torch.Tensor | None = None
        self.model: StructuredDynamics | None = None
        self.optimizer: torch.optim.Adam | None = None
        self.kin_optimizer: torch.optim.Adam | None = None
        self.capacity, self.batch_size = int(capacity), int(batch_size)
        self._poses: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self._pool: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
        self.kin_generator = torch.Generator().manual_seed(seed + 31)
        self.refit_loss_std: list[str] = []
        # A transferred model whose kinematics model is new (`loading.transfer_model`: walking
        # source, GTTP target) trains it from the target's poses even under --freeze-model.
        self.train_kinematics = not freeze
        if checkpoint is not None:
            model, meta = load_model(checkpoint, spec, self.device)
            self.train_kinematics = not freeze or meta.get("kinematics_trained") is False
            self.refit_loss_std = list(
                meta.get("loss_std_refit") or []
            )  # a transferred model's new task groups
            architecture_of(model)
            self._adopt(model)
        elif freeze:
            raise MbrlError("--freeze-model needs a --model checkpoint to freeze")

    def _adopt(self, model: StructuredDynamics) -> None:
        self.model = model.to(self.device).train()
        self.hidden = tuple(model.hidden)
        kin = (
            {id(p) for p in model.kinematics.parameters()}
            if model.kinematics is not None
            else set()
        )
        params = [p for p in model.parameters() if id(p) not in kin]
        if self.freeze:
            model.requires_grad_(False)
        self.optimizer = torch.optim.Adam(params, lr=self.learning_rate)
        if model.kinematics is not None and self.train_kinematics:
            model.kinematics.requires_grad_(True)
            self.kin_optimizer = torch.optim.Adam(
                model.kinematics.parameters(), lr=self.learning_rate
            )

    def _tensors(self, batch: SequenceBatch) -> tuple[torch.Tensor, torch.Tensor]:
        obs = self.layout.flatten(batch.observations).to(self.device, torch.float32)
        return obs, torch.as_tensor(
            np.asarray(batch.actions), dtype=torch.float32, device=self.device
        )

    def enable_compile(self) -> None:
        """The multi-step loss (forward and backward) under torch.compile (eager where compiling
        fails, with a warning); fp32 as before. ~1.45x per loss step measured (Ant, 256-256)."""
        from mbrl_tools.models.fused_step import compile_with_fallback

        self.multistep_loss = compile_with_fallback(
            multistep_loss, None, "the eager multi-step loss"
        )

    @property
    def ready(self) -> bool:
        return self.model is not None

    def step(self, batch: SequenceBatch) -> dict[str, float]:
        """One Adam step of the multi-step loss (creating the model on the first batch)."""
        obs, actions = self._tensors(batch)
        if self.model is None:
            roles = embodiment_groups(self.spec)
            stats = normalizer_from_arrays(
                obs.cpu().numpy(),
                actions.cpu().numpy(),
                self.layout,
                self.spec.control_dt,
                roles.joint_angles,
                roles.joint_velocities,
            )
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.seed + 7919)
                model = build_agent_model(self.spec, self.hidden, stats)
            self._adopt(model)
        assert self.model is not None and self.optimizer is not None
        if self.refit_loss_std:
            self._refit_loss_std(obs)
        loss = self.multistep_loss(self.model, obs, actions, self.loss_std())
        if not torch.isfinite(loss):
            raise MbrlError(f"non-finite model loss ({float(loss)}); the update was not applied")
        if self.freeze:
            return {"model_loss": float(loss.detach()), **self._kinematics_step()}
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"model_loss": float(loss.detach()), **self._kinematics_step()}

    def loss_std(self) -> torch.Tensor:
        """Per-dimension weights of the model's loss and open-loop errors: the model's own, or a
        frozen transferred model's refit ones (`report_loss_std`), so that +Frozen rows report
        errors on the same scale as +Finetune and from-scratch rows."""
        assert self.model is not None
        return self.report_loss_std if self.report_loss_std is not None else self.model.loss_std

    def _refit_loss_std(self, obs: torch.Tensor) -> None:
        """A transferred model's placeholder task-group loss scales := this batch's std
        (floored as `normalizer_statistics` floors them), once: into the model's buffer, or,
        when it is frozen (bit-identical, buffers too), into `report_loss_std` beside it."""
        assert self.model is not None
        std = obs.reshape(-1, obs.shape[-1]).to(torch.float64).std(0)
        with torch.no_grad():
            target = self.model.loss_std
            if self.freeze:
                target = self.report_loss_std = self.model.loss_std.detach().clone()
            for name in self.refit_loss_std:
                part = self.layout.slices[name]
                target[part] = std[part].clamp_min(MIN_LOSS_STD).to(target.dtype)
        self.refit_loss_std = []

    # -- GTTP: the kinematics model -------------------------------------------------
    def observe_episode(self, episode: Episode) -> None:
        """Add an episode's exact torso-frame poses to the kinematics pool (GTTP only)."""
        from mbrl_tools.models.integration import is_gttp

        if not is_gttp(self.spec):
            return
        self._poses.append(kinematics_data(self.spec, [episode], self.device))
        total = sum(p[0].shape[0] for p in self._poses)
        while len(self._poses) > 1 and total > self.capacity:
            total -= self._poses.pop(0)[0].shape[0]
        self._pool = None

    def _kinematics_step(self) -> dict[str, float]:
        model = self.model
        if (
            model is None
            or model.kinematics is None
            or self.kin_optimizer is None
            or not self._poses
        ):
            return {}
        if self._pool is None:
            self._pool = tuple(torch.cat([p[i] for p in self._poses]) for i in range(3))  # type: ignore[assignment]
        q, pos, quat = self._pool
        idx = torch.randint(q.shape[0], (self.batch_size,), generator=self.kin_generator).to(
            self.device
        )
        self.kin_optimizer.zero_grad(set_to_none=True)
        loss = kinematics_loss(model.kinematics, q[idx], pos[idx], quat[idx])
        if not torch.isfinite(loss):
            raise MbrlError(
                f"non-finite kinematics loss ({float(loss)}); the update was not applied"
            )
        loss.backward()
        self.kin_optimizer.step()
        return {"kinematics_loss": float(loss.detach())}

    def weights(self) -> dict[str, torch.Tensor] | None:
        """CPU copies of the model's state dict (buffers included: the normaliser), or None."""
        if self.model is None:
            return None
        return {k: v.detach().to("cpu", copy=True) for k, v in self.model.state_dict().items()}

    def state_dict(self) -> dict[str, Any]:
        if self.model is None:
            return {"model": None}
        return copy.deepcopy(
            {
                "model": self.model.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "refit_loss_std": list(self.refit_loss_std),
                "architecture": self.model.architecture(),
                "report_loss_std": self.report_loss_std,
                "hidden": list(self.hidden),
                "kin_generator": self.kin_generator.get_state(),
                "kin_optimizer": (
                    self.kin_optimizer.state_dict() if self.kin_optimizer is not None else None
                ),
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["model"] is None:
            self.model, self.optimizer = None, None
            return
        if self.model is None:
            self.hidden = tuple(state["hidden"])
            self._adopt(
                build_agent_model(self.spec, self.hidden, architecture=state.get("architecture"))
            )
        assert self.model is not None and self.optimizer is not None
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        if "refit_loss_std" in state:
            self.refit_loss_std = list(state["refit_loss_std"])
        if state.get("report_loss_std") is not None:
            self.report_loss_std = state["report_loss_std"].to(self.device)
        if state.get("kin_generator") is not None:
            self.kin_generator.set_state(state["kin_generator"])
        if self.kin_optimizer is not None and state.get("kin_optimizer") is not None:
            self.kin_optimizer.load_state_dict(state["kin_optimizer"])


@torch.no_grad()
def open_loop_errors(
    model: torch.nn.Module,
    layout: ObsLayout,
    episodes: Sequence[Episode],
    horizons: Sequence[int] = HORIZONS,
    loss_std: torch.Tensor | None = None,
) -> dict[str, float]:
    """Loss-normalised squared error sum_d ((ŝ - s)/std_d)² after h open-loop steps, mean over
    every start of every episode long enough; NaN for a horizon no episode reaches. std: the
    model's loss_std unless `loss_std` is given (`ModelLearner.loss_std()`)."""
    sums = {h: 0.0 for h in horizons}
    counts = {h: 0 for h in horizons}
    was_training = model.training
    model.eval()
    loss_std = model.loss_std if loss_std is None else loss_std
    device = loss_std.device
    for episode in episodes:
        obs = layout.flatten(episode.observations).to(device, torch.float32)  # [T+1, D]
        acts = torch.as_tensor(episode.actions, dtype=torch.float32, device=device)
        t = acts.shape[0]
        for h in horizons:
            starts = t - h + 1
            if starts < 1:
                continue
            windows = torch.stack([acts[s : s + h] for s in range(starts)])  # [N, h, nu]
            preds = open_loop(model, obs[:starts], windows)[:, -1]
            err = ((preds - obs[h : h + starts]) / loss_std).pow(2).sum(-1)
            sums[h] += float(err.sum())
            counts[h] += starts
    model.train(was_training)
    return {
        f"model_error_h{h}": (sums[h] / counts[h] if counts[h] else float("nan")) for h in horizons
    }
