"""Several policies acting as one: the mean of their actions.

Policies trained from different seeds on the same demonstrations make different mistakes,
and the mean of two regressors has a lower variance than either; on BlockPush8 two seeds of
the token policy (49.0% and 51.5% held-out) made an ensemble of 51.5%, no better
(results/policies-cpu). Each member keeps its own history, so members of different
``history`` lengths can be mixed; they must read the same observation keys (one env feeds
them all).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from ibc_policy.policy import BasePolicy


class PolicyEnsemble:
    """The stable-baselines3 ``predict`` of the mean action of ``policies``."""

    def __init__(self, policies: Sequence[BasePolicy]):
        if not policies:
            raise ValueError("an ensemble needs at least one policy")
        first = policies[0].config
        for policy in policies[1:]:
            c = policy.config
            if c.action_dim != first.action_dim or set(c.keys) != set(first.keys):
                raise ValueError(f"ensemble members must read the same observation keys and "
                                 f"give actions of one size: {sorted(first.keys)} -> "
                                 f"{first.action_dim} against {sorted(c.keys)} -> "
                                 f"{c.action_dim}")
        self.policies = list(policies)

    def set_action_gain(self, gain: float) -> None:
        """Scale every member's actions by ``gain`` (``SamplerConfig.action_gain``)."""
        for policy in self.policies:
            policy.sampler = replace(policy.sampler, action_gain=gain)

    def seed_envs(self, seeds: Sequence[int | None] | None) -> None:
        for policy in self.policies:
            policy.seed_envs(seeds)

    def predict(self, observation: dict[str, Any], state: list[Any] | None = None,
                episode_start: np.ndarray | None = None, deterministic: bool = True
                ) -> tuple[np.ndarray, list[Any]]:
        """As :meth:`BasePolicy.predict`; ``state`` holds one history per member."""
        states = state if state is not None else [None] * len(self.policies)
        actions, histories = [], []
        for policy, member_state in zip(self.policies, states, strict=True):
            action, history = policy.predict(observation, member_state, episode_start,
                                             deterministic)
            actions.append(action)
            histories.append(history)
        return np.mean(actions, axis=0).astype(np.float32), histories
