"""`MPOLearner`: one MPO(+BC) update of policy, distributional critic and duals per `step`.

One step on a `SequenceBatch` (B sequences of T observations, T-1 actions):
1. Targets (no gradient): the target policy at all T observations samples N actions per
   state (the learner's own torch.Generator); the target critic's mean Q at them gives
   V_t = mean_i Q(o_t, a_i); the target critic at the executed actions gives Q_t; the
   target policy's log-probs of the executed actions and the stored behaviour log-probs
   give the Retrace traces; `retrace_targets` gives G_t for t = 0..T-2.
2. Critic: cross-entropy of the online critic's logits at (o_t, a_t), t = 0..T-2, against
   two_hot(G_t) on the task's support (targets outside are clipped and counted).
3. Policy improvement on the states o_0..o_{T-2} (the ones with an executed action, so
   MPO and BC see the same states; o_{T-1} can be a terminal observation and only
   serves the bootstrap), with the same N target-policy samples and target-critic Q as
   the V bootstrap (as Acme): E-step weights and temperature loss, decoupled M-step
   with per-dimension KL constraints, BC on the executed actions. The policy's loss is
   α (L_π + L_KL) + β L_BC; the duals' is L_η + L_α.
4. Checks, then updates: every loss must be finite (MbrlError naming it otherwise,
   before any parameter changes); separate Adam optimisers (policy, critic, duals), each
   clipped to a global gradient norm of `grad_clip` (Acme: 40); θ clipped at -18; hard
   target copies every `target_update_period` steps.

Actors act with the TARGET policy (`actor_weights`), as Acme's actors do: Retrace's π is
the target policy, so data from the current actors has c = λ exactly and the traces are
not cut by the online policy drifting between target copies. The behaviour log-prob μ is
whatever the actor recorded for the executed action (for planner actions the actor
decides what to store; a non-finite value cuts the trace, see `retrace`).

Precision "bf16" runs the critic forwards under torch.autocast(bfloat16); the policy
forwards (cheap, and the KL constraints of 1e-5 need fp32 stds), all losses, Retrace
and the optimisers stay fp32.
"""

from __future__ import annotations

import copy
import time
import warnings
from typing import Any

import numpy as np
import torch

from mbrl_tools.agents.mpo import losses as L
from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.networks import (
    DistributionalCritic,
    critic_support,
    flat_observation,
    make_policy,
)
from mbrl_tools.agents.mpo.retrace import retrace_targets
from mbrl_tools.data.sampler import SequenceBatch
from mbrl_tools.core.spec import TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.core.torch_compile import torch_compile
from mbrl_tools.policies.gaussian import GaussianPolicy, gaussian_log_prob

PRECISIONS = ("fp32", "bf16")


class MPOLearner:
    """MPO(+BC) learner (an `agents.learner.Learner`); see the module docstring for what one `step` does."""

    def __init__(
        self,
        spec: TaskSpec,
        config: MPOConfig,
        device: str | torch.device = "cpu",
        precision: str = "fp32",
    ):
        if precision not in PRECISIONS:
            raise MbrlError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        self.spec = spec
        self.config = config
        self.device = torch.device(device)
        self.precision = precision
        support = critic_support(
            spec,
            config.discount,
            bins=config.critic_bins,
            v_min=config.critic_v_min,
            v_max=config.critic_v_max,
        )
        with torch.random.fork_rng(devices=[]):  # deterministic init, global RNG untouched
            torch.manual_seed(config.seed)
            self.policy: GaussianPolicy = make_policy(spec, config.policy_hidden).to(self.device)
            self.critic = DistributionalCritic(
                spec,
                support,
                config.critic_hidden,
                config.critic_init_value,
                config.critic_clip_actions,
            ).to(self.device)
        self.target_policy = copy.deepcopy(self.policy).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        nu = spec.action_size
        f32 = dict(dtype=torch.float32, device=self.device)
        self.log_temperature = torch.nn.Parameter(
            torch.full((1,), config.init_log_temperature, **f32)
        )
        self.log_alpha_mean = torch.nn.Parameter(
            torch.full((nu,), config.init_log_alpha_mean, **f32)
        )
        self.log_alpha_std = torch.nn.Parameter(torch.full((nu,), config.init_log_alpha_std, **f32))
        self._duals = [self.log_temperature, self.log_alpha_mean, self.log_alpha_std]
        self.policy_opt = torch.optim.Adam(self.policy.parameters(), lr=config.policy_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr)
        self.dual_opt = torch.optim.Adam(self._duals, lr=config.dual_lr)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(config.seed)
        self.steps = 0
        self.last_timings: dict[str, float] = {}
        self._warned_support = False
        self.compiled = False
        self._target_q_fn = self._target_q_eager

    def enable_compile(self) -> None:
        """Evaluate the target critic (the N-sample Q of the targets, most of a step) under
        torch.compile: inductor fuses bias, ELU and softmax (measured 1.3-1.45x per learner step
        in CPU time, bf16, small preset, B 64 and 256). Results differ from eager in rounding
        only; a run stays deterministic for a fixed setting. Eager where compiling fails."""
        try:
            self._target_q_fn = torch_compile(self._target_q_eager, dynamic=False)
        except Exception as exc:  # noqa: BLE001 - no compiler backend: stay eager, say so
            warnings.warn(
                f"torch.compile unavailable ({type(exc).__name__}: {exc}); the learner runs eager",
                stacklevel=2,
            )
            return
        self.compiled = True

    def _target_q_eager(self, obs_flat: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Q = mean of the target critic's distribution at (o, a) (a may carry a leading sample dim)."""
        return self.target_critic.mean(self._critic_logits(self.target_critic, obs_flat, actions))

    def _target_q(self, obs_flat: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        try:
            return self._target_q_fn(obs_flat, actions)
        except Exception as exc:  # noqa: BLE001 - a backend failing at the first call (no C++ compiler)
            if not self.compiled:
                raise
            warnings.warn(
                f"torch.compile failed ({type(exc).__name__}); the learner runs eager", stacklevel=2
            )
            self.compiled, self._target_q_fn = False, self._target_q_eager
            return self._target_q_eager(obs_flat, actions)

    @property
    def support(self) -> torch.Tensor:
        return self.critic.support

    # ------------------------------------------------------------------ helpers

    def _autocast(self):
        return torch.autocast(
            self.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"
        )

    def _tensors(self, batch: SequenceBatch) -> dict[str, Any]:
        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=self.device)

        obs = {g.name: t(batch.observations[g.name]) for g in self.spec.observation_groups}
        b, steps = batch.actions.shape[:2]
        for name, value in obs.items():
            if value.shape[:2] != (b, steps + 1):
                raise MbrlError(
                    f"batch: observation {name!r} has leading shape {tuple(value.shape[:2])}, "
                    f"expected {(b, steps + 1)} (T observations for T-1 actions)"
                )
        return {
            "obs": obs,
            "actions": t(batch.actions),
            "rewards": t(batch.rewards),
            "discounts": t(batch.discounts),
            "log_mu": t(batch.log_probs),
        }

    def _critic_logits(
        self, critic: DistributionalCritic, obs_flat: torch.Tensor, actions: torch.Tensor
    ) -> torch.Tensor:
        with self._autocast():
            return critic(obs_flat, actions).float()

    @staticmethod
    def _check(name: str, value: torch.Tensor, step: int) -> None:
        if not torch.isfinite(value).all():
            raise MbrlError(
                f"non-finite {name} ({value.detach().float().reshape(-1)[0].item()}) at learner "
                f"step {step}; the update was not applied"
            )

    # ------------------------------------------------------------------ one update

    def step(self, batch: SequenceBatch) -> dict[str, float]:
        """One update of critic, policy and duals on `batch`; returns metrics (floats)."""
        cfg = self.config
        clock = time.perf_counter
        timings: dict[str, float] = {}
        t0 = clock()
        data = self._tensors(batch)
        obs, actions = data["obs"], data["actions"]
        obs_flat = flat_observation(self.spec, obs, 2)  # [B, T, D]
        obs_now = {k: v[:, :-1] for k, v in obs.items()}  # o_0..o_{T-2}
        n = cfg.num_samples

        # 1. targets (no gradient)
        with torch.no_grad():
            t_mean, t_std = self.target_policy(obs)  # [B, T, nu]
            noise = torch.randn((n, *t_mean.shape), generator=self.generator, device=self.device)
            sampled = t_mean + t_std * noise  # [N, B, T, nu]
            q_sampled = self._target_q(obs_flat, sampled)
            values = q_sampled.mean(0)  # [B, T]
            q_exec = self._target_q(obs_flat[:, :-1], actions)
            log_pi = gaussian_log_prob(t_mean[:, :-1], t_std[:, :-1], actions)
            timings["targets"] = clock() - t0
            t1 = clock()
            targets, traces = retrace_targets(
                data["rewards"],
                data["discounts"],
                q_exec,
                values,
                log_pi,
                data["log_mu"],
                cfg.discount,
                cfg.retrace_lambda,
            )
            clipped = L.clipped_fraction(targets, self.support)
            timings["retrace"] = clock() - t1

        # 2. critic
        t1 = clock()
        logits = self._critic_logits(self.critic, obs_flat[:, :-1], actions)  # [B, T-1, K]
        critic_loss = L.categorical_td_loss(logits, targets, self.support)
        timings["critic"] = clock() - t1
        self._check("critic loss", critic_loss, self.steps)

        # 3. policy improvement on o_0..o_{T-2}
        t1 = clock()
        o_mean, o_std = self.policy(obs_now)  # [B, T-1, nu]
        nu = o_mean.shape[-1]
        flat = lambda x: x.reshape(-1, nu)  # noqa: E731  [B(T-1), nu]
        a_imp = sampled[:, :, :-1].reshape(n, -1, nu)
        q_imp = q_sampled[:, :, :-1].reshape(n, -1)
        temperature = L.dual_value(self.log_temperature)
        alpha_mean, alpha_std = L.dual_value(self.log_alpha_mean), L.dual_value(self.log_alpha_std)
        weights, temperature_loss = L.mpo_estep(q_imp, temperature, cfg.epsilon)
        pl = L.mpo_policy_loss(
            flat(o_mean),
            flat(o_std),
            flat(t_mean[:, :-1]),
            flat(t_std[:, :-1]),
            a_imp,
            weights,
            alpha_mean,
            alpha_std,
            cfg.epsilon_mean,
            cfg.epsilon_std,
        )
        bc = L.bc_loss(o_mean, o_std, actions)
        policy_total = cfg.alpha * (pl.policy + pl.kl_penalty) + cfg.bc_weight * bc
        dual_total = temperature_loss + pl.alpha
        timings["policy"] = clock() - t1
        for name, value in (
            ("MPO policy loss", pl.policy),
            ("KL penalty", pl.kl_penalty),
            ("BC loss", bc),
            ("temperature loss", temperature_loss),
            ("KL dual loss", pl.alpha),
        ):
            self._check(name, value, self.steps)

        # 4. gradients, checks, updates
        t1 = clock()
        for opt in (self.policy_opt, self.critic_opt, self.dual_opt):
            opt.zero_grad(set_to_none=True)
        (critic_loss + policy_total + dual_total).backward()
        norms = {}
        for name, params in (
            ("critic", list(self.critic.parameters())),
            ("policy", list(self.policy.parameters())),
            ("duals", self._duals),
        ):
            max_norm = cfg.grad_clip if cfg.grad_clip > 0 else float("inf")
            norms[name] = torch.nn.utils.clip_grad_norm_(params, max_norm)
            self._check(f"{name} gradient norm", norms[name], self.steps)
        self.critic_opt.step()
        self.policy_opt.step()
        self.dual_opt.step()
        with torch.no_grad():
            for theta in self._duals:
                theta.clamp_(min=L.DUAL_MIN_THETA)
        self.steps += 1
        if self.steps % cfg.target_update_period == 0:
            self.target_policy.load_state_dict(self.policy.state_dict())
            self.target_critic.load_state_dict(self.critic.state_dict())
        timings["optimizer"] = clock() - t1
        timings["total"] = clock() - t0
        self.last_timings = timings

        clipped_value = float(clipped)
        if clipped_value > 0 and not self._warned_support:
            self._warned_support = True
            lo, hi = float(self.support[0]), float(self.support[-1])
            warnings.warn(
                f"critic support [{lo:g}, {hi:g}] clips {clipped_value:.1%} of the Retrace targets "
                f"(range {float(targets.min()):.4g}..{float(targets.max()):.4g}); set critic_v_min/"
                f"critic_v_max to fit this task (reported as support_clipped_fraction)",
                stacklevel=2,
            )
        with torch.no_grad():
            q_online = self.critic.mean(logits.detach())
            metrics = {
                "critic_loss": critic_loss,
                "policy_loss": pl.policy,
                "kl_penalty_loss": pl.kl_penalty,
                "bc_loss": bc,
                "temperature_loss": temperature_loss,
                "alpha_loss": pl.alpha,
                "policy_total_loss": policy_total,
                "temperature": temperature,
                "alpha_mean": alpha_mean.mean(),
                "alpha_std": alpha_std.mean(),
                "kl_mean": pl.kl_mean.mean(),
                "kl_std": pl.kl_std.mean(),
                "kl_nonparametric_rel": L.nonparametric_kl(weights) / cfg.epsilon,
                "q_mean": q_online.mean(),
                "q_min": q_online.min(),
                "q_max": q_online.max(),
                "value_mean": values.mean(),
                "retrace_target_mean": targets.mean(),
                "retrace_c_mean": traces[:, 1:].mean() if traces.shape[1] > 1 else traces.mean(),
                "support_clipped_fraction": clipped,
                "policy_std_mean": o_std.mean(),
                "policy_std_min": o_std.min(),
                "policy_entropy": L.gaussian_entropy(o_std).mean(),
                "policy_mean_abs": o_mean.abs().mean(),
                "grad_norm_critic": norms["critic"],
                "grad_norm_policy": norms["policy"],
                "grad_norm_duals": norms["duals"],
            }
            return {k: float(v) for k, v in metrics.items()}

    # ------------------------------------------------------------------ weights and state

    def actor_weights(self) -> dict[str, torch.Tensor]:
        """The TARGET policy's weights (CPU copies): what actors load into their GaussianPolicy."""
        return {
            k: v.detach().to("cpu", copy=True) for k, v in self.target_policy.state_dict().items()
        }

    def published(self) -> dict[str, torch.Tensor]:
        """What MPO actors load: `actor_weights()`."""
        return self.actor_weights()

    def observe_episode(self, episode: Any) -> None:
        """MPO learns from replay batches only."""

    def dynamics(self) -> None:
        """MPO learns no model."""
        return None

    def proposal_weights(self) -> None:
        """MPO trains no task-agnostic proposal."""
        return None

    def state_dict(self) -> dict[str, Any]:
        """Everything to resume bit-for-bit (copies, safe to keep while training goes on)."""
        return copy.deepcopy(
            {
                "steps": self.steps,
                "config": self.config.to_json(),
                "precision": self.precision,
                "policy": self.policy.state_dict(),
                "target_policy": self.target_policy.state_dict(),
                "critic": self.critic.state_dict(),
                "target_critic": self.target_critic.state_dict(),
                "duals": {
                    "log_temperature": self.log_temperature.detach(),
                    "log_alpha_mean": self.log_alpha_mean.detach(),
                    "log_alpha_std": self.log_alpha_std.detach(),
                },
                "policy_opt": self.policy_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict(),
                "dual_opt": self.dual_opt.state_dict(),
                "generator": self.generator.get_state(),
                "warned_support": self._warned_support,
            }
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a `state_dict()`; refuses one made with a different config or support."""
        missing = [
            k
            for k in (
                "steps",
                "config",
                "policy",
                "target_policy",
                "critic",
                "target_critic",
                "duals",
                "policy_opt",
                "critic_opt",
                "dual_opt",
                "generator",
            )
            if k not in state
        ]
        if missing:
            raise MbrlError(f"MPO learner state is missing {missing}")
        if MPOConfig.from_json(state["config"]) != self.config:
            raise MbrlError("MPO learner state was made with a different MPO config")
        try:
            self.policy.load_state_dict(state["policy"])
            self.target_policy.load_state_dict(state["target_policy"])
            self.critic.load_state_dict(state["critic"])
            self.target_critic.load_state_dict(state["target_critic"])
        except RuntimeError as exc:
            raise MbrlError(
                f"MPO learner state does not fit these networks: {str(exc).splitlines()[0]}"
            ) from None
        with torch.no_grad():
            for name in ("log_temperature", "log_alpha_mean", "log_alpha_std"):
                getattr(self, name).copy_(state["duals"][name])
        self.policy_opt.load_state_dict(state["policy_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.dual_opt.load_state_dict(state["dual_opt"])
        self.generator.set_state(state["generator"].cpu())
        self.steps = int(state["steps"])
        self._warned_support = bool(state.get("warned_support", False))
