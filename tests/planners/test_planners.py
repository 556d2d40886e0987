"""SMC, CEM, MPPI and random shooting on a 1-D point mass with a known optimum; NaN particles; determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbrl_tools.core.spec import ObsGroup, TaskSpec
from mbrl_tools.planners.base import Proposal
from mbrl_tools.planners.cem import CEMPlanner
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.models.interface import Model, Transition
from mbrl_tools.planners.mppi import MPPIPlanner
from mbrl_tools.planners.random_shooting import RandomShootingPlanner
from mbrl_tools.planners.smc import SMCPlanner
from mbrl_tools.policies.gaussian import FixedGaussianProposal

DT = 0.2
SPEC = TaskSpec(
    name="point-mass",
    embodiment="point",
    control_dt=DT,
    physics_dt=DT,
    episode_steps=50,
    observation_groups=(ObsGroup("position", (1,), True), ObsGroup("velocity", (1,), True)),
    action_shape=(1,),
    action_minimum=(-1.0,),
    action_maximum=(1.0,),
    task_state_size=0,
    physics_state_size=2,
)


class PointMass:
    """x'' = u, semi-implicit Euler; reward −(x' − goal)². State: [S, 2] tensor."""

    spec = SPEC
    device = torch.device("cpu")

    def __init__(self, goal: float = 1.0):
        self.goal = goal
        self.calls = 0

    def start(self, env, observation, num_particles):
        x = torch.tensor([float(observation["position"][0]), float(observation["velocity"][0])])
        return x.expand(num_particles, 2).clone()

    def observe(self, state):
        return {"position": state[:, :1], "velocity": state[:, 1:]}

    def step(self, state, actions):
        self.calls += 1
        u = actions[:, 0].clamp(-1, 1)
        v = state[:, 1] + DT * u
        x = state[:, 0] + DT * v
        new = torch.stack([x, v], dim=1)
        return Transition(
            new, self.observe(new), -((x - self.goal) ** 2), torch.zeros(len(x), dtype=torch.bool)
        )

    def reorder(self, state, indices):
        return state[indices]

    # the real system, for closed-loop tests
    def true_step(self, x, v, u):
        v = v + DT * float(np.clip(u, -1, 1))
        return x + DT * v, v


class NaNModel(PointMass):
    """Every third particle (by position in the batch) returns NaN: reward or observation."""

    def __init__(self, goal=1.0, every=3, all_nan=False):
        super().__init__(goal)
        self.every, self.all_nan = every, all_nan

    def step(self, state, actions):
        out = super().step(state, actions)
        bad = torch.zeros(len(state), dtype=torch.bool)
        bad[:: self.every] = True
        if self.all_nan:
            bad[:] = True
        reward = torch.where(bad, torch.nan, out.reward)
        new = out.state.clone()
        new[1 :: 2 * self.every, 1] = torch.inf  # some particles: inf observation instead
        reward = torch.where(torch.isinf(new[:, 1]), 0.0, reward)
        return Transition(new, self.observe(new), reward, out.terminated)


def obs(x: float, v: float) -> dict[str, np.ndarray]:
    return {"position": np.array([x]), "velocity": np.array([v])}


PROPOSAL = FixedGaussianProposal(SPEC, std=1.0)
PLANNERS = {
    "smc": lambda: SMCPlanner(
        PROPOSAL, PlannerConfig("smc", samples=200, horizon=10, temperature=0.05)
    ),
    "cem": lambda: CEMPlanner(
        PROPOSAL, PlannerConfig("cem", samples=200, horizon=10, iterations=3, elite=0.1, sigma=0.5)
    ),
    "mppi": lambda: MPPIPlanner(
        PROPOSAL,
        PlannerConfig(
            "mppi", samples=200, horizon=10, mppi_temperature=0.2, mppi_noise=0.5, mppi_iterations=2
        ),
    ),
    "random-shooting": lambda: RandomShootingPlanner(
        PROPOSAL, PlannerConfig("random-shooting", samples=200, horizon=10)
    ),
}


def fresh(planner, model, observation, seed):
    """One planning call from a fresh episode (MPPI forgets its warm start)."""
    planner.reset()
    return planner.act(model, None, observation, seed)


def test_interfaces():
    assert isinstance(PointMass(), Model)
    assert isinstance(PROPOSAL, Proposal)


@pytest.mark.parametrize("name", PLANNERS)
@pytest.mark.parametrize("goal", [1.0, -1.0])
def test_first_action_points_at_the_goal(name, goal):
    planner = PLANNERS[name]()
    actions = [fresh(planner, PointMass(goal), obs(0.0, 0.0), seed)[0] for seed in range(5)]
    for action in actions:
        assert action.shape == (1,) and np.isfinite(action).all()
    assert np.mean(actions) * np.sign(goal) > 0.5  # full throttle towards the goal (optimum: ±1)
    # moving fast towards the goal right next to it: brake
    brake = [
        fresh(planner, PointMass(goal), obs(goal * 0.9, goal * 1.0), seed)[0] for seed in range(5)
    ]
    assert np.mean(brake) * np.sign(goal) < -0.3


@pytest.mark.parametrize("name", PLANNERS)
def test_closed_loop_reaches_the_goal(name):
    planner, model = PLANNERS[name](), PointMass(1.0)
    x = v = 0.0
    positions = []
    for t in range(30):
        action, info = planner.act(model, None, obs(x, v), t)
        x, v = model.true_step(x, v, action[0])
        positions.append(x)
    assert abs(positions[-1] - 1.0) < 0.1 and abs(v) < 0.2
    assert max(abs(p - 1.0) for p in positions[-10:]) < 0.15  # and stays there
    assert info["nonfinite"] == 0 and not info["fallback"]


@pytest.mark.parametrize("name", PLANNERS)
def test_nan_particles_get_zero_weight_and_are_counted(name):
    planner = PLANNERS[name]()
    model = NaNModel(1.0)
    action, info = planner.act(model, None, obs(0.0, 0.0), 0)
    assert np.isfinite(action).all() and action[0] > 0.5  # still plans with the good particles
    samples, horizon = planner.config.samples, planner.config.horizon
    bad_per_step = len(range(0, samples, 3)) + len(
        range(1, samples, 6)
    )  # NaN rewards + inf observations
    if name == "smc":
        assert info["nonfinite"] == horizon * bad_per_step
    else:  # the others count sequences: every third fails at every step, plus the inf-observation ones
        iterations = {"mppi": lambda c: c.mppi_iterations, "cem": lambda c: c.iterations}.get(
            name, lambda c: 1
        )(planner.config)  # random shooting: one set of rollouts
        assert info["nonfinite"] == iterations * bad_per_step
    assert not info["fallback"]


@pytest.mark.parametrize("name", PLANNERS)
def test_all_nan_model_falls_back_to_a_finite_action(name):
    planner = PLANNERS[name]()
    action, info = planner.act(NaNModel(1.0, all_nan=True), None, obs(0.0, 0.0), 0)
    assert np.isfinite(action).all() and -1 <= action[0] <= 1
    assert info["nonfinite"] > 0
    if name in ("smc", "mppi", "random-shooting"):
        assert info["fallback"] and action[0] == 0.0  # the proposal's mean


@pytest.mark.parametrize("name", PLANNERS)
def test_deterministic_given_a_seed(name):
    planner = PLANNERS[name]()
    a = [fresh(planner, PointMass(), obs(1.0, 0.0), 7)[0] for _ in range(2)]
    others = [fresh(planner, PointMass(), obs(1.0, 0.0), seed)[0] for seed in range(8, 13)]
    np.testing.assert_array_equal(a[0], a[1])
    assert any(not np.array_equal(a[0], b) for b in others)  # the seed matters
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    np.testing.assert_array_equal(
        fresh(planner, PointMass(), obs(1.0, 0.0), g1)[0],
        fresh(planner, PointMass(), obs(1.0, 0.0), g2)[0],
    )


def test_smc_value_function_advantage():
    """With a value function that knows the future (−(x−goal)² / (1−γ)), SMC with H=1
    still heads for the goal; a constant value changes nothing (advantage = reward)."""
    base = SMCPlanner(PROPOSAL, PlannerConfig("smc", samples=200, horizon=3, temperature=0.05))
    const = SMCPlanner(
        PROPOSAL,
        PlannerConfig("smc", samples=200, horizon=3, temperature=0.05),
        value=lambda o: torch.full((o["position"].shape[0],), 5.0),
    )
    np.testing.assert_array_equal(
        base.act(PointMass(), None, obs(0.0, 0.0), 1)[0],
        const.act(PointMass(), None, obs(0.0, 0.0), 1)[0],
    )
    value = SMCPlanner(
        PROPOSAL,
        PlannerConfig("smc", samples=200, horizon=1, temperature=0.05),
        value=lambda o: -10 * (o["position"][:, 0] + 2 * o["velocity"][:, 0] - 1.0) ** 2,
    )
    actions = [value.act(PointMass(), None, obs(0.0, 0.0), s)[0][0] for s in range(5)]
    assert np.mean(actions) > 0.5


def test_smc_estimates_the_start_value_once_for_all_particles():
    """Every particle starts in s_0, so −V(s_0) must be one number: a value function whose
    estimate at s_0 is pure per-row noise (and 0 afterwards) changes nothing."""
    calls = []

    def noisy_then_zero(o):
        rows = o["position"].shape[0]
        calls.append(rows)
        if len(calls) == 1:
            return 1e3 * torch.randn(rows, generator=torch.Generator().manual_seed(0))
        return torch.zeros(rows)

    config = PlannerConfig("smc", samples=200, horizon=3, temperature=0.05, discount=0.99)
    base = SMCPlanner(PROPOSAL, config)
    noisy = SMCPlanner(PROPOSAL, config, value=noisy_then_zero)
    np.testing.assert_array_equal(
        base.act(PointMass(), None, obs(0.0, 0.0), 1)[0],
        noisy.act(PointMass(), None, obs(0.0, 0.0), 1)[0],
    )
    assert calls[0] == 1 and calls[1:] == [200] * 3, calls


def test_cem_terminal_value_is_used():
    # A value that rewards ending far on the negative side overrides the reward's goal at +1.
    planner = CEMPlanner(
        PROPOSAL,
        PlannerConfig("cem", samples=200, horizon=5, iterations=3, elite=0.1),
        value=lambda o: -100.0 * o["position"][:, 0],
    )
    actions = [planner.act(PointMass(1.0), None, obs(0.0, 0.0), s)[0][0] for s in range(3)]
    assert np.mean(actions) < -0.5


def test_smc_calls_the_model_once_per_step():
    model = PointMass()
    SMCPlanner(PROPOSAL, PlannerConfig("smc", samples=50, horizon=7)).act(model, None, obs(0, 0), 0)
    assert model.calls == 7
    model = PointMass()
    CEMPlanner(PROPOSAL, PlannerConfig("cem", samples=50, horizon=7, iterations=2)).act(
        model, None, obs(0, 0), 0
    )
    assert model.calls == 7 * 3  # proposal rollout + I iterations


# -- MPPI's own rules ----------------------------------------------------------------------


class RecordingPointMass(PointMass):
    """Remembers the actions and rewards of every batched step (the sequences MPPI scored)."""

    def __init__(self, goal=1.0):
        super().__init__(goal)
        self.actions, self.rewards = [], []

    def step(self, state, actions):
        out = super().step(state, actions)
        self.actions.append(actions.clone())
        self.rewards.append(out.reward.clone())
        return out

    def scored(self, horizon):
        """Candidates [S, H, 1] and returns [S] of the last open-loop evaluation."""
        return torch.stack(self.actions[-horizon:], 1), torch.stack(self.rewards[-horizon:], 1).sum(
            1
        )


def mppi(**changes):
    config = dict(samples=200, horizon=6, mppi_iterations=1, mppi_proposal=0.0, mppi_noise=0.5)
    return MPPIPlanner(PROPOSAL, PlannerConfig("mppi", **{**config, **changes}))


def test_mppi_with_a_tiny_temperature_takes_the_best_sampled_sequence():
    planner, model = mppi(mppi_temperature=1e-6), RecordingPointMass()
    action, info = planner.act(model, None, obs(0.0, 0.0), 3)
    candidates, returns = model.scored(6)
    best = int(torch.argmax(returns))
    torch.testing.assert_close(planner.plan, candidates[best], rtol=0, atol=1e-9)
    assert action[0] == pytest.approx(float(candidates[best, 0, 0])) and info[
        "best_return"
    ] == pytest.approx(float(returns[best]))
    assert info["ess_mean"] == pytest.approx(1.0)


def test_mppi_with_a_huge_temperature_averages_the_sampled_sequences():
    planner, model = mppi(mppi_temperature=1e6), RecordingPointMass()
    planner.act(model, None, obs(0.0, 0.0), 3)
    candidates, _ = model.scored(6)
    torch.testing.assert_close(planner.plan, candidates.mean(0), rtol=0, atol=1e-5)
    assert candidates.std(0).min() > 0.2  # they were spread: the mean is not any one of them
    # the weights themselves: softmax(R/λ) over the kept sequences, 0 for the others
    from mbrl_tools.planners.mppi import mppi_weights

    returns = torch.tensor([1.0, 2.0, float("nan"), 3.0])
    keep = torch.tensor([True, True, False, True])
    torch.testing.assert_close(
        mppi_weights(returns, 1e6, keep),
        torch.tensor([1 / 3, 1 / 3, 0, 1 / 3], dtype=torch.float64),
        rtol=0,
        atol=1e-5,
    )
    torch.testing.assert_close(
        mppi_weights(returns, 1e-6, keep), torch.tensor([0, 0, 0, 1.0], dtype=torch.float64)
    )
    w = mppi_weights(returns, 1.0, keep)
    assert w[3] / w[1] == pytest.approx(np.e) and w[2] == 0


def test_mppi_warm_starts_from_its_last_plan_shifted_and_reset_forgets_it():
    planner = mppi(mppi_noise=1e-6, mppi_temperature=1.0)
    planner.plan = torch.tensor([[0.1], [0.2], [0.3], [0.4], [0.5], [0.6]])
    action, _ = planner.act(PointMass(), None, obs(0.0, 0.0), 0)
    assert action[0] == pytest.approx(0.2, abs=1e-5)
    torch.testing.assert_close(
        planner.plan, torch.tensor([[0.2], [0.3], [0.4], [0.5], [0.6], [0.0]]), rtol=0, atol=1e-5
    )  # the new last step: the bounds' center
    planner.reset()
    action, _ = planner.act(PointMass(), None, obs(0.0, 0.0), 0)
    assert abs(action[0]) < 1e-5  # from the Gaussian proposal's mean rollout: zeros


class ConstantProposal:
    """Samples `value`; its mean is `mean_value` (= value unless given)."""

    def __init__(self, value, mean_value=None):
        self.value, self.mean_value = value, value if mean_value is None else mean_value

    def sample(self, observation, generator):
        return torch.full((observation["position"].shape[0], 1), self.value)

    def mean(self, observation):
        return torch.full((observation["position"].shape[0], 1), self.mean_value)


def test_mppi_mixes_in_proposal_sequences():
    config = PlannerConfig("mppi", samples=50, horizon=4, mppi_proposal=1.0, mppi_temperature=1.0)
    action, _ = MPPIPlanner(ConstantProposal(0.7), config).act(PointMass(), None, obs(0.0, 0.0), 0)
    assert action[0] == pytest.approx(0.7)  # every sequence came from the proposal
    model = RecordingPointMass()
    config = config.with_(mppi_proposal=0.2)
    assert config.own().num_proposal_sequences == 10  # MPPIConfig, the planner's own
    MPPIPlanner(ConstantProposal(0.7), config).act(model, None, obs(0.0, 0.0), 0)
    candidates, _ = model.scored(4)
    assert candidates.shape[0] == 50 and int((candidates == 0.7).all(dim=(1, 2)).sum()) == 10


class CliffPointMass(PointMass):
    """Reward −1 per step while alive; a particle past x = 0.3 falls: terminated, reward 0 after."""

    def start(self, env, observation, num_particles):
        return torch.cat(
            [super().start(env, observation, num_particles), torch.zeros(num_particles, 1)], 1
        )

    def step(self, state, actions):
        out = super().step(state[:, :2], actions)
        ended = (state[:, 2] > 0) | (out.state[:, 0] > 0.3)
        reward = torch.where(state[:, 2] > 0, 0.0, -1.0)
        new = torch.cat([out.state, ended[:, None].float()], 1)
        return Transition(new, self.observe(new), reward, ended)


@pytest.mark.parametrize("name", PLANNERS)
def test_fallen_particles_are_kept_with_reward_zero_or_dropped(name):
    """keep (the default): reward 0 after a fall beats −1 alive, so the planner walks off the
    cliff; drop: fallen particles get weight 0 and the planner stays on the safe side."""
    final = {}
    for terminated in ("keep", "drop"):
        planner = PLANNERS[name]()
        planner.config = planner.config.with_(terminated=terminated, horizon=5)
        assert ("terminated" in planner.config.keys()) == (terminated == "drop")
        model, x, v = CliffPointMass(), 0.0, 0.0
        planner.reset()
        for t in range(20):
            action, info = planner.act(model, None, obs(x, v), t)
            x, v = model.true_step(x, v, action[0])
            if x > 0.3:
                break
        final[terminated] = x
    assert final["keep"] > 0.3 and final["drop"] <= 0.3, final


def test_proposal_only_samples_and_clips():
    from mbrl_tools.planners import make_planner
    from mbrl_tools.planners.proposal_only import ProposalOnly

    planner = ProposalOnly(FixedGaussianProposal(SPEC, 5.0))
    actions = np.array([planner.act(PointMass(), None, obs(0, 0), s)[0] for s in range(50)])
    assert actions.shape == (50, 1) and (np.abs(actions) <= 1).all() and len(np.unique(actions)) > 2
    mean_action, _ = ProposalOnly(PROPOSAL, use_mean=True).act(None, None, obs(0, 0), 0)
    assert mean_action[0] == 0.0
    # proposal_mode: the config picks sampling (the default) or the mean
    shifted = ConstantProposal(-0.9, mean_value=0.3)
    assert make_planner(shifted, PlannerConfig("none")).act(PointMass(), None, obs(0, 0), 0)[0][
        0
    ] == pytest.approx(-0.9)
    assert make_planner(shifted, PlannerConfig("none", proposal_mode="mean")).act(
        PointMass(), None, obs(0, 0), 0
    )[0][0] == pytest.approx(0.3)
    assert (
        PlannerConfig("none", proposal_mode="mean").keys() == ["proposal_mode"]
        and PlannerConfig("none").keys() == []
    )


# -- with the ground-truth simulator on the Ant -------------------------------------------


@pytest.fixture(scope="module")
def ant():
    from mbrl_tools.envs.registry import make_task
    from mbrl_tools.models.simulator import SimulatorModel

    task = make_task("ant-walk-forward", episode_steps=100)
    return task, SimulatorModel(task, threads=2)


@pytest.mark.parametrize("name", ["smc", "cem", "mppi", "random-shooting"])
def test_simulator_planning_on_the_ant_is_deterministic_and_bounded(ant, name):
    from mbrl_tools.planners import make_planner

    task, model = ant
    proposal = FixedGaussianProposal(task.spec, 1.0)
    planner = make_planner(
        proposal, PlannerConfig(name, samples=16, horizon=3, iterations=2, mppi_iterations=2)
    )
    env = task.make_env(seed=1)
    timestep = env.reset()
    state_before = env.physics_state()
    planner.reset()
    a, info = planner.act(model, env, timestep.observation, 5)
    planner.reset()
    b, _ = planner.act(model, env, timestep.observation, 5)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(
        env.physics_state(), state_before
    )  # planning leaves the env alone
    assert a.shape == (8,) and np.isfinite(a).all() and (np.abs(a) <= 1).all()
    assert info["nonfinite"] == 0 and info["model_ms"] > 0


@pytest.mark.slow
def test_ground_truth_smc_walks_forward(ant):
    """Ground truth + SMC (and + MPPI) ≫ the Gaussian proposal alone, over 40 steps."""
    from mbrl_tools.planners.proposal_only import ProposalOnly

    task, model = ant
    proposal = FixedGaussianProposal(task.spec, 1.0)
    returns = {}
    for name, planner in (
        ("smc", SMCPlanner(proposal, PlannerConfig("smc", samples=50, horizon=5))),
        ("mppi", MPPIPlanner(proposal, PlannerConfig("mppi", samples=50, horizon=5))),
        ("none", ProposalOnly(proposal)),
    ):
        env = task.make_env(seed=0)
        timestep, total = env.reset(), 0.0
        planner.reset()
        for t in range(40):
            action, _ = planner.act(model, env, timestep.observation, t)
            timestep = env.step(action)
            total += timestep.reward
        returns[name] = total
    assert returns["smc"] > returns["none"] + 10.0, returns
    assert returns["mppi"] > returns["none"] + 10.0, returns


def test_simulator_open_loop_rollout_equals_steps(ant):
    task, model = ant
    env = task.make_env(seed=2)
    timestep = env.reset()
    start = model.start(env, timestep.observation, 5)
    actions = torch.rand(5, 4, 8, generator=torch.Generator().manual_seed(0)) * 2.4 - 1.2
    whole = model.rollout(start, actions)
    state, rewards = start, []
    for t in range(4):
        state, obs, reward, _ = model.step(state, actions[:, t])
        rewards.append(reward)
    np.testing.assert_array_equal(whole.state.rows, state.rows)
    torch.testing.assert_close(whole.reward, torch.stack(rewards, 1), rtol=0, atol=0)
    for name in obs:
        torch.testing.assert_close(whole.observation[name], obs[name], rtol=0, atol=0)
    assert whole.terminated.shape == (5, 4)
