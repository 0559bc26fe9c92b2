"""Policy observations beyond the camera: the GT state vector, GT ids and the oracle's action.

A policy trained on a dataset must see, at evaluation, exactly what it saw in training. Both
sides are built here from the same functions: :class:`GroundTruthObservation` adds keys to
the env's observations, :func:`demo_observations` builds the same keys from a dataset.

Added keys (all per env, batch-free):

| key | space | what |
|---|---|---|
| ``state`` | ``Box((state_dim(n),), float32)`` | :func:`state_vector` of the privileged state |
| ``segmentation`` | ``Box(0, 255, (H, W), uint8)`` | GT instance ids (``segmentation_names``) |
| ``oracle_action`` | the action space | the scripted oracle's next action |
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

if TYPE_CHECKING:
    from push_env.data import DemoDataset

STATE_KEY = "state"
SEGMENTATION_KEY = "segmentation"
ORACLE_KEY = "oracle_action"
DEMO_KEYS = ("rgb", "target", "effector_translation", "effector_target_translation",
             STATE_KEY, SEGMENTATION_KEY)
"""The observation keys :func:`demo_observations` can build."""


BLOCKS_OFFSET, BLOCK_WIDTH = 4, 4
"""Where the blocks start in :func:`state_vector` and the entries of each (x, y, sin, cos)."""


def state_dim(num_blocks: int) -> int:
    """Length of :func:`state_vector` for ``num_blocks`` blocks."""
    return 2 + 2 + 4 * num_blocks + 2 + num_blocks


def state_vector(effector: np.ndarray, setpoint: np.ndarray, block_translations: np.ndarray,
                 block_yaws: np.ndarray, rod: np.ndarray, target: np.ndarray | int,
                 num_blocks: int) -> np.ndarray:
    """The GT state as one vector, ``[..., state_dim(n)]`` float32.

    Layout: effector xy, set-point xy, each block's (x, y, sin yaw, cos yaw), rod xy, target
    one-hot. Inputs have any leading batch shape ``[...]``: ``block_translations [..., n, 2]``,
    ``block_yaws [..., n]``, the xy arrays ``[..., 2]``, ``target [...]``.
    """
    block_translations = np.asarray(block_translations, dtype=np.float64)
    if block_translations.shape[-2:] != (num_blocks, 2):
        raise ValueError(f"block_translations must be [..., {num_blocks}, 2], got "
                         f"{block_translations.shape}")
    yaw = np.asarray(block_yaws, dtype=np.float64)
    blocks = np.concatenate([block_translations, np.sin(yaw)[..., None], np.cos(yaw)[..., None]],
                            axis=-1)
    lead = blocks.shape[:-2]
    one_hot = np.eye(num_blocks)[np.asarray(target, dtype=np.int64)]
    parts = [np.broadcast_to(np.asarray(p, dtype=np.float64), (*lead, 2))
             for p in (effector, setpoint)]
    rod = np.broadcast_to(np.asarray(rod, dtype=np.float64), (*lead, 2))
    return np.concatenate([*parts, blocks.reshape(*lead, 4 * num_blocks), rod,
                           np.broadcast_to(one_hot, (*lead, num_blocks))],
                          axis=-1).astype(np.float32)


class GroundTruthObservation(gym.Wrapper):
    """Add privileged keys to a BlockPush env's observations (see the module's table).

    Args:
        env: a BlockPush env (wrapped or not); ``segmentation=True`` needs the env made with
            ``segmentation=True``.
        state: add ``state``, the :func:`state_vector` of ``info``.
        segmentation: add ``segmentation``, the GT id map of ``info``.
        oracle: add ``oracle_action``, what :class:`~push_env.PushOracle` would do now
            (computed in the env's process, so the oracle runs through any vector env).
    """

    def __init__(self, env: gym.Env, state: bool = True, segmentation: bool = False,
                 oracle: bool = False):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "block_names"):
            raise TypeError(f"GroundTruthObservation needs a BlockPush env, got {base}")
        if segmentation and not getattr(base, "with_segmentation", False):
            raise ValueError("segmentation=True needs the env made with segmentation=True")
        self.num_blocks = len(base.block_names)
        self.add_state, self.add_segmentation = state, segmentation
        self.oracle = None
        if oracle:
            from push_env.oracle import PushOracle
            self.oracle = PushOracle(env)
        added: dict[str, spaces.Space] = {}
        if state:
            added[STATE_KEY] = spaces.Box(-np.inf, np.inf, (state_dim(self.num_blocks),),
                                          np.float32)
        if segmentation:
            h, w = env.observation_space["rgb"].shape[:2]
            added[SEGMENTATION_KEY] = spaces.Box(0, 255, (h, w), np.uint8)
        if oracle:
            added[ORACLE_KEY] = env.action_space
        self.observation_space = spaces.Dict({**env.observation_space.spaces, **added})

    def _add(self, obs: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
        out = dict(obs)
        if self.add_state:
            out[STATE_KEY] = state_vector(
                obs["effector_translation"], obs["effector_target_translation"],
                info["block_translations"], info["block_yaws"], info["rod_translation"],
                obs["target"], self.num_blocks)
        if self.add_segmentation:
            out[SEGMENTATION_KEY] = np.asarray(info["segmentation"], dtype=np.uint8)
        if self.oracle is not None:
            out[ORACLE_KEY] = self.oracle.act(obs, info)
        return out

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if self.oracle is not None:
            self.oracle.reset()
        return self._add(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._add(obs, info), reward, terminated, truncated, info


def demo_observations(ds: DemoDataset, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """The observations of every step of a dataset that has an action, in the env's layout.

    Returns ``{key: [N, ...]}`` for each of ``keys`` (from :data:`DEMO_KEYS`), plus
    ``action [N, 2]``, ``episode [N]`` (dataset index) and ``step [N]``; ``N`` is the number
    of steps (each episode's final observation has no action and is left out). ``state`` and
    ``segmentation`` are what :class:`GroundTruthObservation` adds at the same step.
    """
    unknown = sorted(set(keys) - set(DEMO_KEYS))
    if unknown:
        raise ValueError(f"unknown observation keys {unknown}; expected some of {DEMO_KEYS}")
    n = len(ds.block_names)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (*keys, "action", "episode", "step")}
    for ep in ds.episodes():
        t = ep.num_steps
        for key in keys:
            parts[key].append(_column(key, ep, n)[:t])
        parts["action"].append(ep.actions.astype(np.float32))
        parts["episode"].append(np.full(t, ep.index, dtype=np.int64))
        parts["step"].append(np.arange(t, dtype=np.int64))
    return {k: np.concatenate(v) for k, v in parts.items()}


def _column(key: str, ep, num_blocks: int) -> np.ndarray:
    """One key over an episode's observations, ``[T + 1, ...]``."""
    if key == "rgb":
        return ep.rgb
    if key == "target":
        return np.full(len(ep.rgb), ep.target, dtype=np.int64)
    if key in ("effector_translation", "effector_target_translation"):
        return getattr(ep, key).astype(np.float32)
    if key == STATE_KEY:
        gt = ep.ground_truth
        return state_vector(ep.effector_translation, ep.effector_target_translation,
                            gt["block_translations"], gt["block_yaws"], gt["rod_translation"],
                            np.full(len(ep.effector_translation), ep.target), num_blocks)
    if ep.segmentation is None:
        raise ValueError(f"episode {ep.index} was collected without GT segmentation "
                         f"(collect with --segmentation)")
    return ep.segmentation


