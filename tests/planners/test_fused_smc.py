"""SMC's fused proposal + learned-model step (planners/fused.py) against the unfused loop."""

import numpy as np
import pytest
import torch

from mbrl_tools.envs.registry import make_task
from mbrl_tools.models.fused_step import FusedStep
from mbrl_tools.models.learned import LearnedModel
from mbrl_tools.planners.base import ActionBounds
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.planners.fused import fused_plan_step
from mbrl_tools.planners.smc import SMCPlanner
from mbrl_tools.policies.bc_learner import load_proposal
from mbrl_tools.policies.gaussian import FixedGaussianProposal, GaussianPolicy
from trajectories import walking_like_start

CKPT = "checkpoints/ant-walk/model.pt"
PROPOSAL = "checkpoints/ant-walk/proposal-forward.pt"


@pytest.fixture(scope="module")
def setup():
    task = make_task("ant-walk-forward")
    env, timestep = walking_like_start(task)
    proposal = load_proposal(PROPOSAL, task.spec, "cpu")[0].eval()
    return task, timestep.observation, proposal


def _fp32_fused(task):
    """An fp32 model with an (eager) fp32 fused step: the fused path at fp32 numerics."""
    model = LearnedModel(CKPT, task.spec)
    model._fused = FusedStep(model.net, model.reward_fn, "fp32")
    return model


def test_fused_step_is_the_unfused_proposal_sample_and_model_step(setup):
    task, observation, proposal = setup
    model = _fp32_fused(task)
    exact = LearnedModel(CKPT, task.spec)
    step = fused_plan_step(model, proposal)
    assert step is not None and step.prepared is not None
    state = exact.start(None, observation, 64)
    state = exact.step(
        state, torch.rand(64, task.spec.action_size) * 2 - 1
    ).state  # particles that differ
    index = torch.randint(64, (64,), generator=torch.Generator().manual_seed(1))
    actions, nxt, reward = step(
        state.observation, index, step.noise(64, torch.Generator().manual_seed(2))
    )
    gathered = exact.reorder(state, index)
    want_actions = ActionBounds(task.spec, "cpu").clip(
        proposal.sample(exact.observe(gathered), torch.Generator().manual_seed(2))
    )
    want = exact.step(gathered, want_actions)
    torch.testing.assert_close(actions, want_actions, rtol=0, atol=1e-5)
    torch.testing.assert_close(nxt, want.state.observation, rtol=0, atol=1e-4)
    torch.testing.assert_close(reward, want.reward, rtol=0, atol=1e-4)


def test_fp32_fused_smc_matches_the_unfused_loop(setup):
    task, observation, proposal = setup
    model = _fp32_fused(task)
    config = PlannerConfig("smc", samples=64, horizon=5)
    fused, unfused = SMCPlanner(proposal, config), SMCPlanner(proposal, config, fuse=False)
    for seed in range(3):  # same random stream, numerics within 1e-5: the same resampling
        a, info = fused.act(model, None, observation, seed)
        b, ref = unfused.act(model, None, observation, seed)
        assert info["fused"] and "fused" not in ref
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-4)
        assert info["ess_mean"] == pytest.approx(ref["ess_mean"], rel=1e-3)


def test_fixed_gaussian_proposal_fuses_with_the_same_draws(setup):
    task, observation, _ = setup
    model = _fp32_fused(task)
    config = PlannerConfig("smc", samples=32, horizon=4)
    proposal = FixedGaussianProposal(task.spec, 1.0)
    a, info = SMCPlanner(proposal, config).act(model, None, observation, 5)
    b, _ = SMCPlanner(proposal, config, fuse=False).act(model, None, observation, 5)
    assert info["fused"]
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-4)


def test_exact_fp32_model_keeps_the_unfused_loop_bit_for_bit(setup):
    task, observation, proposal = setup
    model = LearnedModel(CKPT, task.spec)  # fp32, no compile: no fused step
    assert model.fused is None and fused_plan_step(model, proposal) is None
    config = PlannerConfig("smc", samples=64, horizon=5)
    a, info = SMCPlanner(proposal, config).act(model, None, observation, 3)
    b, _ = SMCPlanner(proposal, config, fuse=False).act(model, None, observation, 3)
    assert "fused" not in info and np.array_equal(a, b)


@torch.no_grad()
def test_bf16_fused_step_stays_close_to_fp32(setup):
    task, observation, proposal = setup
    exact = LearnedModel(CKPT, task.spec)
    bf16 = LearnedModel(CKPT, task.spec, precision="bf16")
    step = fused_plan_step(bf16, proposal)
    assert step is not None and step.prepared.dtype == torch.bfloat16
    state = exact.start(None, observation, 250)
    obs32 = obs16 = state.observation
    index = torch.arange(250)
    g32, g16 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    worst_action, rewards = 0.0, []
    for _ in range(10):  # closed loop, same noise, no resampling
        a32 = ActionBounds(task.spec, "cpu").clip(
            proposal.sample(exact.layout.unflatten(obs32), g32)
        )
        t32 = exact.step(type(state)(obs32, None), a32)
        a16, obs16, r16 = step(obs16, index, step.noise(250, g16))
        obs32 = t32.state.observation
        worst_action = max(worst_action, float((a16 - a32).abs().max()))
        rewards.append((r16, t32.reward))
    assert obs16.dtype == torch.float32 and rewards[0][0].dtype == torch.float32
    # measured on the shipped checkpoints (table1-round3's model, round 2's proposal): max
    # |d action| 0.133 over 10 closed-loop steps (|a| <= 1), max |d reward| 0.027, mean |d return|
    # 0.026 (10-step returns here about -2.0, so 1.3 %); round 2's model gave 0.074, 0.011, 0.012,
    # the files before it (a smoother model and a broader proposal) 0.007, 0.005, 0.007: the
    # closed loop compounds a sharper model's bf16 rounding. A wrong scale or cast in the fused
    # path is off by O(1).
    assert worst_action < 0.25
    assert max(float((a - b).abs().max()) for a, b in rewards) < 0.05
    returns16, returns32 = sum(a for a, _ in rewards), sum(b for _, b in rewards)
    assert (returns16 - returns32).abs().mean() < 0.1


def test_bf16_smc_plans_through_the_fused_step_and_agrees_on_average(setup):
    task, observation, proposal = setup
    config = PlannerConfig("smc", samples=250, horizon=10)
    bf16 = LearnedModel(CKPT, task.spec, precision="bf16")
    fused, unfused = SMCPlanner(proposal, config), SMCPlanner(proposal, config, fuse=False)
    a16 = [fused.act(bf16, None, observation, s) for s in range(4)]
    a32 = [unfused.act(LearnedModel(CKPT, task.spec), None, observation, s) for s in range(4)]
    assert all(info["fused"] and np.isfinite(a).all() and np.abs(a).max() <= 1.0 for a, info in a16)
    ess16 = np.mean([info["ess_mean"] for _, info in a16])
    ess32 = np.mean([info["ess_mean"] for _, info in a32])
    assert ess16 == pytest.approx(ess32, rel=0.15)


def test_fused_step_follows_in_place_weight_updates(setup):
    task, observation, proposal = setup
    model = _fp32_fused(task)
    policy = GaussianPolicy.proposal(task.spec).eval()
    policy.load_state_dict(proposal.state_dict())
    step = fused_plan_step(model, policy)
    state = model.start(None, observation, 16)
    index, noise = torch.arange(16), torch.randn(16, task.spec.action_size)
    before, nxt_before, _ = step(state.observation, index, noise)
    with (
        torch.no_grad()
    ):  # new weights for both networks, in place (as load_state_dict and optimisers do)
        policy.head.bias.add_(0.3)
        model.net.net.first_b.add_(0.5)
    after, nxt_after, _ = step(state.observation, index, noise)
    want = ActionBounds(task.spec, "cpu").clip(
        policy.mean(model.observe(state)) + (policy(model.observe(state))[1] * noise)
    )
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, want, rtol=0, atol=1e-5)
    exact = LearnedModel(model.net, task.spec)
    torch.testing.assert_close(
        nxt_after, exact.step(state, after).state.observation, rtol=0, atol=1e-4
    )
    assert not torch.allclose(nxt_before, nxt_after)


def test_mixing_proposals_and_unsupported_models_are_not_fused(setup):
    task, observation, proposal = setup
    from mbrl_tools.agents.mpc.actor import MixtureProposal

    model = _fp32_fused(task)
    policy = GaussianPolicy.policy(task.spec).eval()
    assert (
        fused_plan_step(model, MixtureProposal(policy, proposal, 0.0)) is not None
    )  # not mixing: π alone
    assert fused_plan_step(model, MixtureProposal(policy, proposal, 0.5)) is None
    assert fused_plan_step(model, object()) is None
    a, info = SMCPlanner(
        MixtureProposal(policy, proposal, 0.5), PlannerConfig("smc", samples=16, horizon=2)
    ).act(model, None, observation, 0)
    assert "fused" not in info and np.isfinite(a).all()


def test_policy_over_task_groups_gathers_its_columns(setup):
    task, observation, _ = setup
    model = _fp32_fused(task)
    policy = GaussianPolicy.policy(task.spec).eval()  # proprio + target_direction
    step = fused_plan_step(model, policy)
    assert isinstance(step.columns, tuple) or step.columns.numel() == task.spec.proprio_size + 3
    state = model.start(None, observation, 8)
    noise = torch.randn(8, task.spec.action_size)
    actions, _, _ = step(state.observation, torch.arange(8), noise)
    want = ActionBounds(task.spec, "cpu").clip(
        policy.mean(model.observe(state)) + policy(model.observe(state))[1] * noise
    )
    torch.testing.assert_close(actions, want, rtol=0, atol=1e-5)


@pytest.mark.slow  # torch.compile warms up for 10-40 s on these machines
def test_compiled_fused_smc_step_matches_the_eager_one(setup):
    task, observation, proposal = setup
    model = LearnedModel(CKPT, task.spec, precision="bf16", compile=True)
    compiled = fused_plan_step(model, proposal)
    assert compiled.compiled
    eager = fused_plan_step(LearnedModel(CKPT, task.spec, precision="bf16"), proposal)
    state = model.start(None, observation, 250)
    index, noise = torch.arange(250), torch.randn(250, task.spec.action_size)
    for got, want in zip(
        compiled(state.observation, index, noise), eager(state.observation, index, noise)
    ):
        torch.testing.assert_close(
            got, want, rtol=0, atol=0.05
        )  # bf16 roundings differ by op order
