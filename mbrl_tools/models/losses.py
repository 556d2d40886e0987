"""Model losses: the paper's open-loop multi-step squared error and the one-step NLL.

`multistep_loss` (eq. in appendix C.1): from the true s_1, roll the model open-loop
through a_1..a_{T-1}, and average over the T-1 predictions the squared error summed over
observation dimensions, each dimension divided by its training-data std (`loss_std`;
pass ones for the raw error).
"""

from __future__ import annotations

import torch


def open_loop(model, obs0: torch.Tensor, actions: torch.Tensor, **step_kwargs) -> torch.Tensor:
    """Predictions [B, T-1, D] of s_2..s_T from s_1 [B, D] and actions [B, T-1, nu]."""
    preds, obs = [], obs0
    for t in range(actions.shape[1]):
        obs = model.step(obs, actions[:, t], **step_kwargs)
        preds.append(obs)
    return torch.stack(preds, dim=1)


def multistep_loss(
    model, obs: torch.Tensor, actions: torch.Tensor, loss_std: torch.Tensor
) -> torch.Tensor:
    """J_m = 1/(T-1) sum_{i=2..T} ||(s_hat_i - s_i)/std||^2, averaged over the batch."""
    preds = open_loop(model, obs[:, 0], actions)
    err = (preds - obs[:, 1:]) / loss_std
    return err.pow(2).sum(-1).mean()


def one_step_nll(
    member, obs: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Gaussian NLL of the normalised one-step rate targets of every transition in the windows.

    `mask` [B] selects the windows this ensemble member trains on (PETS: half the batch).
    """
    b, t1 = actions.shape[:2]
    cur = obs[:, :-1].reshape(b * t1, -1)
    nxt = obs[:, 1:].reshape(b * t1, -1)
    mean, logvar = member.rate_distribution(cur, actions.reshape(b * t1, -1))
    target = member.rate_targets(cur, nxt)
    nll = 0.5 * ((mean - target).pow(2) * torch.exp(-logvar) + logvar).sum(-1).view(b, t1).mean(1)
    if mask is None:
        return nll.mean()
    return (nll * mask).sum() / mask.sum().clamp(min=1.0)
