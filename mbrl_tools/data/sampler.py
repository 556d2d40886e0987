"""Sampling fixed-length windows across episodes, for model, proposal and agent training.

A window of length T holds T consecutive observations s_1..s_T and the T-1 actions,
rewards, discounts and behaviour log-probs between them (the paper's s_{1:T}, a_{1:T-1}),
never crossing an episode boundary.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mbrl_tools.data.episode import Episode
from mbrl_tools.core.errors import MbrlError


@dataclass
class SequenceBatch:
    observations: dict[str, np.ndarray]  # [B, T, *shape] float32
    actions: np.ndarray  # [B, T-1, nu]
    rewards: np.ndarray  # [B, T-1]
    discounts: np.ndarray  # [B, T-1]
    log_probs: np.ndarray  # [B, T-1]

    @property
    def batch_size(self) -> int:
        return int(self.actions.shape[0])


def split_episodes(
    episodes: list[Episode], validation_fraction: float, seed: int = 0
) -> tuple[list[Episode], list[Episode]]:
    """Split by whole episodes (never windows of one episode on both sides)."""
    if not 0.0 <= validation_fraction < 1.0:
        raise MbrlError(f"validation fraction must be in [0, 1), got {validation_fraction}")
    order = np.random.default_rng(seed).permutation(len(episodes))
    n_val = int(round(validation_fraction * len(episodes)))
    if validation_fraction > 0 and n_val == 0 and len(episodes) > 1:
        n_val = 1
    val = [episodes[i] for i in sorted(order[:n_val])]
    train = [episodes[i] for i in sorted(order[n_val:])]
    return train, val


STEP_KEYS = ("actions", "rewards", "discounts", "log_probs")


def window_count(length: int, seq_len: int) -> int:
    """Windows of `seq_len` observations in an episode of `length` steps (0 if it is shorter)."""
    return max(0, length + 2 - seq_len)


def gather_windows(
    observations: dict[str, np.ndarray],
    steps: dict[str, np.ndarray],
    start_obs: np.ndarray,
    start_step: np.ndarray,
    seq_len: int,
) -> SequenceBatch:
    """Windows of flat per-row arrays: observation rows start_obs[b] + (0..T-1) and step rows
    start_step[b] + (0..T-2); the starts must lie `window_count` within their episode."""
    t = np.arange(seq_len)
    obs_idx = np.asarray(start_obs)[:, None] + t
    step_idx = np.asarray(start_step)[:, None] + t[:-1]
    return SequenceBatch(
        observations={g: v[obs_idx] for g, v in observations.items()},
        **{key: steps[key][step_idx] for key in STEP_KEYS},
    )


class SequenceSampler:
    """Uniform sampling of length-`seq_len` windows over a set of episodes."""

    def __init__(self, episodes: Sequence[Episode], seq_len: int = 10, seed: int = 0):
        if seq_len < 2:
            raise MbrlError(f"sequence length must be at least 2, got {seq_len}")
        usable = [e for e in episodes if e.length + 1 >= seq_len]
        if not usable:
            raise MbrlError(
                f"no episode has {seq_len} observations (longest has "
                f"{max((e.length + 1 for e in episodes), default=0)})"
            )
        self.seq_len = seq_len
        self._rng = np.random.default_rng(seed)
        groups = list(usable[0].observations)
        self._obs = {
            g: np.concatenate([e.observations[g] for e in usable]).astype(np.float32)
            for g in groups
        }
        self._steps = {
            key: np.concatenate([getattr(e, key) for e in usable]).astype(np.float32)
            for key in STEP_KEYS
        }
        obs_offsets = np.cumsum([0] + [e.length + 1 for e in usable])[:-1]
        step_offsets = np.cumsum([0] + [e.length for e in usable])[:-1]
        starts_obs, starts_step = [], []
        for e, o, s in zip(usable, obs_offsets, step_offsets):
            n = window_count(e.length, seq_len)  # window starts in this episode
            starts_obs.append(o + np.arange(n))
            starts_step.append(s + np.arange(n))
        self._start_obs = np.concatenate(starts_obs)
        self._start_step = np.concatenate(starts_step)

    @property
    def num_windows(self) -> int:
        return int(self._start_obs.shape[0])

    def windows(self, positions: np.ndarray) -> SequenceBatch:
        """The windows at the given positions in [0, num_windows)."""
        return gather_windows(
            self._obs,
            self._steps,
            self._start_obs[positions],
            self._start_step[positions],
            self.seq_len,
        )

    def sample(self, batch_size: int = 256) -> SequenceBatch:
        return self.windows(self._rng.integers(0, self.num_windows, size=batch_size))
