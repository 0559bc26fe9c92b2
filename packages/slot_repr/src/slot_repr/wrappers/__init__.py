"""Frozen-encoder observation wrappers: add encoder outputs to a Dict observation.

Each wrapper reads the ``rgb`` key (uint8 ``[H, W, 3]``), adds one key and keeps the others:

| wrapper | key | space |
|---|---|---|
| :class:`SlotFeatureWrapper` | ``slot_features`` | ``Box([H, W, C])`` float32 (phi(I), resized) |
| :class:`SlotMaskWrapper` | ``slot_masks`` | ``Box(0, 1, [K, H, W])`` float32 |
| :class:`AutoencoderFeatureWrapper` | ``ae_features`` | ``Box([H, W, C])`` float32 |
| :class:`MoCoFeatureWrapper` | ``moco_features`` | ``Box([H, W, C])`` float32 |
| :class:`GTSegmentationWrapper` | ``gt_masks`` | ``Box(0, 1, [N, H, W])`` uint8, one-hot GT ids |

With ``concat_rgb=True`` the feature wrappers put ``[rgb / 255, features]`` (``C + 3``
channels) under the key instead. The same classes wrap a ``gymnasium.vector.VectorEnv``: the
whole batch of frames then goes through the encoder at once.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from slot_repr.autoencoder import ConvAutoencoder
from slot_repr.encoding import FrozenEncoding
from slot_repr.moco import MoCo
from slot_repr.slot_autoencoder import SlotAttentionAutoEncoder


def _rgb_space(space: gym.Space, key: str = "rgb") -> spaces.Box:
    if not isinstance(space, spaces.Dict) or key not in space.spaces:
        raise TypeError(f"the env's observation space must be a Dict with an {key!r} key, "
                        f"got {space}")
    rgb = space[key]
    if not (isinstance(rgb, spaces.Box) and rgb.dtype == np.uint8 and len(rgb.shape) >= 3
            and rgb.shape[-1] == 3):
        raise TypeError(f"observation[{key!r}] must be a uint8 Box [..., H, W, 3], got {rgb}")
    return rgb


def _feature_map(model: nn.Module, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    maps = model.features(x)
    if tuple(maps.shape[-2:]) != size:
        maps = F.interpolate(maps, size=size, mode="bilinear", align_corners=False)
    return maps.permute(0, 2, 3, 1).float()  # channels last, like rgb


def _slot_masks(model: nn.Module, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    masks = model.masks(x)
    if tuple(masks.shape[-2:]) != size:
        masks = F.interpolate(masks, size=size, mode="bilinear", align_corners=False)
    return masks.float()


class _EncoderWrapper:
    """Shared body of the wrappers: space bookkeeping and batched encoding."""

    key: str
    model: type  # the encoder class the wrapper needs
    fn = staticmethod(_feature_map)

    def _setup(self, env, encoder: nn.Module, concat_rgb: bool, device: str,
               batch_size: int) -> None:
        self._vector = isinstance(env, gym.vector.VectorEnv)
        single = env.single_observation_space if self._vector else env.observation_space
        rgb = _rgb_space(single)
        self._encoding = FrozenEncoding(encoder, self.model, device, batch_size)
        self._concat = concat_rgb
        h, w = rgb.shape[-3:-1]
        probe = self._encoding(np.zeros((1, h, w, 3), np.uint8), self.fn)[0]
        masks = self.fn is _slot_masks
        if concat_rgb and masks:
            raise ValueError("concat_rgb applies to feature maps, not to [K, H, W] masks")
        shape = (*probe.shape[:-1], probe.shape[-1] + 3) if concat_rgb else probe.shape
        low, high = (0.0, 1.0) if masks else (-np.inf, np.inf)
        added = spaces.Box(low, high, shape, np.float32)
        new_single = spaces.Dict({**single.spaces, self.key: added})
        if self._vector:
            self.single_observation_space = new_single
            self.observation_space = gym.vector.utils.batch_space(new_single, env.num_envs)
        else:
            self.observation_space = new_single

    def _add(self, obs: dict[str, Any]) -> dict[str, Any]:
        rgb = obs["rgb"] if self._vector else obs["rgb"][None]
        out = self._encoding(rgb, self.fn)
        if self._concat:
            out = np.concatenate([rgb.astype(np.float32) / 255.0, out], axis=-1)
        return {**obs, self.key: out if self._vector else out[0]}


class _VectorEncoderWrapper(_EncoderWrapper, gym.vector.VectorObservationWrapper):
    def __init__(self, env, encoder: nn.Module, concat_rgb: bool = False, device: str = "auto",
                 batch_size: int = 64):
        gym.vector.VectorObservationWrapper.__init__(self, env)
        self._setup(env, encoder, concat_rgb, device, batch_size)

    def observations(self, observations):
        return self._add(observations)


class _FeatureWrapper(_EncoderWrapper, gym.ObservationWrapper):
    """Base of the public wrappers; given a VectorEnv it builds their vector twin instead."""

    _vector_class: type

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls._vector_class = type(f"{cls.__name__}Vector", (_VectorEncoderWrapper,),
                                 {"key": cls.key, "model": cls.model, "fn": staticmethod(cls.fn)})

    def __new__(cls, env, *args, **kwargs):
        if isinstance(env, gym.vector.VectorEnv):
            return cls._vector_class(env, *args, **kwargs)
        return super().__new__(cls)

    def __init__(self, env: gym.Env, encoder: nn.Module, concat_rgb: bool = False,
                 device: str = "auto", batch_size: int = 64):
        """Args:
            env: an env (or a VectorEnv) with a Dict observation holding ``rgb``.
            encoder: a frozen model of the right kind (:func:`slot_repr.load_encoder`).
            concat_rgb: put ``[rgb / 255, features]`` under the key.
            device: where the encoder runs ("auto": CUDA when present).
            batch_size: frames per encoder call.
        """
        gym.ObservationWrapper.__init__(self, env)
        self._setup(env, encoder, concat_rgb, device, batch_size)

    def observation(self, observation):
        return self._add(observation)


class SlotFeatureWrapper(_FeatureWrapper):
    """Add phi(I) of a frozen Slot Attention encoder (``[H, W, C]``, resized to the frame)."""

    key, model, fn = "slot_features", SlotAttentionAutoEncoder, staticmethod(_feature_map)


class SlotMaskWrapper(_FeatureWrapper):
    """Add the K slot masks ``[K, H, W]`` of a frozen Slot Attention autoencoder."""

    key, model, fn = "slot_masks", SlotAttentionAutoEncoder, staticmethod(_slot_masks)


class AutoencoderFeatureWrapper(_FeatureWrapper):
    """Add phi(I) of a frozen autoencoder (``[H, W, C]``, resized to the frame)."""

    key, model, fn = "ae_features", ConvAutoencoder, staticmethod(_feature_map)


class MoCoFeatureWrapper(_FeatureWrapper):
    """Add phi(I) of a frozen MoCo query encoder (``[H, W, C]``, resized to the frame)."""

    key, model, fn = "moco_features", MoCo, staticmethod(_feature_map)


class GTSegmentationWrapper(gym.Wrapper):
    """Add one-hot GT instance masks ``gt_masks [N, H, W]`` uint8 (the paper's oracle input).

    ``N`` is the number of segmentation ids of the env (background, blocks, rod, effector,
    arm). The env must provide ``info["segmentation"]`` (``segmentation=True``) or a
    ``segmentation()`` method on its unwrapped env.
    """

    key = "gt_masks"

    def __init__(self, env: gym.Env):
        super().__init__(env)
        rgb = _rgb_space(env.observation_space)
        names = getattr(env.unwrapped, "segmentation_names", None)
        if names is None:
            raise TypeError(f"{env.unwrapped} has no segmentation_names: not a BlockPush env")
        self.num_ids = len(names)
        h, w = rgb.shape[:2]
        self.observation_space = spaces.Dict({
            **env.observation_space.spaces,
            self.key: spaces.Box(0, 1, (self.num_ids, h, w), np.uint8)})

    def _add(self, obs: dict[str, Any], info: dict[str, Any]) -> dict[str, Any]:
        seg = info.get("segmentation")
        if seg is None:
            seg = self.env.unwrapped.segmentation()
        one_hot = (seg[None] == np.arange(self.num_ids)[:, None, None]).astype(np.uint8)
        return {**obs, self.key: one_hot}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return self._add(obs, info), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._add(obs, info), reward, terminated, truncated, info
