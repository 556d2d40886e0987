"""`MPCLearner`: everything the learner of Alg. 1 trains, one update of each per `step`.

One step on a replay `SequenceBatch`:
1. the MPO(+BC) update of critic, policy and duals (`MPOLearner.step`; BC on the
   executed actions, planner actions included: this is what amortizes the planner);
2. one multi-step-loss Adam step of the dynamics model (`ModelLearner`; skipped with
   `freeze_model`, whose loss is still reported);
3. optionally (`train_proposal`) one BC step of the task-agnostic proposal ρ_ω
   (proprioception only, max log-likelihood of every executed action of the batch,
   Adam 1e-4, appendix D.5).
`last_timings` holds the split (ms) of the three parts, reported as time_*_ms metrics.

`published()` is what MPC actors load: the target policy (as MPO's actors), the model,
the target critic (for value bootstrapping), ρ and the proposal-mixture weight at the
current learner step (`schedule`, e.g. `Linear(1, 0, M)` for transfer's annealing).
"""

from __future__ import annotations

import copy
import time
from typing import Any, Sequence

import numpy as np
import torch

from mbrl_tools.agents.mpc.model_learning import ModelLearner
from mbrl_tools.agents.mpc.schedule import Constant, Schedule
from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.learner import MPOLearner
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.data.sampler import SequenceBatch
from mbrl_tools.policies.gaussian import GaussianPolicy

PROPOSAL_LR = 1e-4


class MPCLearner:
    """MPO(+BC) + model (+ task-agnostic proposal) learner (an `agents.learner.Learner`); see the
    module docstring."""

    def __init__(
        self,
        spec: TaskSpec,
        config: MPOConfig,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
        model_hidden: Sequence[int] = (256, 256),
        model_checkpoint: str | None = None,
        freeze_model: bool = False,
        train_proposal: bool = False,
        proposal_hidden: Sequence[int] = (256, 256),
        proposal_weights: dict[str, torch.Tensor] | None = None,
        proposal_schedule: Schedule = Constant(0.0),
        model_lr: float = 1e-4,
        publish_critic: bool = False,
        replay_size: int = 1_000_000,
        batch_size: int = 256,
    ):
        self.spec, self.config, self.device = spec, config, torch.device(device)
        self.mpo = MPOLearner(spec, config, device=device, precision=precision)
        self.models = ModelLearner(
            spec,
            model_hidden,
            model_lr,
            seed=config.seed,
            checkpoint=model_checkpoint,
            freeze=freeze_model,
            device=device,
            capacity=replay_size,
            batch_size=batch_size,
        )
        self.train_proposal, self.schedule, self.publish_critic = (
            train_proposal,
            proposal_schedule,
            publish_critic,
        )
        self.task_proposal: GaussianPolicy | None = None
        self.proposal_opt: torch.optim.Adam | None = None
        if train_proposal or proposal_weights is not None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(config.seed + 104729)
                self.task_proposal = GaussianPolicy.proposal(spec, proposal_hidden).to(self.device)
            if proposal_weights is not None:
                self.task_proposal.load_state_dict(
                    {k: v.to(self.device) for k, v in proposal_weights.items()}
                )
            if train_proposal:
                self.proposal_opt = torch.optim.Adam(
                    self.task_proposal.parameters(), lr=PROPOSAL_LR
                )
            else:
                self.task_proposal.requires_grad_(False)
        self.last_timings: dict[str, float] = {}

    def enable_compile(self) -> None:
        """The MPO learner's compiled target critic (see `MPOLearner.enable_compile`) and the
        model learner's compiled multi-step loss (`ModelLearner.enable_compile`)."""
        self.mpo.enable_compile()
        self.models.enable_compile()

    # the Learner surface (agents/learner.py), the MPO parts from the MPO learner
    @property
    def steps(self) -> int:
        return self.mpo.steps

    @property
    def policy(self) -> GaussianPolicy:
        return self.mpo.policy

    @property
    def target_policy(self) -> GaussianPolicy:
        return self.mpo.target_policy

    def actor_weights(self) -> dict[str, torch.Tensor]:
        return self.mpo.actor_weights()

    def dynamics(self) -> ModelLearner:
        """The model learner (its `model` is None until the model exists)."""
        return self.models

    def observe_episode(self, episode: Any) -> None:
        """Every episode that enters the replay (GTTP: its exact poses train the kinematics model)."""
        self.models.observe_episode(episode)

    def step(self, batch: SequenceBatch) -> dict[str, float]:
        clock = time.perf_counter
        t0 = clock()
        metrics = self.mpo.step(batch)
        t1 = clock()
        metrics.update(self.models.step(batch))
        t2 = clock()
        if self.proposal_opt is not None:
            metrics["proposal_nll"] = self._proposal_step(batch)
        t3 = clock()
        self.last_timings = {"mpo": t1 - t0, "model": t2 - t1, "proposal": t3 - t2}
        metrics.update(
            {
                "time_mpo_ms": 1e3 * (t1 - t0),
                "time_model_ms": 1e3 * (t2 - t1),
                "time_proposal_ms": 1e3 * (t3 - t2),
                "proposal_weight": self.schedule(self.steps),
            }
        )
        return metrics

    def _proposal_step(self, batch: SequenceBatch) -> float:
        assert self.task_proposal is not None and self.proposal_opt is not None
        obs = {
            g: torch.as_tensor(
                np.asarray(batch.observations[g])[:, :-1], dtype=torch.float32, device=self.device
            )
            for g in self.task_proposal.groups
        }
        actions = torch.as_tensor(
            np.asarray(batch.actions), dtype=torch.float32, device=self.device
        )
        loss = -self.task_proposal.log_prob(obs, actions).mean()
        if not torch.isfinite(loss):
            raise MbrlError(
                f"non-finite proposal BC loss ({float(loss)}) at learner step {self.steps}"
            )
        self.proposal_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.proposal_opt.step()
        return float(loss.detach())

    # ------------------------------------------------------------------ publishing

    def model_architecture(self) -> dict[str, Any] | None:
        return None if self.models.model is None else self.models.model.architecture()

    def proposal_weights(self) -> dict[str, torch.Tensor] | None:
        if self.task_proposal is None:
            return None
        return {
            k: v.detach().to("cpu", copy=True) for k, v in self.task_proposal.state_dict().items()
        }

    def published(self) -> dict[str, Any]:
        """What MPC actors load (CPU copies)."""
        critic = None
        if self.publish_critic:
            critic = {
                k: v.detach().to("cpu", copy=True)
                for k, v in self.mpo.target_critic.state_dict().items()
            }
        return {
            "policy": self.mpo.actor_weights(),
            "model": self.models.weights(),
            "model_architecture": self.model_architecture(),
            "critic": critic,
            "proposal": self.proposal_weights(),
            "proposal_weight": self.schedule(self.steps),
        }

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict[str, Any]:
        state = {"mpo": self.mpo.state_dict(), "model": self.models.state_dict(), "proposal": None}
        if self.task_proposal is not None:
            state["proposal"] = copy.deepcopy(
                {
                    "policy": self.task_proposal.state_dict(),
                    "optimizer": self.proposal_opt.state_dict()
                    if self.proposal_opt is not None
                    else None,
                }
            )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for key in ("mpo", "model", "proposal"):
            if key not in state:
                raise MbrlError(
                    f"MPC learner state is missing {key!r} (is it an MPO run's checkpoint?)"
                )
        self.mpo.load_state_dict(state["mpo"])
        self.models.load_state_dict(state["model"])
        if (state["proposal"] is None) != (self.task_proposal is None):
            raise MbrlError("MPC learner state and options disagree on the task-agnostic proposal")
        if self.task_proposal is not None:
            self.task_proposal.load_state_dict(state["proposal"]["policy"])
            if self.proposal_opt is not None and state["proposal"]["optimizer"] is not None:
                self.proposal_opt.load_state_dict(state["proposal"]["optimizer"])
