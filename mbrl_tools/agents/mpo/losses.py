"""MPO, distributional-critic and BC losses as pure functions (paper section 4.3, appendix D.3).

Shapes: a sample dimension N comes first ([N, B] Q-values, [N, B, D] actions), then the
batch of states B, then the action dimension D. Duals are passed as their values
(softplus(θ) + 1e-8, see `dual_value`), so each loss is differentiable in θ.
Stop-gradients follow Acme: E-step weights are constants; the KL penalty uses sg(α); the
α losses use sg(KL); the temperature loss sees constant Q-values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from mbrl_tools.policies.gaussian import gaussian_log_prob

DUAL_MIN_THETA = -18.0  # θ is clipped here after every update (Acme)


def dual_value(theta: torch.Tensor) -> torch.Tensor:
    """softplus(θ) + 1e-8: a positive Lagrange multiplier from an unconstrained parameter."""
    return F.softplus(theta) + 1e-8


# ---------------------------------------------------------------- distributional critic


def clipped_fraction(values: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    """Fraction of `values` outside [support[0], support[-1]] (NaN counts as outside)."""
    inside = (values >= support[0]) & (values <= support[-1])
    return 1.0 - inside.float().mean()


def two_hot(values: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    """[*, K] probabilities: the two bins around the clipped value share its mass linearly,
    so sum(two_hot(v) * z) == clip(v, z_0, z_K-1). NaN values give NaN rows."""
    support = support.to(values.dtype)
    k = support.numel()
    v = values.clamp(support[0], support[-1])
    lo = (torch.searchsorted(support, v.detach().contiguous(), right=True) - 1).clamp(0, k - 2)
    z_lo, z_hi = support[lo], support[lo + 1]
    frac = (v - z_lo) / (z_hi - z_lo)
    probs = torch.zeros(*values.shape, k, dtype=values.dtype, device=values.device)
    probs.scatter_(-1, lo.unsqueeze(-1), (1.0 - frac).unsqueeze(-1))
    probs.scatter_add_(-1, (lo + 1).unsqueeze(-1), frac.unsqueeze(-1))
    return torch.where(
        torch.isnan(values).unsqueeze(-1), torch.full_like(probs, float("nan")), probs
    )


def categorical_td_loss(
    logits: torch.Tensor, target_values: torch.Tensor, support: torch.Tensor
) -> torch.Tensor:
    """Mean cross-entropy between softmax(logits) [*, K] and two_hot(targets) [*] (no grad to targets)."""
    target = two_hot(target_values.detach().float(), support.float())
    return -(target * torch.log_softmax(logits.float(), dim=-1)).sum(-1).mean()


# ---------------------------------------------------------------- MPO policy improvement


def mpo_estep(
    q_values: torch.Tensor, temperature: torch.Tensor, epsilon: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """E-step on Q [N, B]: (weights softmax_i(Q/η) [N, B], constants; temperature loss).

    L_η = η ε + η mean_b [logsumexp_i(Q_ib / η) - log N]; its minimum over η makes the
    improved non-parametric policy's KL to the target policy equal ε."""
    q = q_values.detach().float()
    n = q.shape[0]
    weights = torch.softmax(q / temperature.detach(), dim=0)
    logsumexp = torch.logsumexp(q / temperature, dim=0) - math.log(n)
    loss = temperature * epsilon + temperature * logsumexp.mean()
    return weights, loss.reshape(())


def nonparametric_kl(weights: torch.Tensor) -> torch.Tensor:
    """KL(q || uniform over the N samples) = mean_b sum_i w log(N w); ~ε when η is right."""
    n = weights.shape[0]
    return (weights * torch.log(n * weights.clamp_min(1e-30))).sum(0).mean()


def gaussian_kl_mean(
    online_mean: torch.Tensor, target_mean: torch.Tensor, target_std: torch.Tensor
) -> torch.Tensor:
    """KL(N(μ_t, σ_t) || N(μ_o, σ_t)) per dimension, averaged over the batch: [D]."""
    return (
        ((online_mean - target_mean) ** 2 / (2 * target_std**2))
        .reshape(-1, online_mean.shape[-1])
        .mean(0)
    )


def gaussian_kl_std(online_std: torch.Tensor, target_std: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ_t) || N(μ, σ_o)) per dimension, averaged over the batch: [D]."""
    kl = torch.log(online_std / target_std) + target_std**2 / (2 * online_std**2) - 0.5
    return kl.reshape(-1, online_std.shape[-1]).mean(0)


@dataclass
class PolicyLosses:
    policy: torch.Tensor  # L_π, the weighted log-likelihood of the decoupled Gaussians
    kl_penalty: torch.Tensor  # sum_d sg(α_μ) KL_μ + sg(α_Σ) KL_Σ  (policy gradient)
    alpha: torch.Tensor  # sum_d α_μ (ε_μ - sg KL_μ) + α_Σ (ε_Σ - sg KL_Σ)  (dual gradient)
    kl_mean: torch.Tensor  # [D]
    kl_std: torch.Tensor  # [D]


def mpo_policy_loss(
    online_mean: torch.Tensor,
    online_std: torch.Tensor,
    target_mean: torch.Tensor,
    target_std: torch.Tensor,
    actions: torch.Tensor,
    weights: torch.Tensor,
    alpha_mean: torch.Tensor,
    alpha_std: torch.Tensor,
    epsilon_mean: float,
    epsilon_std: float,
) -> PolicyLosses:
    """Decoupled M-step. Distribution parameters [B, D]; actions [N, B, D]; weights [N, B];
    α_μ, α_Σ [D]. π_μ = N(μ_online, σ_target), π_Σ = N(μ_target, σ_online);
    L_π = -mean_b sum_i w_ib [log π_μ(a_ib) + log π_Σ(a_ib)]."""
    target_mean, target_std = target_mean.detach(), target_std.detach()
    weights, actions = weights.detach(), actions.detach()
    log_mu = gaussian_log_prob(online_mean, target_std, actions)  # [N, B]
    log_sigma = gaussian_log_prob(target_mean, online_std, actions)
    policy = -(weights * (log_mu + log_sigma)).sum(0).mean()
    kl_mean = gaussian_kl_mean(online_mean, target_mean, target_std)
    kl_std = gaussian_kl_std(online_std, target_std)
    kl_penalty = (alpha_mean.detach() * kl_mean).sum() + (alpha_std.detach() * kl_std).sum()
    alpha = (alpha_mean * (epsilon_mean - kl_mean.detach())).sum() + (
        alpha_std * (epsilon_std - kl_std.detach())
    ).sum()
    return PolicyLosses(policy, kl_penalty, alpha, kl_mean, kl_std)


def gaussian_entropy(std: torch.Tensor) -> torch.Tensor:
    """Differential entropy of a diagonal Gaussian [..., D] -> [...]: sum_d log σ_d + D/2 (1 + log 2π)."""
    return torch.log(std).sum(-1) + 0.5 * std.shape[-1] * (1.0 + math.log(2 * math.pi))


def bc_loss(mean: torch.Tensor, std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """-mean log π(a_executed | s): behavioural cloning of the executed (planner or policy) actions."""
    return -gaussian_log_prob(mean, std, actions.to(mean.dtype)).mean()
