"""MPO / distributional-critic losses against hand-computed values and a known-Q bandit."""

import math

import pytest
import torch

from mbrl_tools.agents.mpo import losses as L

SUPPORT = torch.linspace(-10.0, 30.0, 41)  # bins 1 apart


def test_two_hot_round_trips_the_mean_inside_the_support():
    values = torch.tensor([-10.0, -9.25, 0.0, 3.7, 12.5, 29.99, 30.0])
    probs = L.two_hot(values, SUPPORT)
    assert torch.allclose(probs.sum(-1), torch.ones(len(values)))
    assert torch.allclose(probs @ SUPPORT, values, atol=1e-5)
    assert ((probs > 0).sum(-1) <= 2).all()
    # 3.7 -> bins 3 and 4 with mass 0.3 and 0.7
    row = probs[3]
    assert row[13] == pytest.approx(0.3, abs=1e-5) and row[14] == pytest.approx(0.7, abs=1e-5)


def test_two_hot_clips_outside_the_support_and_counts_it():
    values = torch.tensor([-50.0, 100.0, 5.0, float("nan")])
    probs = L.two_hot(values, SUPPORT)
    assert probs[0, 0] == 1.0 and probs[1, -1] == 1.0
    assert torch.allclose(probs[:3] @ SUPPORT, torch.tensor([-10.0, 30.0, 5.0]))
    assert torch.isnan(probs[3]).all()  # NaN is never silently turned into a target
    assert float(L.clipped_fraction(values, SUPPORT)) == pytest.approx(0.75)


def test_categorical_td_loss_is_the_cross_entropy_against_two_hot():
    logits = torch.randn(5, 41, generator=torch.Generator().manual_seed(1))
    targets = torch.tensor([0.5, -3.0, 7.25, 29.0, 100.0])
    expected = -(L.two_hot(targets, SUPPORT) * torch.log_softmax(logits, -1)).sum(-1).mean()
    assert float(L.categorical_td_loss(logits, targets, SUPPORT)) == pytest.approx(
        float(expected), rel=1e-6
    )
    # a one-hot-ish prediction at the target bin has near-zero loss
    sharp = torch.full((1, 41), -1e4)
    sharp[0, 15] = 0.0
    assert float(L.categorical_td_loss(sharp, torch.tensor([5.0]), SUPPORT)) == pytest.approx(
        0.0, abs=1e-6
    )


def test_dual_value_is_softplus_plus_1e8():
    theta = torch.tensor([-18.0, 0.0, 10.0])
    assert torch.allclose(L.dual_value(theta), torch.log1p(torch.exp(theta)) + 1e-8)


def test_temperature_loss_closed_forms():
    eps = 0.1
    # equal Q per state: logsumexp - log N = Q/η, so L = η ε + mean Q and dL/dη = ε
    q = torch.tensor([[1.0, -2.0], [1.0, -2.0], [1.0, -2.0]])  # [N=3, B=2]
    eta = torch.tensor(2.0, requires_grad=True)
    weights, loss = L.mpo_estep(q, eta, eps)
    assert loss.item() == pytest.approx(2.0 * eps + (1.0 - 2.0) / 2)
    loss.backward()
    assert float(eta.grad) == pytest.approx(eps, abs=1e-6)
    assert torch.allclose(weights, torch.full((3, 2), 1 / 3))
    # two samples Q = (0, log 3), η = 1: logsumexp - log 2 = log(4/2); weights (1/4, 3/4)
    q = torch.tensor([[0.0], [math.log(3.0)]])
    weights, loss = L.mpo_estep(q, torch.tensor(1.0), eps)
    assert float(loss) == pytest.approx(eps + math.log(2.0), rel=1e-6)
    assert torch.allclose(weights[:, 0], torch.tensor([0.25, 0.75]))
    assert float(L.nonparametric_kl(weights)) == pytest.approx(
        0.25 * math.log(0.5) + 0.75 * math.log(1.5)
    )


def test_temperature_minimiser_makes_the_improved_policy_kl_equal_epsilon():
    q = torch.randn(20, 64, generator=torch.Generator().manual_seed(0)) * 3.0
    theta = torch.tensor(0.0, requires_grad=True)
    opt = torch.optim.Adam([theta], lr=0.05)
    for _ in range(2000):
        opt.zero_grad()
        _, loss = L.mpo_estep(q, L.dual_value(theta), 0.1)
        loss.backward()
        opt.step()
    weights, _ = L.mpo_estep(q, L.dual_value(theta), 0.1)
    assert float(L.nonparametric_kl(weights)) == pytest.approx(0.1, rel=0.02)


def test_kl_and_dual_losses_closed_forms():
    # one state, two dimensions: mean shifted by (0.3, 0), std changed by (1, 2x)
    t_mean, t_std = torch.tensor([[0.1, -0.2]]), torch.tensor([[0.5, 0.4]])
    o_mean = torch.tensor([[0.4, -0.2]], requires_grad=True)
    o_std = torch.tensor([[0.5, 0.8]], requires_grad=True)
    alpha_mean = torch.tensor([2.0, 3.0], requires_grad=True)
    alpha_std = torch.tensor([5.0, 7.0], requires_grad=True)
    actions = torch.tensor([[[0.2, 0.0]]])  # [N=1, B=1, D=2]
    weights = torch.ones(1, 1)
    out = L.mpo_policy_loss(
        o_mean, o_std, t_mean, t_std, actions, weights, alpha_mean, alpha_std, 1e-2, 1e-5
    )
    kl_mu = torch.tensor([0.3**2 / (2 * 0.25), 0.0])
    kl_sigma = torch.tensor([0.0, math.log(2.0) + 0.16 / (2 * 0.64) - 0.5])
    assert torch.allclose(out.kl_mean, kl_mu, atol=1e-6) and torch.allclose(
        out.kl_std, kl_sigma, atol=1e-6
    )
    assert out.kl_penalty.item() == pytest.approx(
        (alpha_mean * kl_mu).sum().item() + (alpha_std * kl_sigma).sum().item(), rel=1e-6
    )
    assert out.alpha.item() == pytest.approx(
        (alpha_mean * (1e-2 - kl_mu)).sum().item() + (alpha_std * (1e-5 - kl_sigma)).sum().item(),
        rel=1e-6,
    )

    def normal_logpdf(x, m, s):
        return -0.5 * ((x - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)

    # π_μ = N(μ_online, σ_target), π_Σ = N(μ_target, σ_online)
    log_mu = normal_logpdf(0.2, 0.4, 0.5) + normal_logpdf(0.0, -0.2, 0.4)
    log_sigma = normal_logpdf(0.2, 0.1, 0.5) + normal_logpdf(0.0, -0.2, 0.8)
    assert out.policy.item() == pytest.approx(-(log_mu + log_sigma), rel=1e-6)
    # stop-gradients: α gets ε - KL only through the dual loss; the penalty moves only the policy
    out.alpha.backward(retain_graph=True)
    assert torch.allclose(alpha_mean.grad, 1e-2 - kl_mu) and torch.allclose(
        alpha_std.grad, 1e-5 - kl_sigma
    )
    assert o_mean.grad is None and o_std.grad is None
    alpha_mean.grad = None
    out.kl_penalty.backward()
    assert alpha_mean.grad is None
    assert o_mean.grad[0, 0] == pytest.approx(2.0 * 0.3 / 0.25, rel=1e-5)


def test_bc_loss_is_the_mean_negative_log_likelihood():
    mean, std = torch.zeros(3, 1), torch.ones(3, 1)
    actions = torch.tensor([[0.0], [1.0], [-2.0]])
    expected = 0.5 * math.log(2 * math.pi) + (0 + 0.5 + 2.0) / 3
    assert float(L.bc_loss(mean, std, actions)) == pytest.approx(expected, rel=1e-6)


def test_mpo_on_a_bandit_moves_toward_the_best_action_within_the_trust_region():
    """One state, Q(a) = -(a - a*)^2 known exactly: each outer iteration is one MPO policy
    improvement against a frozen target; the successive policies' KL must stay near ε_μ."""
    a_star, eps, eps_mu, eps_sigma = 0.5, 0.1, 1e-3, 1e-5
    gen = torch.Generator().manual_seed(0)
    mean = torch.zeros(1, 1, requires_grad=True)
    raw_std = torch.zeros(1, 1, requires_grad=True)
    thetas = [torch.tensor([1.0], requires_grad=True) for _ in range(2)] + [
        torch.tensor([10.0], requires_grad=True)
    ]
    opt = torch.optim.Adam([mean, raw_std], lr=1e-2)
    dual_opt = torch.optim.Adam(thetas, lr=5e-2)
    std_of = lambda raw: torch.nn.functional.softplus(raw) + 1e-4  # noqa: E731
    means, kls, rel_kls = [0.0], [], []
    for _ in range(25):
        t_mean, t_std = mean.detach().clone(), std_of(raw_std).detach()
        actions = t_mean + t_std * torch.randn((64, 1, 1), generator=gen)
        q = -((actions[..., 0] - a_star) ** 2)
        for _ in range(100):
            weights, temperature_loss = L.mpo_estep(q, L.dual_value(thetas[0]), eps)
            out = L.mpo_policy_loss(
                mean,
                std_of(raw_std),
                t_mean,
                t_std,
                actions,
                weights,
                L.dual_value(thetas[1]),
                L.dual_value(thetas[2]),
                eps_mu,
                eps_sigma,
            )
            opt.zero_grad()
            dual_opt.zero_grad()
            (out.policy + out.kl_penalty + temperature_loss + out.alpha).backward()
            opt.step()
            dual_opt.step()
        kls.append(float(L.gaussian_kl_mean(mean.detach(), t_mean, t_std).sum()))
        means.append(mean.item())
        rel_kls.append(float(L.nonparametric_kl(weights)) / eps)
    moving = kls[:15]  # while far from a*, the mean constraint binds
    assert all(b > a for a, b in zip(means[:10], means[1:11])), means
    assert abs(means[-1] - a_star) < 0.1, means
    assert max(kls) < 3 * eps_mu, kls
    assert 0.3 * eps_mu < sum(moving) / len(moving) < 2 * eps_mu, moving
    assert all(abs(r - 1) < 0.05 for r in rel_kls), rel_kls
