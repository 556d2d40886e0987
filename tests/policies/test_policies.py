"""Gaussian policy/proposal modules: shapes, dtypes, bounds, log-probs, groups used."""

import numpy as np
import pytest
import torch

from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.planners.base import Proposal
from mbrl_tools.policies.gaussian import MIN_STD, FixedGaussianProposal, GaussianPolicy

SPEC = TaskSpec(
    name="toy",
    embodiment="toy",
    control_dt=0.02,
    physics_dt=0.005,
    episode_steps=10,
    observation_groups=(
        ObsGroup("joints_pos", (4,), True),
        ObsGroup("feet", (2, 3), True),
        ObsGroup("target", (3,), False),
    ),
    action_shape=(3,),
    action_minimum=(-1.0, 0.0, -2.0),
    action_maximum=(1.0, 2.0, 0.0),
    task_state_size=3,
    physics_state_size=10,
)


def observation(*batch, scale=1.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        grp.name: scale * torch.randn(*batch, *grp.shape, generator=g)
        for grp in SPEC.observation_groups
    }


def test_groups_of_policy_and_proposal():
    assert GaussianPolicy.policy(SPEC).groups == ("joints_pos", "feet", "target")
    assert GaussianPolicy.proposal(SPEC).groups == ("joints_pos", "feet")
    proposal = GaussianPolicy.proposal(SPEC)
    obs = observation(5)
    changed = dict(obs, target=obs["target"] + 100.0)  # task observations do not matter
    torch.testing.assert_close(proposal.mean(obs), proposal.mean(changed))
    policy = GaussianPolicy.policy(SPEC)
    assert not torch.allclose(policy.mean(obs), policy.mean(changed))
    assert isinstance(proposal, Proposal) and isinstance(FixedGaussianProposal(SPEC, 1.0), Proposal)


@pytest.mark.parametrize("batch", [(7,), (2, 5)])
def test_shapes_dtypes_and_bounds(batch):
    policy = GaussianPolicy.policy(SPEC, hidden=(32, 32))
    obs = observation(*batch, scale=100.0)  # saturate the tanh
    mean, std = policy(obs)
    assert mean.shape == std.shape == (*batch, 3) and mean.dtype == torch.float32
    low, high = torch.tensor(SPEC.action_minimum), torch.tensor(SPEC.action_maximum)
    assert (mean >= low).all() and (mean <= high).all()
    assert (std >= MIN_STD).all()
    sample = policy.sample(obs, torch.Generator().manual_seed(0))
    assert sample.shape == (*batch, 3) and torch.isfinite(sample).all()
    assert policy.log_prob(obs, sample).shape == batch


def test_std_floor_and_mean_scaling():
    policy = GaussianPolicy.policy(SPEC, hidden=(8,))
    with torch.no_grad():
        policy.head.weight.zero_()
        policy.head.bias.copy_(torch.tensor([0.0, 0.0, 0.0, -1e4, -1e4, -1e4]))
    mean, std = policy(observation(3))
    torch.testing.assert_close(
        mean, torch.tensor([[0.0, 1.0, -1.0]]).expand(3, 3)
    )  # bounds' centers
    torch.testing.assert_close(std, torch.full((3, 3), MIN_STD))


def test_log_prob_equals_torch_normal():
    policy = GaussianPolicy.policy(SPEC, hidden=(16,))
    obs = observation(11)
    actions = torch.randn(11, 3)
    mean, std = policy(obs)
    expected = torch.distributions.Normal(mean, std).log_prob(actions).sum(-1)
    torch.testing.assert_close(policy.log_prob(obs, actions), expected)
    torch.testing.assert_close(policy.distribution(obs).log_prob(actions), expected)
    fixed = FixedGaussianProposal(SPEC, 0.5)
    torch.testing.assert_close(
        fixed.log_prob(obs, actions), torch.distributions.Normal(0.0, 0.5).log_prob(actions).sum(-1)
    )


def test_log_prob_is_differentiable_for_bc():
    policy = GaussianPolicy.proposal(SPEC, hidden=(16,))
    loss = -policy.log_prob(observation(4), torch.zeros(4, 3)).mean()
    loss.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in policy.parameters())


def test_fixed_proposal_statistics_and_seeding():
    proposal = FixedGaussianProposal(SPEC, 2.0)
    obs = observation(20000)
    a = proposal.sample(obs, torch.Generator().manual_seed(1))
    b = proposal.sample(obs, torch.Generator().manual_seed(1))
    torch.testing.assert_close(a, b)
    assert a.shape == (20000, 3)
    assert abs(float(a.mean())) < 0.05 and abs(float(a.std()) - 2.0) < 0.05
    assert torch.equal(proposal.mean(obs), torch.zeros(20000, 3))
    with pytest.raises(ValueError):
        FixedGaussianProposal(SPEC, 0.0)


def test_config_round_trip():
    policy = GaussianPolicy.proposal(SPEC, hidden=(8, 4))
    clone = GaussianPolicy.from_config(SPEC, policy.config())
    clone.load_state_dict(policy.state_dict())
    obs = observation(3)
    torch.testing.assert_close(clone.mean(obs), policy.mean(obs))
    assert np.array_equal(clone.hidden, policy.hidden)
