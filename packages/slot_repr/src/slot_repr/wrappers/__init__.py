"""Frozen-encoder observation wrappers: add encoder outputs to a Dict observation.

Each wrapper reads the ``rgb`` key (uint8 ``[H, W, 3]``), adds one key and keeps the others.
**Every added key is channels first, ``[C, H, W]``** (torch's and SB3's layout for images):

| wrapper | key | space |
|---|---|---|
| :class:`SlotFeatureWrapper` | ``slot_features`` | ``Box([C, h, w])`` float32, phi(I) |
| :class:`SlotMaskWrapper` | ``slot_masks`` | ``Box(0, 1, [K, h, w])`` float32 |
| :class:`AutoencoderFeatureWrapper` | ``ae_features`` | ``Box([C, h, w])`` float32 |
| :class:`MoCoFeatureWrapper` | ``moco_features`` | ``Box([C, h, w])`` float32 |
| :class:`GTSegmentationWrapper` | ``gt_masks`` | ``Box(0, 1, [N, H, W])`` uint8, one-hot GT ids |

``(h, w)`` is set by ``feature_size``: ``None`` (the default) resizes the encoder's map
bilinearly to the frame, ``(h, w)`` to that size, ``"native"`` keeps the encoder's own map
size (phi(I) at the model's resolution: far smaller than a 180x320x64 float32 map, 14 MB).
With ``concat_rgb=True`` the feature wrappers put ``[rgb / 255, features]`` (``3 + C``
channels, the frame area-resized to ``(h, w)`` when it differs) under the key instead.

Vector envs: as in Gymnasium (``gymnasium.wrappers.vector.NormalizeObservation``), the
``gymnasium.vector.VectorEnv`` twins carry the same names in :mod:`slot_repr.wrappers.vector`
(e.g. ``slot_repr.wrappers.vector.SlotFeatureWrapper``); they encode the whole batch of
frames at once and add ``[num_envs, C, h, w]``. Given a VectorEnv, the classes here raise a
TypeError naming their twin. :class:`GTSegmentationWrapper` reads each env's ``info``, so it
wraps the sub-envs (``SyncVectorEnv([lambda: GTSegmentationWrapper(make()), ...])``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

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

FeatureSize = tuple[int, int] | Literal["native"] | None
"""``None``: the frame's size; ``(h, w)``: that size; ``"native"``: the encoder's own."""


def _rgb_space(space: gym.Space, key: str = "rgb") -> spaces.Box:
    if not isinstance(space, spaces.Dict) or key not in space.spaces:
        raise TypeError(f"the env's observation space must be a Dict with an {key!r} key, "
                        f"got {space}")
    rgb = space[key]
    if not (isinstance(rgb, spaces.Box) and rgb.dtype == np.uint8 and len(rgb.shape) >= 3
            and rgb.shape[-1] == 3):
        raise TypeError(f"observation[{key!r}] must be a uint8 Box [..., H, W, 3], got {rgb}")
    return rgb


def _output_size(feature_size: FeatureSize, frame_size: tuple[int, int]
                ) -> tuple[int, int] | None:
    """The ``(h, w)`` a wrapper resizes to (``None``: keep the encoder's own size), or a
    ValueError naming a ``feature_size`` that is none of ``None``, ``"native"``, ``(h, w)``."""
    if feature_size is None:
        return tuple(frame_size)
    if isinstance(feature_size, str) and feature_size == "native":
        return None
    if (isinstance(feature_size, tuple | list) and len(feature_size) == 2
            and all(isinstance(n, int | np.integer) and not isinstance(n, bool) and n > 0
                    for n in feature_size)):
        return int(feature_size[0]), int(feature_size[1])
    raise ValueError(f"feature_size must be None (the frame's size), 'native' (the encoder's) "
                     f"or (height, width) of positive ints, got {feature_size!r}")


def _resize(maps: torch.Tensor, size: tuple[int, int] | None) -> torch.Tensor:
    if size is not None and tuple(maps.shape[-2:]) != size:
        maps = F.interpolate(maps.float(), size=size, mode="bilinear", align_corners=False)
    return maps.float()


@dataclass(frozen=True)
class _EncoderOutput:
    """What a wrapper adds: under ``key``, ``read(encoder, x)`` ``[B, C, h, w]`` of an
    encoder of class ``required``; ``masks``: values in [0, 1] (no ``concat_rgb``)."""

    key: str
    required: type
    read: Any  # Callable[[nn.Module, torch.Tensor], torch.Tensor]
    masks: bool = False


def _features(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return model.features(x)


def _masks(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return model.masks(x)


class _EncoderWrapper:
    """Shared body of the single-env and vector wrappers: the added space and the encoding."""

    output: _EncoderOutput

    def _setup(self, single: gym.Space, encoder: nn.Module, concat_rgb: bool,
               feature_size: FeatureSize, device: str, batch_size: int) -> spaces.Dict:
        if concat_rgb and self.output.masks:
            raise ValueError("concat_rgb applies to feature maps, not to [K, H, W] masks")
        rgb = _rgb_space(single)
        self._size = _output_size(feature_size, rgb.shape[-3:-1])
        self._encoding = FrozenEncoding(encoder, self.output.required, device, batch_size)
        self._concat = concat_rgb
        probe = self._encode(np.zeros((1, *rgb.shape[-3:]), np.uint8))[0]
        low, high = (0.0, 1.0) if self.output.masks else (-np.inf, np.inf)
        added = spaces.Box(low, high, probe.shape, np.float32)
        return spaces.Dict({**single.spaces, self.output.key: added})

    def _read(self, model: nn.Module, x: torch.Tensor, _frame: tuple[int, int]) -> torch.Tensor:
        return _resize(self.output.read(model, x), self._size)

    def _encode(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 frames ``[N, H, W, 3]`` to the added value ``[N, C, h, w]`` float32."""
        out = self._encoding(rgb, self._read)
        if self._concat:
            frames = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2).float()
            frames = frames / 255.0
            if frames.shape[-2:] != out.shape[-2:]:
                frames = F.interpolate(frames, size=out.shape[-2:], mode="area")
            out = np.concatenate([frames.numpy(), out], axis=1)
        return out


class _SingleEncoderWrapper(_EncoderWrapper, gym.ObservationWrapper):
    def __init__(self, env: gym.Env, encoder: nn.Module, concat_rgb: bool = False,
                 feature_size: FeatureSize = None, device: str = "auto", batch_size: int = 64):
        """Args:
            env: an env with a Dict observation holding ``rgb`` (for a VectorEnv, the class
                of the same name in :mod:`slot_repr.wrappers.vector`).
            encoder: a frozen model of the right kind (:func:`slot_repr.load_encoder`).
            concat_rgb: put ``[rgb / 255, features]`` under the key.
            feature_size: ``None`` (the frame's size), ``(h, w)``, or ``"native"`` (the
                encoder's own map size).
            device: where the encoder runs ("auto": CUDA when present).
            batch_size: frames per encoder call.
        """
        if isinstance(env, gym.vector.VectorEnv):
            name = type(self).__name__
            raise TypeError(f"{name} wraps a single env, got the VectorEnv {env}: use "
                            f"slot_repr.wrappers.vector.{name}")
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = self._setup(env.observation_space, encoder, concat_rgb,
                                             feature_size, device, batch_size)

    def observation(self, observation):
        return {**observation,
                self.output.key: self._encode(np.asarray(observation["rgb"])[None])[0]}


class SlotFeatureWrapper(_SingleEncoderWrapper):
    """Add phi(I) of a frozen Slot Attention encoder, ``slot_features [C, h, w]``."""

    output = _EncoderOutput("slot_features", SlotAttentionAutoEncoder, _features)


class SlotMaskWrapper(_SingleEncoderWrapper):
    """Add the K slot masks of a frozen Slot Attention autoencoder, ``slot_masks [K, h, w]``."""

    output = _EncoderOutput("slot_masks", SlotAttentionAutoEncoder, _masks, masks=True)


class AutoencoderFeatureWrapper(_SingleEncoderWrapper):
    """Add phi(I) of a frozen autoencoder, ``ae_features [C, h, w]``."""

    output = _EncoderOutput("ae_features", ConvAutoencoder, _features)


class MoCoFeatureWrapper(_SingleEncoderWrapper):
    """Add phi(I) of a frozen MoCo query encoder, ``moco_features [C, h, w]``."""

    output = _EncoderOutput("moco_features", MoCo, _features)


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


from slot_repr.wrappers import vector  # noqa: E402  (as gymnasium.wrappers.vector)

__all__ = ["AutoencoderFeatureWrapper", "FeatureSize", "GTSegmentationWrapper",
           "MoCoFeatureWrapper", "SlotFeatureWrapper", "SlotMaskWrapper", "vector"]
