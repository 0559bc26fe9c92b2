"""Demonstrations as arrays: per-step observations in the env's layout and their actions.

The package needs no simulator and no dataset library: a tool builds a :class:`PolicyData`
from any source (``push_env.observations.demo_observations`` for BlockPush datasets, a cache
of frozen-encoder features) and the policy reads histories of it exactly as it reads them
from an env.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch


class PolicyData:
    """``N`` steps of demonstrations: observations, actions and where each episode starts.

    Args:
        observations: ``{key: [N, ...]}`` arrays, each step's observation in the env's layout.
        actions: ``[N, A]`` the demonstrated actions.
        episode: ``[N]`` which episode each step belongs to; an episode's steps are
            contiguous and in order.
        goal_tokens: ``[N, S]`` bool, optional: which of each step's S tokens (its last
            frame's) are the goal block, the label of an auxiliary loss on the goal heads'
            attention (``TrainConfig.goal_pick_weight``); a row with none is not scored.
    """

    def __init__(self, observations: Mapping[str, np.ndarray], actions: np.ndarray,
                 episode: np.ndarray, goal_tokens: np.ndarray | None = None):
        actions = np.asarray(actions, dtype=np.float32)
        episode = np.asarray(episode)
        n = len(actions)
        if actions.ndim != 2 or n == 0:
            raise ValueError(f"actions must be a non-empty [N, A] array, got {actions.shape}")
        if not np.isfinite(actions).all():
            raise ValueError("actions hold NaN or inf")
        if episode.shape != (n,):
            raise ValueError(f"episode must be [{n}], got {episode.shape}")
        for key, value in observations.items():
            if len(value) != n:
                raise ValueError(f"observation {key!r} has {len(value)} rows, actions {n}")
        if goal_tokens is not None:
            goal_tokens = np.asarray(goal_tokens)
            if goal_tokens.dtype != bool or goal_tokens.ndim != 2 or len(goal_tokens) != n:
                raise ValueError(f"goal_tokens must be a bool [{n}, S] array, got "
                                 f"{goal_tokens.dtype} {list(goal_tokens.shape)}")
        starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
        if len(np.unique(episode)) != len(starts):
            raise ValueError("each episode's steps must be contiguous")
        self.observations = dict(observations)
        self.actions = actions
        self.episode = episode
        self.goal_tokens = goal_tokens
        self.episode_starts = starts
        # First and last row of each row's episode: a history never reaches before it, a
        # chunk of future actions never past it.
        lengths = np.diff(np.r_[starts, n])
        self._first = np.repeat(starts, lengths)
        self._last = np.repeat(np.r_[starts[1:], n] - 1, lengths)

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def num_episodes(self) -> int:
        return len(self.episode_starts)

    def first_episodes(self, count: int) -> PolicyData:
        """The first ``count`` episodes (deterministic prefixes: 1000 of 3000 are the first
        1000 of the same dataset)."""
        if not 0 < count <= self.num_episodes:
            raise ValueError(f"count must be in 1..{self.num_episodes}, got {count}")
        end = self.episode_starts[count] if count < self.num_episodes else len(self)
        return PolicyData({k: v[:end] for k, v in self.observations.items()},
                          self.actions[:end], self.episode[:end],
                          None if self.goal_tokens is None else self.goal_tokens[:end])

    def history_index(self, rows: np.ndarray, length: int) -> np.ndarray:
        """``[len(rows), length]`` row indices, oldest first, clamped at each episode's start
        (the first frame repeated)."""
        rows = np.asarray(rows)
        offsets = np.arange(-(length - 1), 1)
        return np.maximum(rows[:, None] + offsets, self._first[rows][:, None])

    def future_index(self, rows: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
        """``([len(rows), length], [len(rows), length])``: the row indices of each row and
        the ``length - 1`` steps after it, clamped at its episode's last step, and whether
        each is still in the episode."""
        rows = np.asarray(rows)
        end = self._last[rows]
        index = rows[:, None] + np.arange(length)
        return np.minimum(index, end[:, None]), index <= end[:, None]

    def histories(self, rows: np.ndarray, keys: tuple[str, ...], length: int
                  ) -> dict[str, torch.Tensor]:
        """``{key: [len(rows), length, ...]}`` tensors of the observation histories."""
        missing = [k for k in keys if k not in self.observations]
        if missing:
            raise KeyError(f"the data lacks observation keys {missing}; it has "
                           f"{sorted(self.observations)}")
        index = self.history_index(rows, length)
        return {k: torch.from_numpy(np.ascontiguousarray(self.observations[k][index]))
                for k in keys}

