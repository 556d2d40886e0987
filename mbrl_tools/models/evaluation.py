"""Open-loop prediction error of dynamics models (`mbrl model-eval`).

From the true s_t of every evaluation window, each model is rolled out open-loop
through the logged actions for H steps; the error at each horizon step is reported

* per observation group, as an RMSE in the group's own units, and
* overall, as a normalised MSE: squared error per dimension divided by that
  dimension's variance over the evaluation data, averaged over dimensions (all groups,
  proprioceptive only, task only). 1.0 is the error of predicting the data mean.

Stochastic models (PETS members and ensembles) are scored on their mean predictions, so
the errors are reproducible and measure the model rather than its noise; an ensemble's
windows are split across its members as the planners split particles (TS-infinity).

Baselines on the same windows: `NoChange` (s_{t+k} = s_t) and `PlainMLPDynamics` (one
MLP for the whole next observation), the latter trained here with the same multi-step
loss on the model's own training episodes (or given ones).

GTTP models also report their kinematics model ("kinematics": position RMSE, mean
rotation error in degrees) on every evaluation observation, against the exact
torso-frame body poses of the logged physics states.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from mbrl_tools.data.episode import Episode
from mbrl_tools.data.sampler import SequenceSampler
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.baselines import PlainMLPDynamics
from mbrl_tools.models.dynamics_learner import kinematics_data
from mbrl_tools.models.kinematics_model import kinematics_errors
from mbrl_tools.models.losses import multistep_loss, open_loop
from mbrl_tools.models.structure import ObsLayout
from mbrl_tools.training.loop import LoopConfig, TrainingLoop

MIN_VAR = 1e-4


def evaluation_windows(
    episodes: Sequence[Episode], layout: ObsLayout, horizon: int, max_windows: int, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Observations [N, H+1, D] and actions [N, H, nu] of (up to `max_windows`) windows."""
    sampler = SequenceSampler(episodes, horizon + 1, seed=seed)
    n = sampler.num_windows
    positions = (
        np.arange(n)
        if n <= max_windows
        else np.sort(np.random.default_rng(seed).choice(n, max_windows, replace=False))
    )
    batch = sampler.windows(positions)
    return layout.flatten(batch.observations), torch.as_tensor(batch.actions)


@torch.no_grad()
def open_loop_errors(
    model,
    obs: torch.Tensor,
    actions: torch.Tensor,
    layout: ObsLayout,
    variance: torch.Tensor,
    chunk: int = 1024,
) -> dict[str, Any]:
    """Per-step errors of one model's open-loop predictions against `obs[:, 1:]` (a
    stochastic model's mean predictions)."""
    mean = {"sample": False} if getattr(model, "stochastic", False) else {}
    sq = []
    for lo in range(0, obs.shape[0], chunk):
        o, a = obs[lo : lo + chunk], actions[lo : lo + chunk]
        preds = open_loop(model, o[:, 0], a, **mean)
        sq.append((preds - o[:, 1:]).pow(2))
    err = torch.cat(sq).double()  # [N, H, D]
    mse_dim = err.mean(0)  # [H, D]
    norm = mse_dim / variance
    p = layout.proprio_size
    out: dict[str, Any] = {
        "nmse": norm.mean(1).tolist(),
        "nmse_proprio": norm[:, :p].mean(1).tolist(),
        "nmse_task": norm[:, p:].mean(1).tolist() if layout.size > p else None,
        "rmse": {
            g.name: mse_dim[:, layout.slices[g.name]].mean(1).sqrt().tolist() for g in layout.groups
        },
        "nmse_by_group": {
            g.name: norm[:, layout.slices[g.name]].mean(1).tolist() for g in layout.groups
        },
    }
    return out


class PlainMLPLearner:
    """The plain-MLP baseline as a `training.loop.Trainable`: the same multi-step loss and optimiser."""

    def __init__(
        self,
        model: PlainMLPDynamics,
        sampler: SequenceSampler,
        batch_size: int,
        learning_rate: float,
        device: torch.device | str,
    ):
        self.model, self.sampler, self.batch_size, self.device = model, sampler, batch_size, device
        self.optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)

    def sample_batch(self) -> Any:
        return self.sampler.sample(self.batch_size)

    def step(self, batch: Any) -> dict[str, float]:
        obs = self.model.layout.flatten(batch.observations).to(self.device)
        loss = multistep_loss(
            self.model, obs, torch.as_tensor(batch.actions, device=self.device), self.model.loss_std
        )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"train_loss": float(loss.detach())}

    def state_dict(self) -> dict[str, Any]:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "numpy_rng": self.sampler._rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.sampler._rng.bit_generator.state = state["numpy_rng"]


def train_plain_mlp(
    spec: TaskSpec,
    episodes: Sequence[Episode],
    steps: int,
    hidden: Sequence[int] = (256, 256),
    seq_len: int = 10,
    batch_size: int = 256,
    learning_rate: float = 1e-4,
    seed: int = 0,
    device: torch.device | str = "cpu",
    callback: Callable[[int, float], None] | None = None,
) -> PlainMLPDynamics:
    """The plain-MLP baseline, trained by the one training loop (no evaluation, no checkpoint)."""
    torch.manual_seed(seed)
    model = PlainMLPDynamics(spec, episodes, hidden).to(device)
    learner = PlainMLPLearner(
        model, SequenceSampler(episodes, seq_len, seed=seed), batch_size, learning_rate, device
    )
    report = (
        None
        if callback is None
        else (lambda kind, record: callback(int(record["step"]), record["train_loss"]))
    )
    TrainingLoop(learner, learner.sample_batch, LoopConfig(steps), callback=report).run()
    return model.eval()


def evaluate_models(
    models: Mapping[str, Any],
    spec: TaskSpec,
    episodes: Sequence[Episode],
    horizon: int = 30,
    max_windows: int = 2000,
    seed: int = 0,
    device: torch.device | str = "cpu",
) -> dict[str, Any]:
    """Per-horizon-step errors of every named model on the same evaluation windows."""
    layout = ObsLayout.from_spec(spec)
    obs, actions = evaluation_windows(episodes, layout, horizon, max_windows, seed)
    variance = obs.reshape(-1, layout.size).double().var(0).clamp(min=MIN_VAR)
    obs, actions = obs.to(device), actions.to(device)
    report = {
        "horizon": horizon,
        "windows": int(obs.shape[0]),
        "episodes": len(episodes),
        "groups": {
            g.name: ("proprioceptive" if g.proprioceptive else "task") for g in layout.groups
        },
        "models": {},
    }
    kin_data = None
    for name, model in models.items():
        report["models"][name] = open_loop_errors(model, obs, actions, layout, variance.to(device))
        kinematics = getattr(model, "kinematics", None)
        if kinematics is not None:
            if kin_data is None:
                kin_data = kinematics_data(spec, episodes, device)
            report["models"][name]["kinematics"] = kinematics_errors(kinematics, *kin_data)
    return report
