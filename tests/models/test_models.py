"""Structured dynamics model: fused networks, model equations, normaliser, ensemble, loading."""

import numpy as np
import pytest
import torch

from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.models.baselines import NoChange, PlainMLPDynamics
from mbrl_tools.models.dynamics import StructuredDynamics
from mbrl_tools.models.ensemble import Ensemble, member_masks
from mbrl_tools.models.losses import multistep_loss, one_step_nll, open_loop
from mbrl_tools.models.networks import GroupMLP
from mbrl_tools.models.normalizer import Normalizer
from mbrl_tools.models.structure import ObsLayout, embodiment_groups

GROUPS = (
    ("joints_pos", 8),
    ("joints_vel", 8),
    ("sensors_velocimeter", 3),
    ("sensors_gyro", 3),
    ("end_effectors_pos", 12),
    ("world_zaxis", 3),
)


def ant_spec(name="ant-walk-forward", embodiment="ant") -> TaskSpec:
    groups = tuple(ObsGroup(n, (s,), True) for n, s in GROUPS) + (
        ObsGroup("target_direction", (3,), False),
    )
    return TaskSpec(
        name=name,
        embodiment=embodiment,
        observation_groups=groups,
        action_shape=(8,),
        action_minimum=(-1.0,) * 8,
        action_maximum=(1.0,) * 8,
        control_dt=0.02,
        physics_dt=0.005,
        episode_steps=100,
        task_state_size=3,
        physics_state_size=10,
    )


def unit_normalizer(spec: TaskSpec) -> Normalizer:
    p, nu, d = spec.proprio_size, spec.action_size, sum(g.size for g in spec.observation_groups)
    return Normalizer(
        np.zeros(p + nu, np.float32),
        np.ones(p + nu, np.float32),
        np.zeros(p, np.float32),
        np.ones(p, np.float32),
        np.ones(d, np.float32),
    )


def random_obs(spec: TaskSpec, b: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(b, ObsLayout.from_spec(spec).size, generator=g)
    obs[:, -3:] = torch.nn.functional.normalize(obs[:, -3:], dim=-1)
    return obs


def test_fused_group_mlp_equals_separate_mlps():
    net = GroupMLP(45, [8, 8, 3, 3, 12, 3], (32, 16, 24))
    x = torch.randn(7, 45)
    fused = net(x)
    assert fused.shape == (7, 37) and fused.dtype == torch.float32
    assert torch.allclose(fused, net.separate()(x), atol=1e-5)


def test_fused_padding_never_leaks_into_outputs():
    net = GroupMLP(5, [1, 4], (8,))
    with torch.no_grad():
        net.out_w[0, :, 1:] = 100.0  # padding columns of the 1-output group
    assert torch.allclose(net(torch.ones(2, 5)), net.separate()(torch.ones(2, 5)), atol=1e-5)


def test_step_shapes_dtypes_and_task_direction_stays_unit():
    spec = ant_spec()
    model = StructuredDynamics(spec, unit_normalizer(spec), hidden=(16,))
    obs, act = random_obs(spec, 11), torch.rand(11, 8) * 2 - 1
    nxt = model.step(obs, act)
    assert nxt.shape == obs.shape and nxt.dtype == torch.float32
    assert torch.allclose(nxt[:, -3:].norm(dim=-1), torch.ones(11), atol=1e-5)


def test_model_equations_with_a_zero_network():
    """m = 0 everywhere: every group stays put except q_{t+1} = q_t + qdot_{t+1} dt."""
    spec = ant_spec()
    model = StructuredDynamics(spec, unit_normalizer(spec), hidden=(16,))
    with torch.no_grad():
        model.net.out_w.zero_()
        model.net.out_b.zero_()
    layout = model.layout
    obs = random_obs(spec, 5)
    nxt = model.step(obs, torch.zeros(5, 8))
    q, qd = layout.slices["joints_pos"], layout.slices["joints_vel"]
    assert torch.allclose(nxt[:, qd], obs[:, qd])
    assert torch.allclose(nxt[:, q], obs[:, q] + obs[:, qd] * 0.02)
    assert torch.allclose(nxt[:, 16:37], obs[:, 16:37])
    # gyro unchanged: the target direction rotates by the current gyro over dt
    from mbrl_tools.models.integration import rotate_by_rate_inverse

    gyro = obs[:, layout.slices["sensors_gyro"]]
    assert torch.allclose(nxt[:, -3:], rotate_by_rate_inverse(obs[:, -3:], gyro, 0.02), atol=1e-6)


def test_rate_targets_invert_integration():
    """The normalised one-step targets, fed back through the equations, give s_{t+1} exactly."""
    spec = ant_spec()
    norm = unit_normalizer(spec)
    norm.output_mean[:] = 0.3
    norm.output_std[:] = 2.0
    model = StructuredDynamics(spec, norm, hidden=(8,))
    obs, nxt = random_obs(spec, 6, 0), random_obs(spec, 6, 1)
    rebuilt = model.integrate(obs, model.rate_targets(obs, nxt))
    assert torch.allclose(rebuilt[:, :37], nxt[:, :37], atol=1e-5)


def test_unknown_embodiment_is_refused_by_name():
    with pytest.raises(MbrlError, match="embodiment 'spot'.*EMBODIMENT_GROUPS"):
        embodiment_groups(ant_spec(embodiment="spot"))


def test_multistep_loss_is_the_papers_mean_over_steps():
    spec = ant_spec()
    obs = torch.zeros(3, 4, 40)
    obs[:, 2, 0] = 1.0  # s_3 differs from s_1 by 1 in one dimension
    loss = multistep_loss(NoChange(spec), obs, torch.zeros(3, 3, 8), torch.ones(40))
    assert loss.item() == pytest.approx(1.0 / 3.0)
    loss2 = multistep_loss(NoChange(spec), obs, torch.zeros(3, 3, 8), torch.full((40,), 2.0))
    assert loss2.item() == pytest.approx(1.0 / 12.0)


def test_open_loop_feeds_predictions_back():
    spec = ant_spec()
    model = StructuredDynamics(spec, unit_normalizer(spec), hidden=(8,))
    obs, acts = random_obs(spec, 2), torch.zeros(2, 3, 8)
    preds = open_loop(model, obs, acts)
    assert torch.allclose(
        preds[:, 2], model.step(model.step(model.step(obs, acts[:, 0]), acts[:, 1]), acts[:, 2])
    )


def test_ensemble_ts_infinity_split_and_member_halves():
    spec = ant_spec()
    ens = Ensemble(spec, unit_normalizer(spec), 3, hidden=(8,), stochastic=True)
    obs, act = random_obs(spec, 9), torch.zeros(9, 8)
    out = ens.step(obs, act, sample=False)
    for i, m in enumerate(ens.members):  # particles 3i..3i+2 belong to member i
        assert torch.allclose(out[3 * i : 3 * i + 3], m.step(obs[3 * i : 3 * i + 3], act[:3]))
    members = torch.tensor([2, 0, 1, 2, 0, 1, 2, 0, 1])
    out2 = ens.step(obs, act, sample=False, members=members)
    assert torch.allclose(out2[0], ens.members[2].step(obs[:1], act[:1])[0])
    masks = member_masks(3, 10, torch.Generator().manual_seed(0))
    assert masks.shape == (3, 10) and (masks.sum(1) == 5).all()
    assert not torch.equal(masks[0], masks[1])


def test_stochastic_sampling_bounded_and_nll_trains():
    spec = ant_spec()
    torch.manual_seed(0)
    member = StructuredDynamics(spec, unit_normalizer(spec), hidden=(16,), stochastic=True)
    obs = random_obs(spec, 8 * 4).view(8, 4, -1)
    acts = torch.zeros(8, 3, 8)
    _, logvar = member.rate_distribution(obs[:, 0], acts[:, 0])
    assert (logvar >= -10).all() and (logvar <= 1).all()
    opt = torch.optim.Adam(member.parameters(), lr=1e-2)
    first = one_step_nll(member, obs, acts).item()
    for _ in range(30):
        loss = one_step_nll(member, obs, acts)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first
    a = member.step(obs[:, 0], acts[:, 0], sample=True, generator=torch.Generator().manual_seed(1))
    b = member.step(obs[:, 0], acts[:, 0], sample=False)
    assert not torch.allclose(a, b)


def test_plain_mlp_baseline_predicts_whole_observation():
    from mbrl_tools.data.episode import Episode

    spec = ant_spec()
    obs = {
        g.name: np.random.default_rng(0).normal(size=(6, g.size)).astype(np.float32)
        for g in spec.observation_groups
    }
    ep = Episode(
        0,
        0,
        obs,
        np.zeros((5, 8), np.float32),
        np.zeros(5, np.float32),
        np.ones(5, np.float32),
        np.zeros(5, np.float32),
        np.zeros((6, 10)),
        np.zeros((6, 3)),
    )
    model = PlainMLPDynamics(spec, [ep], hidden=(8,))
    out = model.step(random_obs(spec, 4), torch.zeros(4, 8))
    assert out.shape == (4, 40)


def test_layout_flatten_roundtrip():
    spec = ant_spec()
    layout = ObsLayout.from_spec(spec)
    obs = {g.name: torch.randn(2, 5, g.size) for g in spec.observation_groups}
    flat = layout.flatten(obs)
    assert flat.shape == (2, 5, 40)
    back = layout.unflatten(flat)
    assert all(torch.equal(back[k], obs[k]) for k in obs)
    with pytest.raises(MbrlError, match="target_direction"):
        layout.flatten({k: v for k, v in obs.items() if k != "target_direction"})


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_model_runs_on_cuda():
    spec = ant_spec()
    model = StructuredDynamics(spec, unit_normalizer(spec), hidden=(16,)).to("cuda")
    obs = random_obs(spec, 4)
    out = model.step(obs.cuda(), torch.zeros(4, 8, device="cuda"))
    cpu = model.cpu().step(obs, torch.zeros(4, 8))
    assert torch.allclose(out.cpu(), cpu, atol=1e-5)


def test_learned_model_implements_the_planner_interface():
    from mbrl_tools.models.learned import LearnedModel
    from mbrl_tools.models.interface import Model

    spec = ant_spec()
    ens = Ensemble(spec, unit_normalizer(spec), 2, hidden=(8,), stochastic=False)
    model = LearnedModel(ens, spec, evaluation="fused")
    assert isinstance(model, Model)
    layout = ObsLayout.from_spec(spec)
    obs = layout.unflatten(random_obs(spec, 1)[0])
    state = model.start(None, {k: v.numpy() for k, v in obs.items()}, 6)
    assert state.members.tolist() == [0, 0, 0, 1, 1, 1]
    tr = model.step(state, torch.zeros(6, 8))
    assert tr.reward.shape == (6,) and tr.observation["target_direction"].shape == (6, 3)
    expected = (tr.observation["sensors_velocimeter"] * tr.observation["target_direction"]).sum(-1)
    assert torch.allclose(tr.reward, expected)
    moved = model.reorder(tr.state, torch.tensor([5, 5, 0, 1, 2, 3]))
    assert moved.members.tolist() == [1, 1, 0, 0, 0, 1]  # members travel with trajectories
    sep = LearnedModel(
        Ensemble(spec, unit_normalizer(spec), 1, hidden=(8,), stochastic=False),
        spec,
        evaluation="separate",
    )
    assert sep.step(sep.start(None, obs, 3), torch.zeros(3, 8)).observation["joints_pos"].shape == (
        3,
        8,
    )


def test_a_stochastic_models_noise_follows_the_planning_calls_seed():
    """The ensemble's output noise comes from the planning call's seed, not torch's global RNG:
    an episode's plans are the same whatever the process ran before (another row, a worker's
    other episodes), and a planner's own stream is untouched."""
    from mbrl_tools.models.learned import LearnedModel
    from mbrl_tools.planners.config import PlannerConfig
    from mbrl_tools.planners.smc import SMCPlanner
    from mbrl_tools.policies.gaussian import FixedGaussianProposal

    spec = ant_spec()
    torch.manual_seed(0)
    model = LearnedModel(Ensemble(spec, unit_normalizer(spec), 2, hidden=(8,)), spec)
    assert model.stochastic
    obs = {
        k: v.numpy() for k, v in ObsLayout.from_spec(spec).unflatten(random_obs(spec, 1)[0]).items()
    }

    def plan(seed):
        planner = SMCPlanner(
            FixedGaussianProposal(spec, 0.5), PlannerConfig("smc", samples=8, horizon=3)
        )
        return planner.act(model, None, obs, torch.Generator().manual_seed(seed))[0]

    first = plan(5)
    torch.randn(1000)  # what another row's episode would leave in the global RNG
    assert np.array_equal(plan(5), first)
    assert not np.array_equal(plan(6), first)

    def step(seed):
        model.seed_noise(torch.Generator().manual_seed(seed))
        return model.step(model.start(None, obs, 4), torch.zeros(4, 8)).state.observation

    assert torch.equal(step(3), step(3)) and not torch.equal(step(3), step(4))
    deterministic = LearnedModel(
        Ensemble(spec, unit_normalizer(spec), 2, hidden=(8,), stochastic=False), spec
    )
    deterministic.seed_noise(torch.Generator().manual_seed(3))
    assert not deterministic.stochastic and deterministic.noise is None


def test_quaternion_distance_is_sign_invariant():
    from mbrl_tools.models.kinematics_model import quaternion_distance

    q = torch.nn.functional.normalize(torch.randn(5, 4), dim=-1)
    assert torch.allclose(quaternion_distance(q, -q), torch.zeros(5), atol=1e-6)
    ident, flip = torch.tensor([1.0, 0, 0, 0]), torch.tensor([0.0, 0, 0, 1])  # 180 deg about z
    assert quaternion_distance(ident, flip).item() == pytest.approx(1.0)


def test_kinematics_model_learns_a_planar_two_link_chain():
    from mbrl_tools.models.kinematics_model import KinematicsModel, kinematics_loss

    torch.manual_seed(0)
    q = torch.rand(256, 2) * 2 - 1
    a1, a2 = q[:, 0], q[:, 0] + q[:, 1]
    elbow = torch.stack([torch.cos(a1), torch.sin(a1), torch.zeros_like(a1)], -1)
    tip = elbow + torch.stack([torch.cos(a2), torch.sin(a2), torch.zeros_like(a2)], -1)
    quat = lambda a: torch.stack([torch.cos(a / 2), 0 * a, 0 * a, torch.sin(a / 2)], -1)
    pos, quats = torch.stack([elbow, tip], 1), torch.stack([quat(a1), quat(a2)], 1)
    model = KinematicsModel(2, 2, hidden=(32, 32))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    first = kinematics_loss(model, q, pos, quats).item()
    for _ in range(200):
        loss = kinematics_loss(model, q, pos, quats)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.05 * first
    p, qq = model(q[:3])
    assert p.shape == (3, 2, 3) and torch.allclose(qq.norm(dim=-1), torch.ones(3, 2))


def test_open_loop_errors_score_a_stochastic_ensemble_on_its_mean_predictions():
    from mbrl_tools.models.evaluation import open_loop_errors

    spec = ant_spec()
    torch.manual_seed(0)
    ens = Ensemble(spec, unit_normalizer(spec), 2, hidden=(8,), stochastic=True)
    with torch.no_grad():  # a large predicted variance: sampled rollouts would be far from the mean
        for m in ens.members:
            m.net.out_b.fill_(0.5)
    layout = ObsLayout.from_spec(spec)
    obs = random_obs(spec, 6 * 4).view(6, 4, -1)
    actions = torch.zeros(6, 3, 8)
    variance = torch.ones(layout.size, dtype=torch.float64)
    first = open_loop_errors(ens, obs, actions, layout, variance)
    again = open_loop_errors(ens, obs, actions, layout, variance)
    assert first == again  # no sampling noise
    with torch.no_grad():
        mean = open_loop(ens, obs[:, 0], actions, sample=False)
    expected = (mean - obs[:, 1:]).pow(2).double().mean(0).mean(1)
    assert np.allclose(first["nmse"], expected.numpy())
