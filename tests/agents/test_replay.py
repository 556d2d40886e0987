"""Replay FIFO and window sampling, and the rate limiter."""

import numpy as np
import pytest

from mbrl_tools.data.episode import Episode
from mbrl_tools.data.replay import RateLimiter, Replay, retained_suffix
from mbrl_tools.data.sampler import SequenceSampler
from mbrl_tools.core.errors import MbrlError


def _episode(index: int, length: int, nu: int = 2) -> Episode:
    """Values encode (episode, step) so a window tells where it came from."""
    t = np.arange(length + 1, dtype=np.float32)
    obs = np.stack([np.full(length + 1, index, np.float32), t], axis=1)
    steps = np.arange(length, dtype=np.float32)
    return Episode(
        index=index,
        seed=index,
        observations={"pos": obs, "vel": obs[:, :1] * 10},
        actions=np.stack([steps + 1000 * index] * nu, axis=1),
        rewards=steps + 0.5 + 1000 * index,
        discounts=np.ones(length, np.float32),
        log_probs=-steps - 1000 * index,
        physics_states=np.zeros((length + 1, 3)),
        task_states=np.zeros((length + 1, 0)),
    )


def _assert_windows_are_episode_slices(batch, episodes, seq_len):
    by_index = {e.index: e for e in episodes}
    for b in range(batch.batch_size):
        obs = batch.observations["pos"][b]
        e = by_index[int(obs[0, 0])]
        start = int(obs[0, 1])
        assert np.all(obs[:, 0] == e.index), "window crosses an episode boundary"
        np.testing.assert_array_equal(obs, e.observations["pos"][start : start + seq_len])
        np.testing.assert_array_equal(
            batch.observations["vel"][b], e.observations["vel"][start : start + seq_len]
        )
        for key in ("actions", "rewards", "discounts", "log_probs"):
            np.testing.assert_array_equal(
                getattr(batch, key)[b], getattr(e, key)[start : start + seq_len - 1]
            )


def test_fifo_drops_whole_oldest_episodes():
    replay = Replay(capacity=25, seq_len=4, seed=0)
    lengths = [10, 3, 12, 7, 9]
    episodes = [_episode(i, n) for i, n in enumerate(lengths)]
    held = []
    for e in episodes:
        replay.add(e)
        held.append(e.index)
        while sum(lengths[i] for i in held) > 25:
            held.pop(0)
        assert replay.episode_indices == held
        assert len(replay) == sum(lengths[i] for i in held) <= 25
        assert replay.episode_indices[-retained_suffix(lengths[: e.index + 1], 25) :] == held
    # episodes 3 and 4 remain (7 + 9 = 16; adding 12 would be 28 > 25)
    assert held == [3, 4]
    assert replay.added_episodes == 5 and replay.added_transitions == sum(lengths)


def test_windows_never_cross_episodes_and_match_the_arrays():
    replay = Replay(capacity=60, seq_len=5, seed=1)
    episodes = [
        _episode(i, n) for i, n in enumerate([8, 2, 3, 15, 4, 20, 6])
    ]  # 2 and 3 are too short (<4 steps)
    for e in episodes:
        replay.add(e)
    held = [e for e in episodes if e.index in replay.episode_indices]
    assert replay.num_windows == sum(max(0, e.length + 2 - 5) for e in held)
    # every window, in order, is exactly SequenceSampler's window set over the held episodes
    all_windows = replay.windows(np.arange(replay.num_windows))
    _assert_windows_are_episode_slices(all_windows, held, 5)
    reference = SequenceSampler(held, seq_len=5).windows(np.arange(replay.num_windows))
    np.testing.assert_array_equal(all_windows.observations["pos"], reference.observations["pos"])
    np.testing.assert_array_equal(all_windows.actions, reference.actions)
    batch = replay.sample(500)
    assert batch.observations["pos"].shape == (500, 5, 2) and batch.actions.shape == (500, 4, 2)
    _assert_windows_are_episode_slices(batch, held, 5)
    # uniform over windows: every window is drawn, none of a dropped or too-short episode
    starts = {(int(o[0, 0]), int(o[0, 1])) for o in replay.sample(5000).observations["pos"]}
    assert len(starts) == replay.num_windows


def test_windows_survive_compaction_and_growth():
    replay = Replay(capacity=30, seq_len=3, seed=2)
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(60):  # many adds force the row buffers to compact repeatedly
        e = _episode(i, int(rng.integers(1, 30)))
        episodes.append(e)
        replay.add(e)
        held = [x for x in episodes if x.index in replay.episode_indices]
        if replay.num_windows:
            _assert_windows_are_episode_slices(replay.sample(64), held, 3)


def test_sampling_is_seeded_and_its_state_restores():
    def filled(seed):
        r = Replay(capacity=100, seq_len=4, seed=seed)
        for i, n in enumerate([20, 30, 25]):
            r.add(_episode(i, n))
        return r

    a, b = filled(7), filled(7)
    np.testing.assert_array_equal(a.sample(32).actions, b.sample(32).actions)
    state = a.state()
    expected = a.sample(32).actions
    c = filled(99)
    c.set_state(state)
    np.testing.assert_array_equal(c.sample(32).actions, expected)
    assert not np.array_equal(filled(8).sample(32).actions, filled(7).sample(32).actions)


def test_fill_does_not_count_and_refused_inputs():
    r = Replay(capacity=10, seq_len=3)
    r.fill([_episode(0, 5), _episode(1, 4)])
    assert len(r) == 9 and r.added_episodes == 0
    with pytest.raises(MbrlError, match="does not fit a replay of 10"):
        r.add(_episode(2, 11))
    with pytest.raises(MbrlError, match="no window"):
        Replay(capacity=10, seq_len=8).sample(1)
    with pytest.raises(MbrlError):
        Replay(0, 3)


def test_rate_limiter():
    limiter = RateLimiter(steps_per_update=8, min_replay=100, slack=8)
    assert limiter.updates_due(99, 0) == 0  # warm-up: learner blocked
    assert limiter.actor_may_run(99, 0)
    assert limiter.updates_due(100, 0) == 12  # then learner_steps == env_steps // 8
    assert limiter.updates_due(100, 12) == 0
    assert limiter.updates_due(150, 12) == 6
    assert limiter.actor_may_run(104, 12) and not limiter.actor_may_run(105, 12)
    # the schedule is a function of env steps only: feeding 1000 steps in any chunking
    # ends with the same number of learner steps
    for chunks in ([1000], [37] * 27 + [1], [100, 1, 899]):
        env, learner = 0, 0
        for c in chunks:
            env += c
            learner += limiter.updates_due(env, learner)
        assert (env, learner) == (1000, 125)
    with pytest.raises(MbrlError):
        RateLimiter(0, 10)
