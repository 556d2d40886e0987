"""The structured dynamics model of appendix C.1 (one member).

For every proprioceptive group k, an MLP m^k sees all proprioception and the action
(normalised) and predicts a per-second rate (de-normalised with training statistics):

    s^k_{t+1} = s^k_t + m^k(s_t, a_t) * dt
    q_{t+1}   = q_t + (m^q(s_t, a_t) + qdot_{t+1}) * dt     (joint angles)

with qdot_{t+1} the model's own joint-velocity prediction, where the embodiment declares
joint angles and velocities (`structure.EMBODIMENT_GROUPS`; the Control Suite's do not, so
their models are plain per group: every group by the first line). Task groups are then
integrated in closed form (`integration.py`); for GTTP the model owns the kinematics
model (`self.kinematics`, joint angles -> torso-frame body poses) that the GTTP
integrator reads, so one state dict holds both. Observations are flat [B, D] tensors in
`ObsLayout` order. With `stochastic=True` each MLP outputs a Gaussian over its rate
(mean and bounded log-variance, in normalised units) for the PETS ablation.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from mbrl_tools.core.activations import check_activation
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.models.integration import DEFAULT_SCHEME, is_gttp, task_integrators
from mbrl_tools.models.kinematics_model import KinematicsModel
from mbrl_tools.models.networks import GroupMLP
from mbrl_tools.models.normalizer import Normalizer
from mbrl_tools.models.structure import ObsLayout, embodiment_groups

LOGVAR_MIN, LOGVAR_MAX = -10.0, 1.0


class StructuredDynamics(nn.Module):
    """s_{t+1} = m(s_t, a_t) over flat observations [B, D] and actions [B, nu]."""

    def __init__(
        self,
        spec: TaskSpec,
        normalizer: Normalizer,
        hidden: Sequence[int] = (256, 256),
        stochastic: bool = False,
        integration_scheme: str = DEFAULT_SCHEME,
        kinematics_hidden: Sequence[int] | None = None,
        activation: str = "elu",
    ):
        super().__init__()
        self.spec, self.layout = spec, ObsLayout.from_spec(spec)
        self.activation = check_activation(
            activation
        )  # of the group MLPs (the kinematics model keeps ELU)
        self.dt = float(spec.control_dt)
        self.hidden, self.stochastic = tuple(int(h) for h in hidden), bool(stochastic)
        roles = embodiment_groups(spec)
        self.kinematics: KinematicsModel | None = None
        self.kinematics_hidden = tuple(int(h) for h in (kinematics_hidden or self.hidden))
        if is_gttp(spec):
            q = self.layout.index(roles.joint_angles)
            stats = normalizer.tensors()
            bodies = self.layout.slices["target_bodies_pos"]
            self.kinematics = KinematicsModel(
                len(q),
                (bodies.stop - bodies.start) // 3,
                self.kinematics_hidden,
                stats["input_mean"][q],
                stats["input_std"][q],
            )
        self.integration_scheme = integration_scheme
        self.integrators = task_integrators(spec, integration_scheme, self.kinematics)
        p, nu = self.layout.proprio_size, spec.action_size
        sizes = [g.size for g in self.layout.proprio_groups]
        self.net = GroupMLP(
            p + nu,
            [2 * s for s in sizes] if stochastic else sizes,
            self.hidden,
            activation=self.activation,
        )
        for name, value in normalizer.tensors().items():
            self.register_buffer(name, value)
        self.register_buffer(
            "q_index", torch.as_tensor(self.layout.index(roles.joint_angles)), persistent=False
        )
        self.register_buffer(
            "qd_index", torch.as_tensor(self.layout.index(roles.joint_velocities)), persistent=False
        )
        if stochastic:
            mean_idx, lv_idx, offset = [], [], 0
            for s in sizes:
                mean_idx += range(offset, offset + s)
                lv_idx += range(offset + s, offset + 2 * s)
                offset += 2 * s
            self.register_buffer("mean_index", torch.tensor(mean_idx), persistent=False)
            self.register_buffer("logvar_index", torch.tensor(lv_idx), persistent=False)

    def set_kinematics(self, kinematics: KinematicsModel) -> None:
        """Use (e.g. share across ensemble members) another kinematics model."""
        self.kinematics = kinematics
        self.integrators = task_integrators(self.spec, self.integration_scheme, kinematics)

    def architecture(self) -> dict:
        arch = {
            "class": "StructuredDynamics",
            "hidden": list(self.hidden),
            "stochastic": self.stochastic,
            "integration_scheme": self.integration_scheme,
            "groups": [g.name for g in self.layout.proprio_groups],
            "activation": self.activation,
        }
        if self.kinematics is not None:
            arch["kinematics_hidden"] = list(self.kinematics_hidden)
        return arch

    def rate_distribution(
        self, obs: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Normalised rate predictions [B, P] (and bounded log-variances when stochastic)."""
        x = torch.cat([obs[:, : self.layout.proprio_size], action], dim=1)
        y = self.net((x - self.input_mean) / self.input_std)
        if not self.stochastic:
            return y, None
        raw = y.index_select(1, self.logvar_index)
        logvar = LOGVAR_MIN + (LOGVAR_MAX - LOGVAR_MIN) * torch.sigmoid(raw)
        return y.index_select(1, self.mean_index), logvar

    def rate_targets(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """The normalised rates that would reproduce `next_obs` exactly (one-step targets)."""
        p = self.layout.proprio_size
        rate = (next_obs[:, :p] - obs[:, :p]) / self.dt
        rate = rate.index_add(1, self.q_index, -next_obs[:, self.qd_index])
        return (rate - self.output_mean) / self.output_std

    def integrate(self, obs: torch.Tensor, rate_normalised: torch.Tensor) -> torch.Tensor:
        """Next flat observation from a normalised rate: proprio update, then task groups."""
        p = self.layout.proprio_size
        rate = rate_normalised * self.output_std + self.output_mean
        nxt = obs[:, :p] + rate * self.dt
        nxt = nxt.index_add(1, self.q_index, nxt[:, self.qd_index] * self.dt)
        if not self.integrators:
            return nxt
        cur = self.layout.unflatten(obs)
        nxt_groups = self.layout.unflatten(nxt, proprio_only=True)
        task: dict[str, torch.Tensor] = {}
        for integrator in self.integrators:
            task.update(integrator(cur, nxt_groups, self.dt))
        lead = obs.shape[0]
        parts = [nxt] + [task[g.name].reshape(lead, g.size) for g in self.layout.task_groups]
        return torch.cat(parts, dim=1)

    def step(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        sample: bool = False,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """One model step. Stochastic members sample only when `sample` (else their mean)."""
        mean, logvar = self.rate_distribution(obs, action)
        if sample and logvar is not None:
            noise = torch.randn(
                mean.shape, generator=generator, device=mean.device, dtype=mean.dtype
            )
            mean = mean + torch.exp(0.5 * logvar) * noise
        return self.integrate(obs, mean)

    forward = step
