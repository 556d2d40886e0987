"""Retrace targets (Munos et al. 2016) over sequences of T observations and T-1 actions.

For t = 0..T-2 (all tensors [B, T-1] except V, [B, T]):
  G_{T-2} = r_{T-2} + γ d_{T-2} V_{T-1}
  G_t     = r_t + γ d_t [V_{t+1} - c_{t+1} Q_{t+1} + c_{t+1} G_{t+1}]
  c_t     = λ min(1, π(a_t|o_t) / μ(a_t|o_t)) = λ exp(min(0, log π - log μ))
with d_t the episode's discount (0 at termination, 1 at a time limit or mid-episode),
Q_t the target critic's mean at the executed action, V_t its mean over target-policy
samples and π the target policy. γ is applied once per step.

A non-finite log π or log μ (a missing or impossible behaviour log-prob) gives c_t = 0:
the trace is cut there and the target bootstraps from V_t, which is always defined.
"""

from __future__ import annotations

import torch


def retrace_traces(log_pi: torch.Tensor, log_mu: torch.Tensor, lam: float) -> torch.Tensor:
    """c_t = λ min(1, π/μ) in log space, in [0, λ]; 0 where either log-prob is not finite."""
    log_ratio = log_pi - log_mu
    finite = torch.isfinite(log_pi) & torch.isfinite(log_mu)
    safe = torch.where(finite, log_ratio, torch.zeros_like(log_ratio))
    return torch.where(finite, lam * torch.exp(safe.clamp(max=0.0)), torch.zeros_like(log_ratio))


def retrace_targets(
    rewards: torch.Tensor,
    discounts: torch.Tensor,
    q_values: torch.Tensor,
    values: torch.Tensor,
    log_pi: torch.Tensor,
    log_mu: torch.Tensor,
    gamma: float,
    lam: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(targets G [B, T-1], traces c [B, T-1]). rewards, discounts, q_values (Q_t at the
    executed actions), log_pi, log_mu: [B, T-1]; values (V_t for every observation): [B, T]."""
    steps = rewards.shape[-1]
    if values.shape[-1] != steps + 1:
        raise ValueError(
            f"values need T = {steps + 1} entries per sequence, got {values.shape[-1]}"
        )
    c = retrace_traces(log_pi, log_mu, lam)
    g = gamma * discounts
    targets = [None] * steps
    ret = rewards[..., -1] + g[..., -1] * values[..., -1]
    targets[-1] = ret
    for t in range(steps - 2, -1, -1):
        c_next = c[..., t + 1]
        ret = rewards[..., t] + g[..., t] * (
            values[..., t + 1] - c_next * q_values[..., t + 1] + c_next * ret
        )
        targets[t] = ret
    return torch.stack(targets, dim=-1), c
