"""The structured dynamics model learned while acting (Alg. 1's model update) and its checks.

`ModelLearner` owns one `StructuredDynamics`, trained on the agent's replay batches with
the paper's open-loop multi-step loss (T = the batch's sequence length, 10 by default)
and Adam 1e-4, the offline `mbrl train-model` objective on the same `SequenceBatch`es the
critic and policy use. A from-scratch model needs normalisation statistics before its
first step: they are fitted once, on the first batch the learner sees (`normalizer_from_arrays`,
the statistics `fit_normalizer` computes over episodes, here over the batch's windows),
and travel in the model's buffers (state dict, checkpoints, actors). `--model CKPT`
starts from a trained checkpoint (its normaliser); `freeze=True` never updates it.

GTTP: the kinematics model inside the dynamics needs exact body poses from physics
states, which replay batches do not carry; it is kept as loaded (trained offline by
`mbrl train-model`) and not updated here.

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
from mbrl_tools.models.loading import build_model, load_model
from mbrl_tools.models.losses import multistep_loss, open_loop
from mbrl_tools.models.normalizer import MIN_LOSS_STD, MIN_STD, Normalizer
from mbrl_tools.models.structure import ObsLayout, embodiment_groups

HORIZONS = (1, 5, 10)


def normalizer_from_arrays(obs: np.ndarray, actions: np.ndarray, layout: ObsLayout, dt: float,
                           joint_angles: str, joint_velocities: str) -> Normalizer:
    """`fit_normalizer`'s statistics over windows: obs [B, T, D] (flat), actions [B, T-1, nu]."""
    obs = np.asarray(obs, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.float64)
    p = layout.proprio_size
    cur = obs[:, :-1].reshape(-1, obs.shape[-1])
    nxt = obs[:, 1:].reshape(-1, obs.shape[-1])
    acts = actions.reshape(-1, actions.shape[-1])
    rate = (nxt[:, :p] - cur[:, :p]) / dt
    q, qd = layout.index(joint_angles), layout.index(joint_velocities)
    rate[:, q] -= nxt[:, qd]
    inputs = np.concatenate([cur[:, :p], acts], axis=1)
    all_obs = obs.reshape(-1, obs.shape[-1])
    return Normalizer(
        input_mean=inputs.mean(0).astype(np.float32),
        input_std=np.maximum(inputs.std(0), MIN_STD).astype(np.float32),
        output_mean=rate.mean(0).astype(np.float32),
        output_std=np.maximum(rate.std(0), MIN_STD).astype(np.float32),
        loss_std=np.maximum(all_obs.std(0), MIN_LOSS_STD).astype(np.float32),
    )


def placeholder_normalizer(layout: ObsLayout, action_size: int) -> Normalizer:
    """Unit statistics: only to build a model whose buffers a state dict then overwrites."""
    p, d = layout.proprio_size, layout.size
    z, o = np.zeros, np.ones
    return Normalizer(z(p + action_size, np.float32), o(p + action_size, np.float32), z(p, np.float32),
                      o(p, np.float32), o(d, np.float32))


def build_agent_model(spec: TaskSpec, hidden: Sequence[int], normalizer: Normalizer | None = None) -> StructuredDynamics:
    """The agent's deterministic structured model (placeholder statistics when none are given)."""
    layout = ObsLayout.from_spec(spec)
    normalizer = normalizer or placeholder_normalizer(layout, spec.action_size)
    return build_model(spec, normalizer, {"class": "StructuredDynamics", "hidden": list(hidden)})


def architecture_of(model: torch.nn.Module) -> dict[str, Any]:
    if not isinstance(model, StructuredDynamics) or model.stochastic:
        raise MbrlError("the MPC agent learns a deterministic structured model (not an ensemble); "
                        "give a --model checkpoint of a single deterministic model")
    return model.architecture()


class ModelLearner:
    """Multi-step-loss Adam updates of one structured model from replay batches."""

    def __init__(self, spec: TaskSpec, hidden: Sequence[int] = (256, 256), learning_rate: float = 1e-4,
                 seed: int = 0, checkpoint: str | None = None, freeze: bool = False,
                 device: str | torch.device = "cpu"):
        self.spec, self.device = spec, torch.device(device)
        self.layout = ObsLayout.from_spec(spec)
        self.hidden, self.learning_rate, self.seed, self.freeze = tuple(hidden), float(learning_rate), seed, freeze
        self.checkpoint = checkpoint
        self.model: StructuredDynamics | None = None
        self.optimizer: torch.optim.Adam | None = None
        if checkpoint is not None:
            model, _ = load_model(checkpoint, spec, self.device)
            architecture_of(model)
            self._adopt(model)
        elif freeze:
            raise MbrlError("--freeze-model needs a --model checkpoint to freeze")

    def _adopt(self, model: StructuredDynamics) -> None:
        self.model = model.to(self.device).train()
        self.hidden = tuple(model.hidden)
        kin = {id(p) for p in model.kinematics.parameters()} if model.kinematics is not None else set()
        params = [p for p in model.parameters() if id(p) not in kin]
        if model.kinematics is not None:
            model.kinematics.requires_grad_(False)
        if self.freeze:
            model.requires_grad_(False)
        self.optimizer = torch.optim.Adam(params, lr=self.learning_rate)

    def _tensors(self, batch: SequenceBatch) -> tuple[torch.Tensor, torch.Tensor]:
        obs = self.layout.flatten(batch.observations).to(self.device, torch.float32)
        return obs, torch.as_tensor(np.asarray(batch.actions), dtype=torch.float32, device=self.device)

    @property
    def ready(self) -> bool:
        return self.model is not None

    def step(self, batch: SequenceBatch) -> dict[str, float]:
        """One Adam step of the multi-step loss (creating the model on the first batch)."""
        obs, actions = self._tensors(batch)
        if self.model is None:
            roles = embodiment_groups(self.spec)
            stats = normalizer_from_arrays(obs.cpu().numpy(), actions.cpu().numpy(), self.layout,
                                           self.spec.control_dt, roles.joint_angles, roles.joint_velocities)
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self.seed + 7919)
                model = build_agent_model(self.spec, self.hidden, stats)
            self._adopt(model)
        assert self.model is not None and self.optimizer is not None
        loss = multistep_loss(self.model, obs, actions, self.model.loss_std)
        if not torch.isfinite(loss):
            raise MbrlError(f"non-finite model loss ({float(loss)}); the update was not applied")
        if self.freeze:
            return {"model_loss": float(loss.detach())}
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"model_loss": float(loss.detach())}

    def weights(self) -> dict[str, torch.Tensor] | None:
        """CPU copies of the model's state dict (buffers included: the normaliser), or None."""
        if self.model is None:
            return None
        return {k: v.detach().to("cpu", copy=True) for k, v in self.model.state_dict().items()}

    def state_dict(self) -> dict[str, Any]:
        if self.model is None:
            return {"model": None}
        return copy.deepcopy({"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                              "hidden": list(self.hidden)})

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["model"] is None:
            self.model, self.optimizer = None, None
            return
        if self.model is None:
            self.hidden = tuple(state["hidden"])
            self._adopt(build_agent_model(self.spec, self.hidden))
        assert self.model is not None and self.optimizer is not None
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])


@torch.no_grad()
def open_loop_errors(model: torch.nn.Module, layout: ObsLayout, episodes: Sequence[Episode],
                     horizons: Sequence[int] = HORIZONS) -> dict[str, float]:
    """Loss-normalised squared error sum_d ((ŝ - s)/std_d)² after h open-loop steps, mean over
    every start of every episode long enough; NaN for a horizon no episode reaches."""
    h_max = max(horizons)
    sums = {h: 0.0 for h in horizons}
    counts = {h: 0 for h in horizons}
    was_training = model.training
    model.eval()
    for episode in episodes:
        obs = layout.flatten(episode.observations).to(torch.float32)  # [T+1, D]
        acts = torch.as_tensor(episode.actions, dtype=torch.float32)
        t = acts.shape[0]
        for h in horizons:
            starts = t - h + 1
            if starts < 1:
                continue
            steps = min(h, h_max)
            windows = torch.stack([acts[s:s + steps] for s in range(starts)])  # [N, h, nu]
            preds = open_loop(model, obs[:starts], windows)[:, -1]
            err = ((preds - obs[h:h + starts]) / model.loss_std).pow(2).sum(-1)
            sums[h] += float(err.sum())
            counts[h] += starts
    model.train(was_training)
    return {f"model_error_h{h}": (sums[h] / counts[h] if counts[h] else float("nan")) for h in horizons}
