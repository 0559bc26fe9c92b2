"""slots4robots: what joins the three packages.

``push_env`` (the BlockPush envs and their oracle), ``slot_repr`` (object-centric encoders)
and ``ibc_policy`` (Implicit Behavioral Cloning) stay independent of each other; this package
may read all three. :mod:`slots4robots.inputs` says what each representation a policy reads
is, and builds it the same way from a demonstration dataset (training) and from an env
(evaluation).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["load"]


def load(path: str | Path, env_id: str | None = None, device: str = "cpu",
         sampler: Any = None) -> tuple[Any, gym.Env]:
    """A saved policy and the env it acts in, rebuilt from what the policy folder records.

    Args:
        path: a run folder (its ``best/`` or ``final/`` policy) or a saved policy folder.
        env_id: the env to act in; default the one the policy learned from (``env.json``, or
            its run's ``run.json``).
        device: where the policy (and its frozen encoder) run.
        sampler: an ``ibc_policy.SamplerConfig`` for an IBC policy's inference (default its
            own).

    Returns:
        ``(policy, env)``: ``policy.predict(obs)`` acts on ``env``'s observations, which carry
        every key the policy reads (a frozen encoder's features or tokens included).
    """
    from slot_repr.wrappers import FeatureWrapper
    from slots4robots.envs import make_env, own_env_id
    from slots4robots.inputs import load_predictor

    policy, keys, image_size, _, features = load_predictor(str(path), device, sampler)
    if env_id is None:
        env_id = own_env_id(path)
    own = features.key if features is not None else None
    env = make_env(env_id, image_size, tuple(k for k in keys if k != own))
    return policy, env if features is None else FeatureWrapper(env, features)
