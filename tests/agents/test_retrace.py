"""Retrace targets against a hand-computed recursion, and the traces' range."""

import math

import pytest
import torch

from mbrl_tools.agents.mpo.retrace import retrace_targets, retrace_traces

GAMMA, LAM = 0.9, 0.8
REWARDS = torch.tensor([[1.0, 2.0, 3.0]])
Q = torch.tensor([[0.5, 1.5, 2.5]])
V = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
# π/μ = (1, 0.5, 2): c = (0.8, 0.4, 0.8)
LOG_PI = torch.log(torch.tensor([[0.3, 0.2, 0.6]]))
LOG_MU = torch.log(torch.tensor([[0.3, 0.4, 0.3]]))


def _targets(discounts):
    return retrace_targets(REWARDS, torch.tensor([discounts]), Q, V, LOG_PI, LOG_MU, GAMMA, LAM)


def test_three_steps_without_termination():
    targets, c = _targets([1.0, 1.0, 1.0])
    assert torch.allclose(c, torch.tensor([[0.8, 0.4, 0.8]]))
    g2 = 3 + 0.9 * 4  # 6.6
    g1 = 2 + 0.9 * (3 - 0.8 * 2.5 + 0.8 * g2)  # 7.652
    g0 = 1 + 0.9 * (2 - 0.4 * 1.5 + 0.4 * g1)  # 5.01472
    assert targets[0].tolist() == pytest.approx([g0, g1, g2], rel=1e-6)
    assert g0 == pytest.approx(5.01472)


@pytest.mark.parametrize(
    "terminal, expected",
    [
        (1, [1 + 0.9 * (2 - 0.6 + 0.4 * 2.0), 2.0, 6.6]),  # terminates after the second action
        (
            2,
            [1 + 0.9 * (2 - 0.6 + 0.4 * 5.06), 2 + 0.9 * (3 - 2.0 + 0.8 * 3.0), 3.0],
        ),  # after the third
    ],
)
def test_three_steps_with_termination(terminal, expected):
    discounts = [1.0, 1.0, 1.0]
    discounts[terminal] = 0.0
    targets, _ = _targets(discounts)
    assert targets[0].tolist() == pytest.approx(expected, rel=1e-6)


def test_on_policy_with_consistent_q_is_the_n_step_return():
    """c = 1 and Q_t = V_t: the corrections cancel, G_t = sum γ^k r + γ^(T-1-t) V_{T-1}."""
    gen = torch.Generator().manual_seed(0)
    r, v = torch.randn(2, 5, generator=gen), torch.randn(2, 6, generator=gen)
    logp = torch.randn(2, 5, generator=gen)
    targets, c = retrace_targets(r, torch.ones(2, 5), v[:, :-1], v, logp, logp, 0.99, 1.0)
    assert torch.allclose(c, torch.ones(2, 5))
    for t in range(5):
        expected = sum(0.99**k * r[:, t + k] for k in range(5 - t)) + 0.99 ** (5 - t) * v[:, 5]
        assert torch.allclose(targets[:, t], expected, atol=1e-5)


def test_traces_stay_in_zero_lambda_and_non_finite_log_probs_cut_the_trace():
    gen = torch.Generator().manual_seed(1)
    log_pi = 3 * torch.randn(1000, generator=gen)
    log_mu = 3 * torch.randn(1000, generator=gen)
    log_mu[:4] = torch.tensor([-math.inf, math.inf, math.nan, -1e30])
    log_pi[4] = -math.inf
    c = retrace_traces(log_pi, log_mu, LAM)
    assert torch.isfinite(c).all()
    assert (c >= 0).all() and (c <= LAM).all()
    assert c[:3].tolist() == [0.0, 0.0, 0.0] and c[4] == 0.0
    assert c[3] == pytest.approx(LAM)  # π/μ huge but finite: min(1, .) = 1
    assert (c == LAM).any() and (c < LAM).any()
