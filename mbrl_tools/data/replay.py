"""The agent's replay buffer and rate limiter (paper appendix D.3, Alg. 1).

`Replay` is a FIFO of whole episodes holding at most `capacity` transitions: adding an
episode drops the oldest episodes until the total fits. `sample(B)` draws B windows of
`seq_len` observations (and the seq_len - 1 steps between them) uniformly over all
windows of all held episodes, never across an episode boundary; an episode shorter than
seq_len - 1 steps holds transitions but no window. The buffer owns its seeded numpy
Generator; `state()` / `set_state()` carry it (and nothing else: the contents are
refilled from the run's log on resume, see `fill`).

`RateLimiter` ties learner steps to actor steps (the paper's "rate limit", 8 actor steps
per learner step for walking, 16 for GTTP, implemented there with Reverb), so a run's
results do not depend on how fast actors or learner are: once `min_replay` transitions
were added the learner runs until learner_steps == env_steps // steps_per_update, and
actors wait while env_steps > steps_per_update * learner_steps + slack.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from mbrl_tools.data.episode import Episode
from mbrl_tools.data.sampler import STEP_KEYS, SequenceBatch, gather_windows, window_count
from mbrl_tools.core.errors import MbrlError


class _Rows:
    """Rows appended at the back and dropped at the front of one growable array.

    Rows are addressed by absolute position (rows ever appended before them); the
    physical row is `position - base`. Compacts (moves live rows to the front) rather
    than reallocating whenever there is room.
    """

    def __init__(self, row_shape: tuple[int, ...], dtype: Any, capacity: int):
        self.data = np.empty((max(capacity, 1), *row_shape), dtype=dtype)
        self.base = 0  # absolute position of physical row 0
        self.start = 0  # absolute position of the oldest live row
        self.end = 0  # absolute position one past the newest row

    def append(self, rows: np.ndarray) -> int:
        """Append rows; returns the absolute position of the first."""
        n = rows.shape[0]
        if self.end + n - self.base > self.data.shape[0]:
            live = self.end - self.start
            if live + n > self.data.shape[0]:
                grown = np.empty(
                    (max(live + n, 2 * self.data.shape[0]), *self.data.shape[1:]), self.data.dtype
                )
                grown[:live] = self.data[self.start - self.base : self.end - self.base]
                self.data = grown
            else:
                self.data[:live] = self.data[self.start - self.base : self.end - self.base]
            self.base = self.start
        first = self.end
        self.data[first - self.base : first - self.base + n] = rows
        self.end += n
        return first

    def drop(self, n: int) -> None:
        self.start += n

    def physical(self, positions: np.ndarray) -> np.ndarray:
        return positions - self.base


@dataclass(frozen=True)
class _Held:
    index: int  # the episode's index in the run
    length: int  # transitions
    obs_start: int  # absolute row of its first observation
    step_start: int  # absolute row of its first step


class Replay:
    """FIFO of whole episodes, at most `capacity` transitions; uniform window sampling."""

    def __init__(self, capacity: int, seq_len: int, seed: int = 0):
        if capacity < 1:
            raise MbrlError(f"replay size must be at least 1 transition, got {capacity}")
        if seq_len < 2:
            raise MbrlError(f"sequence length must be at least 2, got {seq_len}")
        self.capacity = int(capacity)
        self.seq_len = int(seq_len)
        self.rng = np.random.default_rng(seed)
        self._held: deque[_Held] = deque()
        self._obs: dict[str, _Rows] = {}
        self._steps: dict[str, _Rows] = {}
        self._transitions = 0
        self._window_ends = np.zeros(0, dtype=np.int64)  # cumulative windows per held episode
        self.added_episodes = 0
        self.added_transitions = 0

    def __len__(self) -> int:
        """Transitions held."""
        return self._transitions

    @property
    def num_episodes(self) -> int:
        return len(self._held)

    @property
    def num_windows(self) -> int:
        return int(self._window_ends[-1]) if self._window_ends.size else 0

    @property
    def episode_indices(self) -> list[int]:
        """Indices of the held episodes, oldest first."""
        return [h.index for h in self._held]

    def _allocate(self, episode: Episode) -> None:
        reserve = (
            self.capacity + episode.length + 1
        )  # rows: capacity steps plus the episodes' last observations
        self._obs = {
            g: _Rows(v.shape[1:], np.float32, reserve + reserve // 8)
            for g, v in episode.observations.items()
        }
        self._steps = {
            k: _Rows(getattr(episode, k).shape[1:], np.float32, reserve) for k in STEP_KEYS
        }

    def add(self, episode: Episode) -> None:
        """Append a finished episode, then drop the oldest episodes until at most `capacity` remain."""
        if episode.length > self.capacity:
            raise MbrlError(
                f"an episode of {episode.length} steps does not fit a replay of "
                f"{self.capacity} transitions; raise the replay size"
            )
        if not self._obs:
            self._allocate(episode)
        if set(episode.observations) != set(self._obs):
            raise MbrlError(
                f"episode observation groups {sorted(episode.observations)} differ from the "
                f"replay's {sorted(self._obs)}"
            )
        obs_start = step_start = 0
        for g, rows in self._obs.items():
            obs_start = rows.append(np.asarray(episode.observations[g], dtype=np.float32))
        for k, rows in self._steps.items():
            step_start = rows.append(np.asarray(getattr(episode, k), dtype=np.float32))
        self._held.append(_Held(int(episode.index), episode.length, obs_start, step_start))
        self._transitions += episode.length
        self.added_episodes += 1
        self.added_transitions += episode.length
        while self._transitions > self.capacity:
            old = self._held.popleft()
            self._transitions -= old.length
            for rows in self._obs.values():
                rows.drop(old.length + 1)
            for rows in self._steps.values():
                rows.drop(old.length)
        self._window_ends = np.cumsum(
            [window_count(h.length, self.seq_len) for h in self._held], dtype=np.int64
        )
        self._window_firsts = np.concatenate([[0], self._window_ends[:-1]]).astype(np.int64)
        self._obs_starts = np.array([h.obs_start for h in self._held], dtype=np.int64)
        self._step_starts = np.array([h.step_start for h in self._held], dtype=np.int64)

    def windows(self, positions: np.ndarray) -> SequenceBatch:
        """The windows at positions in [0, num_windows), ordered by episode (oldest first) then start."""
        positions = np.asarray(positions, dtype=np.int64)
        which = np.searchsorted(self._window_ends, positions, side="right")
        offset = positions - self._window_firsts[which]
        obs_starts = self._obs_starts[which] + offset
        step_starts = self._step_starts[which] + offset
        any_obs = next(iter(self._obs.values()))
        any_step = next(iter(self._steps.values()))
        return gather_windows(
            {g: r.data for g, r in self._obs.items()},
            {k: r.data for k, r in self._steps.items()},
            any_obs.physical(obs_starts),
            any_step.physical(step_starts),
            self.seq_len,
        )

    def sample(self, batch_size: int) -> SequenceBatch:
        """`batch_size` windows drawn uniformly (with replacement) with the buffer's own generator."""
        if self.num_windows == 0:
            raise MbrlError(f"replay holds no window of {self.seq_len} observations yet")
        return self.windows(self.rng.integers(0, self.num_windows, size=batch_size))

    def state(self) -> dict[str, Any]:
        """The generator state and counters (the contents come back through `fill`)."""
        return {
            "rng": self.rng.bit_generator.state,
            "added_episodes": self.added_episodes,
            "added_transitions": self.added_transitions,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.added_episodes = int(state["added_episodes"])
        self.added_transitions = int(state["added_transitions"])

    def fill(self, episodes: Iterable[Episode]) -> None:
        """Re-add episodes (oldest first) without counting them as new: a resumed buffer."""
        counters = (self.added_episodes, self.added_transitions)
        for episode in episodes:
            self.add(episode)
        self.added_episodes, self.added_transitions = counters


def retained_suffix(lengths: list[int], capacity: int) -> int:
    """How many of the newest episodes (lengths oldest first) a FIFO of `capacity` holds."""
    total, kept = 0, 0
    for length in reversed(lengths):
        if total + length > capacity:
            break
        total += length
        kept += 1
    return kept


@dataclass(frozen=True)
class RateLimiter:
    """Actor steps per learner step, with a warm-up of `min_replay` transitions."""

    steps_per_update: int
    min_replay: int
    slack: int = 0  # actor steps beyond the ratio that actors may run ahead (in flight)

    def __post_init__(self) -> None:
        if self.steps_per_update < 1:
            raise MbrlError(f"steps per update must be at least 1, got {self.steps_per_update}")
        if self.min_replay < 0 or self.slack < 0:
            raise MbrlError(
                f"min_replay and slack must be >= 0, got {self.min_replay}, {self.slack}"
            )

    def target_learner_steps(self, env_steps: int) -> int:
        """Learner steps that should have run after `env_steps` actor steps."""
        return 0 if env_steps < self.min_replay else env_steps // self.steps_per_update

    def updates_due(self, env_steps: int, learner_steps: int) -> int:
        """Learner steps the learner may run now (0 blocks it until actors add data)."""
        return max(0, self.target_learner_steps(env_steps) - learner_steps)

    def actor_may_run(self, env_steps: int, learner_steps: int) -> bool:
        """Whether actors may start more steps (False blocks them until the learner catches up)."""
        if env_steps < self.min_replay:
            return True
        return env_steps <= self.steps_per_update * learner_steps + self.slack
