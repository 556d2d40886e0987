"""The MPC agent's parts: behaviour log-probs and Retrace, the proposal mixture, schedules, the model learner."""

import math

import numpy as np
import pytest
import torch

from mbrl_tools.agents.mpc.actor import MixtureProposal, MPCActor, MPCSettings
from mbrl_tools.agents.mpc.learner import MPCLearner
from mbrl_tools.agents.mpc.model_learning import ModelLearner, build_agent_model, open_loop_errors
from mbrl_tools.agents.mpc.schedule import Constant, Linear, parse_schedule
from mbrl_tools.agents.mpo.config import MPOConfig
from mbrl_tools.agents.mpo.retrace import retrace_traces
from mbrl_tools.core.artifacts import load_checkpoint, make_metadata, save_checkpoint
from mbrl_tools.core.errors import MbrlError
from mbrl_tools.data.replay import Replay
from mbrl_tools.envs.registry import make_task
from mbrl_tools.models.losses import multistep_loss
from mbrl_tools.models.structure import ObsLayout
from mbrl_tools.planners.config import PlannerConfig
from mbrl_tools.policies.gaussian import GaussianPolicy

TASK, STEPS = "ant-walk-forward", 20
SMALL = dict(policy_hidden=(16, 16), critic_hidden=(16, 16), seed=1)


def _actor(p_plan=0.5, samples=8, planner="smc", **kw):
    settings = MPCSettings(
        p_plan=p_plan,
        planner=PlannerConfig(planner, samples=samples, horizon=2, temperature=0.1),
        critic_hidden=(16, 16),
        **kw,
    )
    return MPCActor(TASK, (16, 16), seed=5, task_config={"episode_steps": STEPS}, settings=settings)


def _learner(**kw):
    spec = make_task(TASK, episode_steps=STEPS).spec
    return MPCLearner(spec, MPOConfig.small(**SMALL), model_hidden=(16, 16), **kw)


@pytest.fixture(scope="module")
def trained():
    """A learner after 3 steps on policy-only data, and the replay holding it."""
    learner, actor = _learner(publish_critic=True), _actor()
    replay = Replay(10_000, 4, seed=0)
    for i in range(2):
        episode = actor.run_episode(learner.published(), i)  # no model yet: all π steps
        assert episode.info["planner_steps"] == 0 and set(episode.info["action_sources"]) == {"0"}
        replay.add(episode)
    for _ in range(3):
        learner.step(replay.sample(8))
    return learner, replay


def test_retrace_weights_stay_in_0_lambda_with_planner_actions(trained):
    learner, replay = trained
    actor = _actor(value_bootstrap=True)
    episode = actor.run_episode(learner.published(), 7)
    sources = np.array([c == "1" for c in episode.info["action_sources"]])
    assert sources.any() and (~sources).any() and episode.info["planner_steps"] == sources.sum()
    assert 0.2 < episode.info["planner_share"] < 0.8 and episode.info["plan_ms"] > 0
    obs = {g: torch.as_tensor(v[:-1]) for g, v in episode.observations.items()}
    actions = torch.as_tensor(episode.actions)
    with torch.no_grad():
        log_pi = learner.target_policy.log_prob(obs, actions)
        log_b = learner.target_policy.log_prob(
            obs, actions
        )  # the proposal π_b (w = 0): the actors' π
    log_mu = torch.as_tensor(episode.log_probs, dtype=torch.float32)
    # proposal steps store log π_b(a); planner steps log π_b(a) + log S (an upper bound of log q(a))
    np.testing.assert_allclose(log_mu[~sources], log_b[~sources], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(log_mu[sources], log_b[sources] + math.log(8), rtol=1e-4, atol=1e-3)
    lam = 0.9
    c = retrace_traces(log_pi, log_mu, lam)
    assert torch.all(c >= 0) and torch.all(c <= lam)
    assert torch.all(c[sources] <= lam / 8 + 1e-6)  # never more trust than 1/S in a planner action
    # and through the learner, on a batch mixing both sources
    replay.add(episode)
    metrics = learner.step(replay.sample(16))
    assert 0.0 <= metrics["retrace_c_mean"] <= 1.0 and math.isfinite(metrics["model_loss"])


def test_retrace_weights_stay_in_0_lambda_with_a_pretrained_proposal_mixed_in(trained):
    """Transfer's actor: π_b = w ρ + (1 - w) π (w 0.5 here). Proposal steps store log π_b(a) of
    that mixture, planner steps log π_b(a) + log S; Retrace's c stays in [0, λ]."""
    _, replay = trained
    learner = _learner(
        train_proposal=True, proposal_hidden=(16, 16), proposal_schedule=Constant(0.5)
    )
    for _ in range(3):
        learner.step(replay.sample(8))
    published = learner.published()
    assert published["proposal_weight"] == 0.5
    actor = _actor(proposal_hidden=(16, 16))
    episode = actor.run_episode(published, 7)
    assert actor.proposal.mixes and actor.proposal.weight == 0.5
    sources = np.array([c == "1" for c in episode.info["action_sources"]])
    assert sources.any() and (~sources).any()
    obs = {g: torch.as_tensor(v[:-1]) for g, v in episode.observations.items()}
    actions = torch.as_tensor(episode.actions)
    with torch.no_grad():
        log_pi = actor.policy.log_prob(obs, actions)
        log_rho = actor.task_proposal.log_prob(obs, actions)
    log_b = torch.log(0.5 * log_pi.exp() + 0.5 * log_rho.exp())
    log_mu = torch.as_tensor(episode.log_probs, dtype=torch.float32)
    np.testing.assert_allclose(log_mu[~sources], log_b[~sources], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(log_mu[sources], log_b[sources] + math.log(8), rtol=1e-4, atol=1e-3)
    with torch.no_grad():
        target = learner.target_policy.log_prob(obs, actions)
    c = retrace_traces(target, log_mu, 0.9)
    assert torch.all(c >= 0) and torch.all(c <= 0.9)


def test_actor_is_deterministic_and_p_plan_extremes(trained):
    learner, _ = trained
    a = _actor().run_episode(learner.published(), 3)
    b = _actor().run_episode(learner.published(), 3)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.log_probs, b.log_probs)
    assert _actor(p_plan=1.0).run_episode(learner.published(), 3).info["planner_share"] == 1.0
    zero = _actor(p_plan=0.0).run_episode(learner.published(), 3)
    assert zero.info["planner_steps"] == 0


def test_mixture_proposal_density_and_samples():
    spec = make_task(TASK, episode_steps=STEPS).spec
    torch.manual_seed(0)
    pi, rho = GaussianPolicy.policy(spec, (8,)), GaussianPolicy.proposal(spec, (8,))
    obs = {g.name: torch.randn(5, *g.shape) for g in spec.observation_groups}
    a = torch.randn(5, spec.action_size) * 0.3
    mix = MixtureProposal(pi, rho, 0.25)
    expected = torch.log(0.25 * rho.log_prob(obs, a).exp() + 0.75 * pi.log_prob(obs, a).exp())
    torch.testing.assert_close(mix.log_prob(obs, a), expected, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(MixtureProposal(pi, rho, 0.0).log_prob(obs, a), pi.log_prob(obs, a))
    torch.testing.assert_close(MixtureProposal(pi, rho, 1.0).log_prob(obs, a), rho.log_prob(obs, a))
    g = torch.Generator().manual_seed(0)
    assert MixtureProposal(pi, rho, 0.5).sample(obs, g).shape == (5, spec.action_size)


def test_schedules():
    assert Constant(0.3)(10**6) == 0.3
    anneal = parse_schedule("linear:1,0,100")
    assert (
        anneal == Linear(1.0, 0.0, 100)
        and anneal(0) == 1.0
        and anneal(50) == 0.5
        and anneal(500) == 0.0
    )
    for bad in ("2", "nan", "linear:1,0", "linear:1,0,0", "x"):
        with pytest.raises(MbrlError):
            parse_schedule(bad)


def _model_checkpoint(path, task, batch):
    from mbrl_tools.agents.mpc.model_learning import normalizer_from_arrays
    from mbrl_tools.models.structure import embodiment_groups

    spec = make_task(task, episode_steps=STEPS).spec
    layout, roles = ObsLayout.from_spec(spec), embodiment_groups(spec)
    stats = normalizer_from_arrays(
        layout.flatten(batch.observations).numpy(),
        batch.actions,
        layout,
        spec.control_dt,
        roles.joint_angles,
        roles.joint_velocities,
    )
    model = build_agent_model(spec, (16, 16), stats)
    meta = make_metadata(
        "dynamics-model",
        task,
        spec.to_json(),
        architecture=model.architecture(),
        normalizer=stats.to_json(),
    )
    save_checkpoint(path, meta, {"model": model.state_dict()})
    return model


def test_freeze_model_leaves_weights_bit_identical(trained, tmp_path):
    _, replay = trained
    saved = _model_checkpoint(tmp_path / "m.pt", TASK, replay.sample(8))
    learner = _learner(model_checkpoint=str(tmp_path / "m.pt"), freeze_model=True)
    for _ in range(3):
        metrics = learner.step(replay.sample(8))
    assert math.isfinite(metrics["model_loss"])
    for k, v in saved.state_dict().items():
        assert torch.equal(learner.models.model.state_dict()[k], v), k
    unfrozen = _learner(model_checkpoint=str(tmp_path / "m.pt"))
    unfrozen.step(replay.sample(8))
    assert not all(
        torch.equal(unfrozen.models.model.state_dict()[k], v) for k, v in saved.state_dict().items()
    )


def test_model_learner_lowers_the_open_loop_error(trained):
    _, replay = trained
    spec = make_task(TASK, episode_steps=STEPS).spec
    learner = ModelLearner(spec, hidden=(32, 32), learning_rate=1e-3, seed=0)
    held_out = _actor(p_plan=0.0).run_episode(None, 11)
    learner.step(replay.sample(16))
    layout = ObsLayout.from_spec(spec)
    before = open_loop_errors(learner.model, layout, [held_out])
    for _ in range(60):
        learner.step(replay.sample(16))
    after = open_loop_errors(learner.model, layout, [held_out])
    assert set(before) == {"model_error_h1", "model_error_h5", "model_error_h10"}
    assert after["model_error_h1"] < before["model_error_h1"]
    assert after["model_error_h5"] < before["model_error_h5"]


def test_a_planner_fallback_cuts_the_trace(trained):
    learner, _ = trained
    actor = _actor(p_plan=1.0)
    actor.planner.act = lambda model, env, obs, g: (
        np.zeros(8),
        {"plan_ms": 1.0, "fallback": True, "nonfinite": 8},
    )
    episode = actor.run_episode(learner.published(), 4)
    assert episode.info["planner_fallbacks"] == episode.length
    c = retrace_traces(torch.zeros(episode.length), torch.as_tensor(episode.log_probs), 1.0)
    assert torch.all(c == 0)


def test_enable_compile_reaches_the_mpo_learner_and_steps_stay_finite(trained, monkeypatch):
    """finetune --compile on an MPC variant: the MPC learner compiles its MPO learner's target
    critic (for real) and its model learner's multi-step loss (stubbed here: inductor's backward
    warm-up would add ~40 s; tests/stages/test_train_model.py's slow test compiles that loss)."""
    from mbrl_tools.models import fused_step

    _, replay = trained
    compiled_losses = []

    def stub(core, mode, eager_name):
        def wrapped(*args):
            compiled_losses.append(core)
            return core(*args)

        return wrapped

    monkeypatch.setattr(fused_step, "compile_with_fallback", stub)
    learner = _learner()
    learner.enable_compile()
    assert learner.mpo.compiled
    metrics = learner.step(replay.sample(8))
    assert math.isfinite(metrics["critic_loss"]) and math.isfinite(metrics["model_loss"])
    assert compiled_losses == [multistep_loss]  # the model's update went through the compiled loss


def test_bf16_actor_plans_through_the_fused_bf16_step(trained):
    """finetune --precision bf16: the MPC actor's model rollouts use LearnedModel's fused bf16 step."""
    learner, _ = trained
    actor = MPCActor(
        TASK,
        (16, 16),
        seed=5,
        task_config={"episode_steps": STEPS},
        settings=MPCSettings(
            p_plan=1.0,
            planner=PlannerConfig("smc", samples=8, horizon=2, temperature=0.1),
            critic_hidden=(16, 16),
            precision="bf16",
        ),
    )
    episode = actor.run_episode(learner.published(), 0)
    assert actor.model.precision == "bf16" and actor.model._fused is not None
    assert episode.info["planner_steps"] > 0 and np.all(np.isfinite(episode.actions))
    # SMC fused π's sampling into the model step (planners/fused.py), on this episode's weights
    assert actor.planner._fused_cache.get("fused") is actor.model.fused


def test_compile_setting_reaches_the_actors_learned_model(trained, monkeypatch):
    """finetune --compile: the MPC actor's planning model is built with compile=True (torch.compile
    stubbed to the identity: the wiring, not inductor's warm-up)."""
    from mbrl_tools.models import fused_step

    learner, _ = trained
    monkeypatch.setattr(fused_step, "_COMPILED", {})
    monkeypatch.setattr(torch, "compile", lambda fn, **kw: fn)
    actor = _actor(p_plan=1.0, precision="bf16", compile=True)
    episode = actor.run_episode(learner.published(), 2)
    assert actor.model.fused is not None and actor.model.fused.compiled
    assert episode.info["planner_steps"] > 0 and np.all(np.isfinite(episode.actions))
    assert not _actor(p_plan=1.0, precision="bf16").settings.compile


def test_compile_setting_reaches_the_value_function_and_keeps_its_values(trained, monkeypatch):
    """finetune --compile with the value bootstrap: V(s) (S x 10 critic forwards per horizon step)
    goes through compile_with_fallback (stubbed: the wiring), and gives the eager values."""
    from mbrl_tools.models import fused_step

    learner, _ = trained
    compiled = []
    monkeypatch.setattr(
        fused_step, "compile_with_fallback", lambda core, mode, name: compiled.append(core) or core
    )
    eager, traced = (_actor(p_plan=1.0, value_bootstrap=True, compile=c) for c in (False, True))
    for actor in (eager, traced):
        actor.load_weights(learner.published())
        actor.value.generator.manual_seed(3)
    assert traced.value._values_core in compiled and eager.value._values == eager.value._values_core
    obs = {g.name: torch.randn(6, *g.shape) for g in eager.spec.observation_groups}
    assert torch.equal(eager.value(obs), traced.value(obs)) and eager.value(obs).shape == (6,)


def test_bf16_actor_with_a_value_function_plans_through_the_fused_step(trained):
    """The fused SMC step with SMC's advantages r + V(s') - V(s) (value_bootstrap)."""
    learner, _ = trained
    actor = _actor(p_plan=1.0, value_bootstrap=True, precision="bf16")
    episode = actor.run_episode(learner.published(), 1)
    assert (
        actor.planner.value is not None
        and actor.planner._fused_cache.get("fused") is actor.model.fused
    )
    assert episode.info["planner_steps"] > 0 and np.all(np.isfinite(episode.actions))


@pytest.mark.parametrize("planner", ["cem", "mppi"])
def test_actor_plans_with_cem_or_mppi_and_cuts_their_traces(trained, planner):
    """--planner cem|mppi: the actor plans with it (MPPI reset each episode, so episodes are
    functions of their index) and stores FALLBACK_LOG_PROB at its steps (c = 0)."""
    from mbrl_tools.agents.mpc.actor import FALLBACK_LOG_PROB
    from mbrl_tools.planners import CEMPlanner, MPPIPlanner

    learner, _ = trained
    actor = _actor(planner=planner, value_bootstrap=True)
    assert isinstance(actor.planner, {"cem": CEMPlanner, "mppi": MPPIPlanner}[planner])
    a = actor.run_episode(learner.published(), 7)
    assert actor.planner.value is not None  # the critic's V: their terminal value
    sources = np.array([c == "1" for c in a.info["action_sources"]])
    assert sources.any() and (~sources).any() and a.info["nonfinite_particles"] == 0
    assert np.all(a.log_probs[sources] == FALLBACK_LOG_PROB) and np.all(a.log_probs[~sources] < 100)
    b = actor.run_episode(learner.published(), 7)  # the same actor again: nothing carried over
    np.testing.assert_array_equal(a.actions, b.actions)
    c = retrace_traces(torch.zeros(a.length), torch.as_tensor(a.log_probs), 1.0)
    assert torch.all(c[torch.as_tensor(sources)] == 0)


def test_actor_plans_with_random_shooting_and_bounds_its_density_as_smcs(trained):
    """--planner random-shooting: its action is one of S first actions drawn from π_b at the real
    state, so a planner step stores log π_b(a) + log S, as SMC's (not the trace-cutting point mass)."""
    from mbrl_tools.planners.random_shooting import RandomShootingPlanner

    learner, _ = trained
    actor = _actor(planner="random-shooting", p_plan=1.0, value_bootstrap=True)
    assert isinstance(actor.planner, RandomShootingPlanner)
    episode = actor.run_episode(learner.published(), 3)
    assert actor.planner.value is not None and set(episode.info["action_sources"]) == {"1"}
    obs = {
        g: torch.as_tensor(episode.observations[g][:-1], dtype=torch.float32) for g in actor.groups
    }
    with torch.no_grad():
        log_pi = (
            actor.proposal.log_prob(obs, torch.as_tensor(episode.actions, dtype=torch.float32))
            .double()
            .numpy()
        )
    np.testing.assert_allclose(episode.log_probs, log_pi + np.log(8), rtol=0, atol=1e-4)


def test_a_transferred_models_new_task_groups_get_their_loss_scale_from_the_first_batch(
    trained, tmp_path
):
    from mbrl_tools.models.normalizer import MIN_LOSS_STD

    _, replay = trained
    spec = make_task(TASK, episode_steps=STEPS).spec
    _model_checkpoint(tmp_path / "m.pt", TASK, replay.sample(8))
    blob = load_checkpoint(tmp_path / "m.pt", "dynamics-model")
    layout = ObsLayout.from_spec(spec)
    part = layout.slices["target_direction"]
    blob["state"]["model"]["loss_std"][part] = (
        1.0  # as transfer_model leaves a task group the source lacks
    )
    save_checkpoint(
        tmp_path / "t.pt",
        {**blob["metadata"], "loss_std_refit": ["target_direction"]},
        blob["state"],
    )
    before = blob["state"]["model"]["loss_std"].clone()
    batch = replay.sample(8)
    learner = ModelLearner(spec, checkpoint=str(tmp_path / "t.pt"))
    learner.step(batch)
    obs = layout.flatten(batch.observations).to(torch.float64)
    expected = obs.reshape(-1, layout.size).std(0)[part].clamp_min(MIN_LOSS_STD).float()
    after = learner.model.loss_std
    torch.testing.assert_close(after[part], expected)
    assert not torch.equal(after[part], before[part])
    mask = torch.ones(layout.size, dtype=torch.bool)
    mask[part] = False
    assert torch.equal(after[mask], before[mask])  # the carried scales are untouched
    assert learner.state_dict()["refit_loss_std"] == []  # once: a resume does not refit again
    frozen = ModelLearner(spec, checkpoint=str(tmp_path / "t.pt"), freeze=True)
    metrics = frozen.step(batch)
    assert torch.equal(
        frozen.model.loss_std, before
    )  # the frozen model's buffers stay bit-identical
    # ...while its reported loss and errors use the same refit scales as the finetuned model's
    torch.testing.assert_close(frozen.loss_std(), after)
    finetuned_before_update = ModelLearner(spec, checkpoint=str(tmp_path / "t.pt"), freeze=True)
    assert metrics["model_loss"] == pytest.approx(
        float(multistep_loss(finetuned_before_update.model, *frozen._tensors(batch), after)),
        rel=1e-6,
    )
    state = frozen.state_dict()
    assert state["refit_loss_std"] == [] and torch.equal(
        state["report_loss_std"], frozen.loss_std()
    )
    again = ModelLearner(spec, checkpoint=str(tmp_path / "t.pt"), freeze=True)
    again.load_state_dict(state)
    assert torch.equal(again.loss_std(), frozen.loss_std())


def test_model_learner_state_keeps_the_models_architecture():
    """A run started from a --model with a non-default architecture (here the paper's `next`
    gyro integration) is rebuilt with it on resume and by `mbrl transfer --from RUN`."""
    from mbrl_tools.agents.mpc.model_learning import (
        ModelLearner,
        model_from_state,
        placeholder_normalizer,
    )
    from mbrl_tools.models.loading import build_model

    spec = make_task(TASK, episode_steps=STEPS).spec
    layout = ObsLayout.from_spec(spec)
    arch = {"class": "StructuredDynamics", "hidden": [16], "integration_scheme": "next"}
    learner = ModelLearner(spec, (16,))
    learner._adopt(build_model(spec, placeholder_normalizer(layout, spec.action_size), arch))
    state = learner.state_dict()
    assert state["architecture"]["integration_scheme"] == "next"
    rebuilt = model_from_state(spec, state)
    assert rebuilt.integration_scheme == "next"
    for (k, a), b in zip(learner.model.state_dict().items(), rebuilt.state_dict().values()):
        assert torch.equal(a, b), k
    resumed = ModelLearner(spec, (16,))
    resumed.load_state_dict(state)
    assert resumed.model.integration_scheme == "next"
    older = {k: v for k, v in state.items() if k != "architecture"}  # saved before it was recorded
    assert model_from_state(spec, older).integration_scheme == "midpoint"
