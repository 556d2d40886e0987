"""MPOLearner.step on tiny random batches: finite metrics, updates, targets, resume, NaN refusal."""

import warnings

import numpy as np
import pytest
import torch

from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.learner import MPOLearner
from mbrl_tools.agents.mpo.networks import critic_support
from mbrl_tools.data.sampler import SequenceBatch
from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.core.errors import MbrlError


def make_spec(name: str = "walker-walk") -> TaskSpec:
    groups = (ObsGroup("joints", (3,), True), ObsGroup("target", (2, 2), False))
    return TaskSpec(
        name, name.split("-")[0], groups, (2,), (-1.0, -1.0), (1.0, 1.0), 0.025, 0.0025, 1000, 0, 10
    )


def make_batch(seed: int = 0, b: int = 6, t: int = 5, reward_scale: float = 1.0) -> SequenceBatch:
    rng = np.random.default_rng(seed)
    f = np.float32
    actions = rng.uniform(-1, 1, (b, t - 1, 2)).astype(f)
    discounts = np.ones((b, t - 1), f)
    discounts[0, -1] = 0.0  # one sequence ends in a termination
    return SequenceBatch(
        observations={
            "joints": rng.normal(size=(b, t, 3)).astype(f),
            "target": rng.normal(size=(b, t, 2, 2)).astype(f),
        },
        actions=actions,
        rewards=(reward_scale * rng.uniform(0, 1, (b, t - 1))).astype(f),
        discounts=discounts,
        log_probs=rng.uniform(-3, -1, (b, t - 1)).astype(f),
    )


def tiny_config(**changes) -> MPOConfig:
    base = dict(
        policy_hidden=(16, 16),
        critic_hidden=(16, 16),
        num_samples=5,
        target_update_period=2,
        critic_bins=21,
    )
    base.update(changes)
    return MPOConfig(**base)


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def test_config_refuses_bad_values_with_one_line():
    with pytest.raises(MbrlError, match="epsilon must be positive"):
        MPOConfig(epsilon=0.0)
    with pytest.raises(MbrlError, match="discount must be in"):
        MPOConfig(discount=1.0)
    with pytest.raises(MbrlError, match="finite"):
        MPOConfig(policy_lr=float("nan"))
    with pytest.raises(MbrlError, match="both"):
        MPOConfig(critic_v_min=0.0)
    assert MPOConfig.from_json(MPOConfig.small().to_json()) == MPOConfig.small()


def test_critic_support_per_task():
    assert critic_support(make_spec("walker-walk"), 0.99)[[0, -1]].tolist() == pytest.approx(
        [0.0, 100.0]
    )
    assert critic_support(make_spec("ant-walk-forward"), 0.99)[[0, -1]].tolist() == pytest.approx(
        [-100.0, 300.0]
    )
    assert critic_support(make_spec("ant-gttp"), 0.99)[[0, -1]].tolist() == pytest.approx(
        [0.0, 600.0]
    )
    assert critic_support(make_spec("walker-walk"), 0.9, bins=11).tolist() == pytest.approx(
        list(range(0, 11))
    )
    with pytest.raises(MbrlError, match="critic_v_min"):
        critic_support(make_spec("cartpole-swingup"), 0.99)


def test_step_returns_finite_metrics_changes_weights_and_copies_targets():
    learner = MPOLearner(make_spec(), tiny_config())
    policy0, critic0 = snapshot(learner.policy), snapshot(learner.critic)
    target0 = snapshot(learner.target_policy)
    metrics = learner.step(make_batch(0))
    assert learner.steps == 1
    for key in (
        "critic_loss",
        "policy_loss",
        "bc_loss",
        "temperature_loss",
        "alpha_loss",
        "temperature",
        "alpha_mean",
        "alpha_std",
        "kl_mean",
        "kl_std",
        "kl_nonparametric_rel",
        "q_mean",
        "q_min",
        "q_max",
        "retrace_target_mean",
        "support_clipped_fraction",
        "policy_std_mean",
        "grad_norm_critic",
        "grad_norm_policy",
        "grad_norm_duals",
    ):
        assert np.isfinite(metrics[key]), key
    assert not same(policy0, snapshot(learner.policy)) and not same(
        critic0, snapshot(learner.critic)
    )
    assert same(target0, snapshot(learner.target_policy))  # no copy before step 2
    assert not same(snapshot(learner.policy), snapshot(learner.target_policy))
    learner.step(make_batch(1))
    assert same(snapshot(learner.policy), snapshot(learner.target_policy))
    assert same(snapshot(learner.critic), snapshot(learner.target_critic))
    learner.step(make_batch(2))
    assert not same(snapshot(learner.policy), snapshot(learner.target_policy))
    # actors get the target policy's weights, as CPU copies
    weights = learner.actor_weights()
    assert same(weights, snapshot(learner.target_policy))
    assert all(not w.requires_grad for w in weights.values())
    assert learner.log_temperature.item() >= -18.0


def test_bc_only_and_duals_clipped_at_minus_18():
    learner = MPOLearner(
        make_spec(), tiny_config(alpha=0.0, bc_weight=1.0, init_log_alpha_mean=-17.99, dual_lr=1.0)
    )
    metrics = learner.step(make_batch(0))
    assert metrics["policy_total_loss"] == pytest.approx(metrics["bc_loss"])
    assert learner.log_alpha_mean.min().item() >= -18.0


def test_state_dict_round_trip_gives_bit_identical_next_steps():
    config = tiny_config()
    a = MPOLearner(make_spec(), config)
    for i in range(3):
        a.step(make_batch(i))
    state = a.state_dict()
    expected = [a.step(make_batch(10 + i)) for i in range(2)]
    b = MPOLearner(make_spec(), config)
    b.step(make_batch(99))  # some other history, to be overwritten
    b.load_state_dict(state)
    assert b.steps == 3
    got = [b.step(make_batch(10 + i)) for i in range(2)]
    assert got == expected
    assert same(snapshot(a.policy), snapshot(b.policy)) and same(
        snapshot(a.target_critic), snapshot(b.target_critic)
    )
    with pytest.raises(MbrlError, match="different MPO config"):
        MPOLearner(make_spec(), tiny_config(epsilon=0.5)).load_state_dict(state)


def test_nan_reward_raises_naming_the_critic_loss_and_leaves_weights_unchanged():
    learner = MPOLearner(make_spec(), tiny_config())
    learner.step(make_batch(0))
    before = [
        snapshot(m)
        for m in (learner.policy, learner.critic, learner.target_policy, learner.target_critic)
    ]
    duals = [
        t.detach().clone()
        for t in (learner.log_temperature, learner.log_alpha_mean, learner.log_alpha_std)
    ]
    batch = make_batch(1)
    batch.rewards[2, 1] = np.nan
    with pytest.raises(MbrlError, match="non-finite critic loss"):
        learner.step(batch)
    after = [
        snapshot(m)
        for m in (learner.policy, learner.critic, learner.target_policy, learner.target_critic)
    ]
    assert all(same(x, y) for x, y in zip(before, after))
    assert all(
        torch.equal(d, t)
        for d, t in zip(
            duals, (learner.log_temperature, learner.log_alpha_mean, learner.log_alpha_std)
        )
    )
    assert learner.steps == 1


def test_the_critic_support_clips_and_warns_once():
    learner = MPOLearner(make_spec(), tiny_config(critic_v_min=0.0, critic_v_max=1.0))
    with pytest.warns(UserWarning, match="critic support"):
        metrics = learner.step(make_batch(0, reward_scale=50.0))
    assert metrics["support_clipped_fraction"] > 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        metrics = learner.step(make_batch(1, reward_scale=50.0))  # counted again, not warned again
    assert metrics["support_clipped_fraction"] > 0.5
    inside = MPOLearner(make_spec(), tiny_config()).step(make_batch(0))
    assert inside["support_clipped_fraction"] == 0.0


def test_bf16_step_is_finite_and_close_to_fp32():
    fp32 = MPOLearner(make_spec(), tiny_config()).step(make_batch(0))
    bf16 = MPOLearner(make_spec(), tiny_config(), precision="bf16").step(make_batch(0))
    assert all(np.isfinite(v) for v in bf16.values())
    assert bf16["critic_loss"] == pytest.approx(fp32["critic_loss"], rel=0.02)
    assert bf16["bc_loss"] == pytest.approx(fp32["bc_loss"], rel=1e-5)  # the policy stays fp32
    with pytest.raises(MbrlError, match="precision"):
        MPOLearner(make_spec(), tiny_config(), precision="fp16")


def test_critic_learns_a_constant_reward():
    """r = 1 always, no termination: Q converges to the fixed point 1 / (1 - γ) = 2 at γ = 0.5."""
    config = tiny_config(
        critic_v_min=0.0, critic_v_max=10.0, discount=0.5, critic_lr=3e-3, target_update_period=10
    )
    learner = MPOLearner(make_spec(), config)
    batch = make_batch(0, b=16, t=3)
    batch.rewards[:] = 1.0
    batch.discounts[:] = 1.0
    first = learner.step(batch)
    assert first["q_mean"] == pytest.approx(5.0, abs=0.5)  # near-uniform initial distribution
    for _ in range(300):
        metrics = learner.step(batch)
    assert metrics["q_mean"] == pytest.approx(2.0, abs=0.3)
    assert metrics["retrace_target_mean"] == pytest.approx(2.0, abs=0.3)


def test_compiled_target_critic_matches_eager_steps():
    """--compile changes rounding only: three steps from the same init stay within 1e-4 of eager."""
    spec, batch = make_spec(), make_batch()
    eager, compiled = MPOLearner(spec, tiny_config()), MPOLearner(spec, tiny_config())
    compiled.enable_compile()
    assert compiled.compiled and not eager.compiled
    for _ in range(3):
        m_eager, m_compiled = eager.step(batch), compiled.step(batch)
    assert abs(m_eager["critic_loss"] - m_compiled["critic_loss"]) < 1e-4
    assert abs(m_eager["value_mean"] - m_compiled["value_mean"]) < 1e-4
    for (name, a), b in zip(
        eager.critic.state_dict().items(), compiled.critic.state_dict().values()
    ):
        torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4, msg=name)


@pytest.mark.parametrize("value", [0.0, 12.5, 61.0, 100.0])
def test_critic_init_value_sets_where_q_starts(value):
    """Q of a fresh critic is the given value for any state and action; the default is the
    support's middle (walker: [0, 100] -> 50)."""
    spec = make_spec()
    obs = {k: torch.as_tensor(v[:, 0]) for k, v in make_batch().observations.items()}
    actions = torch.rand(6, 2) * 2 - 1
    for init, expected in ((value, value), (None, 50.0)):
        learner = MPOLearner(spec, tiny_config(critic_init_value=init))
        from mbrl_tools.agents.mpo.networks import flat_observation

        q = learner.critic.mean(learner.critic(flat_observation(spec, obs, 1), actions))
        assert torch.allclose(q, torch.full_like(q, expected), atol=0.5), (init, q)


def test_critic_init_value_outside_the_support_is_clipped_into_it():
    from mbrl_tools.agents.mpo.networks import initial_logits

    support = torch.linspace(0.0, 100.0, 21)
    for value, expected in ((-30.0, 0.0), (250.0, 100.0), (33.3, 33.3)):
        mean = float(torch.softmax(initial_logits(support, value), -1) @ support)
        assert mean == pytest.approx(
            expected, abs=0.06
        )  # at an end, the uniform floor moves it by 1e-3 x 50


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), True, "zero"])
def test_bad_critic_init_value_is_refused(bad):
    with pytest.raises(MbrlError, match="critic_init_value must be a finite number"):
        MPOConfig(critic_init_value=bad)


def test_critic_values_the_executed_action():
    """Q(o, a) = Q(o, clip(a)) for actions beyond the bounds (the environment executes clip(a));
    with critic_clip_actions off the critic extrapolates instead."""
    from mbrl_tools.agents.mpo.networks import flat_observation

    spec = make_spec()
    obs = flat_observation(
        spec, {k: torch.as_tensor(v[:, 0]) for k, v in make_batch().observations.items()}, 1
    )
    wide = torch.tensor(
        [[2.5, -3.0], [0.3, 1.7], [-0.2, 0.4], [5.0, 5.0], [-1.0, 1.0], [0.0, -9.0]]
    )
    for clip in (True, False):
        critic = MPOLearner(spec, tiny_config(critic_clip_actions=clip)).critic
        with torch.no_grad():
            for layer in critic.modules():  # weights large enough that actions matter
                if isinstance(layer, torch.nn.Linear):
                    layer.weight.normal_()
            same = torch.allclose(critic(obs, wide), critic(obs, wide.clamp(-1, 1)))
        assert same == clip


def test_critic_clip_actions_must_be_a_bool():
    with pytest.raises(MbrlError, match="critic_clip_actions must be true or false, got 1"):
        MPOConfig(critic_clip_actions=1)
