"""The MPO actor: behaviour log-probs, log round trip, seeds, evaluation of the mean."""

import pickle

import numpy as np
import torch

from mbrl_tools.agents.mpo.actor import Actor
from mbrl_tools.core.artifacts import make_metadata
from mbrl_tools.data.logs import LogFile, LogWriter
from mbrl_tools.policies.gaussian import GaussianPolicy


def _weights(spec, hidden, seed, std_bias=0.0):
    torch.manual_seed(seed)
    policy = GaussianPolicy.policy(spec, hidden)
    with torch.no_grad():
        policy.head.bias[spec.action_size :] += std_bias  # wider Gaussian: some actions get clipped
    return {k: v.clone() for k, v in policy.state_dict().items()}


def test_log_probs_are_the_policy_density_of_the_executed_actions(tmp_path):
    actor = Actor("walker-walk", (16,), seed=3, task_config={"episode_steps": 40})
    spec = actor.spec
    weights = _weights(spec, (16,), 0, std_bias=1.0)
    episode = actor.run_episode(weights, index=5)
    assert episode.length == 40 and episode.index == 5
    policy = GaussianPolicy.policy(spec, (16,))
    policy.load_state_dict(weights)
    obs = {g: torch.as_tensor(v[:-1]) for g, v in episode.observations.items()}
    with torch.no_grad():
        expected = policy.log_prob(obs, torch.as_tensor(episode.actions)).numpy()
        mean, _ = policy(obs)
    np.testing.assert_allclose(episode.log_probs, expected, rtol=1e-4, atol=1e-4)
    low, high = np.array(spec.action_minimum), np.array(spec.action_maximum)
    assert np.all(episode.actions >= low) and np.all(episode.actions <= high)
    assert np.any(np.isin(episode.actions, [low[0], high[0]])), (
        "the wide policy should hit the bounds"
    )
    assert not np.allclose(episode.actions, mean.numpy())  # sampled, not the mean

    path = tmp_path / "episodes.h5"
    writer = LogWriter(
        path, make_metadata("log", "walker-walk", spec.to_json(), policy="mpo-actor")
    )
    writer.write(episode)
    back = LogFile(path).episode(0)
    for key in ("actions", "rewards", "discounts", "log_probs", "physics_states", "task_states"):
        np.testing.assert_array_equal(getattr(back, key), getattr(episode, key))
    for g in episode.observations:
        np.testing.assert_array_equal(back.observations[g], episode.observations[g])
    assert (back.index, back.seed) == (episode.index, episode.seed)


def test_episodes_are_functions_of_weights_and_index():
    actor = Actor("ant-walk-forward", (8,), seed=1, task_config={"episode_steps": 20})
    weights = _weights(actor.spec, (8,), 1)
    a = actor.run_episode(weights, 2)
    actor.run_episode(
        _weights(actor.spec, (8,), 9), 7
    )  # another episode in between changes nothing
    b = actor.run_episode(weights, 2)
    copy = pickle.loads(pickle.dumps(actor))  # what a worker process or Ray actor gets
    c = copy.run_episode(weights, 2)
    for x in (b, c):
        np.testing.assert_array_equal(x.actions, a.actions)
        np.testing.assert_array_equal(x.physics_states, a.physics_states)
    assert not np.array_equal(actor.run_episode(weights, 3).actions, a.actions)
    other_seed = Actor("ant-walk-forward", (8,), seed=2, task_config={"episode_steps": 20})
    assert not np.array_equal(other_seed.run_episode(weights, 2).actions, a.actions)


def test_evaluate_runs_the_mean():
    actor = Actor("walker-walk", (16,), seed=0, task_config={"episode_steps": 30})
    weights = _weights(actor.spec, (16,), 4)
    returns = actor.evaluate(weights, episodes=2, seed=11)
    assert len(returns) == 2 and returns == actor.evaluate(weights, episodes=2, seed=11)
    assert returns != actor.evaluate(weights, episodes=2, seed=12)
    # the same start with the mean action at each step, by hand
    from mbrl_tools.data.recording import episode_seeds

    env = actor.task.make_env(0)
    ts = env.reset(seed=episode_seeds(11, 1)[0])
    policy = GaussianPolicy.policy(actor.spec, (16,))
    policy.load_state_dict(weights)
    total = 0.0
    while not ts.last():
        obs = {g: torch.as_tensor(v, dtype=torch.float32)[None] for g, v in ts.observation.items()}
        with torch.no_grad():
            ts = env.step(np.clip(policy.mean(obs)[0].double().numpy(), -1, 1))
        total += ts.reward
    assert np.isclose(total, returns[1], rtol=1e-6)
