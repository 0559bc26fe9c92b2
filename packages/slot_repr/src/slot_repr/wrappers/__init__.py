"""Frozen-encoder observation wrappers: add encoder outputs to a Dict observation.

Each wrapper reads the ``rgb`` key (uint8 ``[H, W, 3]``), adds one key and keeps the others.
**Every added map is channels first, ``[C, H, W]``** (torch's and SB3's layout for images):

| wrapper | key | space |
|---|---|---|
| :class:`SlotFeatureWrapper` | ``slot_features`` | ``Box([C, h, w])`` float32, phi(I) |
| :class:`SlotMaskWrapper` | ``slot_masks`` | ``Box(0, 1, [K, h, w])`` float32 |
| :class:`AutoencoderFeatureWrapper` | ``ae_features`` | ``Box([C, h, w])`` float32 |
| :class:`MoCoFeatureWrapper` | ``moco_features`` | ``Box([C, h, w])`` float32 |
| :class:`SlotTokenWrapper` | ``slot_tokens`` | ``Box([S, D + 4])`` float32, segments as tokens |
| :class:`GTSegmentationWrapper` | ``gt_masks`` | ``Box(0, 1, [N, H, W])`` uint8, one-hot GT ids |

``(h, w)`` is set by ``feature_size``: ``None`` (the default) resizes the encoder's map
bilinearly to the frame, ``(h, w)`` to that size, ``"native"`` keeps the encoder's own map
size (phi(I) at the model's resolution: far smaller than a 180x320x64 float32 map, 14 MB).
With ``concat_rgb=True`` the feature wrappers put ``[rgb / 255, features]`` (``3 + C``
channels, the frame area-resized to ``(h, w)`` when it differs) under the key instead.
``dtype=np.float16`` gives float16 values (what :mod:`slot_repr.feature_cache` stores).
``SlotFeatureWrapper(env, encoder, objects=True)`` also adds the model's object reading
(:mod:`slot_repr.objects`): ``slots [S, D]``, ``slot_centroids [S, 2]``, ``slot_areas [S]``
and ``slot_valid [S]`` (1 for a segment, 0 for padding).

The encoding itself is :class:`FrozenFeatures`, usable without an env:
``FrozenFeatures("slot_features", encoder, frame_size)(frames)`` is what the wrapper adds for
those frames; :class:`FeatureWrapper` (and its vector twin) add what a built one computes.

Vector envs: as in Gymnasium (``gymnasium.wrappers.vector.NormalizeObservation``), the
``gymnasium.vector.VectorEnv`` twins carry the same names in :mod:`slot_repr.wrappers.vector`
(e.g. ``slot_repr.wrappers.vector.SlotFeatureWrapper``); they encode the whole batch of
frames at once and add ``[num_envs, C, h, w]``. Given a VectorEnv, the classes here raise a
TypeError naming their twin. :class:`GTSegmentationWrapper` reads each env's ``info``, so it
wraps the sub-envs (``SyncVectorEnv([lambda: GTSegmentationWrapper(make()), ...])``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from gymnasium import spaces
from torch import nn

from slot_repr.autoencoder import ConvAutoencoder
from slot_repr.device import bf16_kernels
from slot_repr.encoding import FrozenEncoding, frames_of
from slot_repr.moco import MoCo
from slot_repr.objects import TILE_MEMO, FrozenObjects, memo_for, token_reading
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


READING_ADDED: dict[str, Any] = {"tile_merge_colour": None}
"""Reading settings added after feature caches were made, at the value the entries before
them effectively had: left out of the settings there, so those entries keep their keys."""


@dataclass(frozen=True)
class _EncoderOutput:
    """What a wrapper adds: under ``key``, ``read(encoder, x)`` ``[B, C, h, w]`` of an
    encoder of class ``required``; ``masks``: values in [0, 1] (no ``concat_rgb``)."""

    key: str
    required: type
    read: Any  # Callable[[nn.Module, torch.Tensor], torch.Tensor]
    masks: bool = False
    tokens: bool = False
    """``[B, S, F]`` rows, not maps: never resized, and their values depend on how the model
    reads whole frames (its reading settings are part of the encoding's settings)."""


def _features(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return model.features(x)


def _masks(model: nn.Module, x: torch.Tensor) -> torch.Tensor:
    return model.masks(x)


OUTPUTS: dict[str, _EncoderOutput] = {o.key: o for o in (
    _EncoderOutput("slot_features", SlotAttentionAutoEncoder, _features),
    _EncoderOutput("slot_masks", SlotAttentionAutoEncoder, _masks, masks=True),
    _EncoderOutput("slot_tokens", SlotAttentionAutoEncoder, token_reading, tokens=True),
    _EncoderOutput("ae_features", ConvAutoencoder, _features),
    _EncoderOutput("moco_features", MoCo, _features),
)}
"""The encoder outputs a wrapper can add, by observation key."""


class FrozenFeatures:
    """What a frozen-encoder wrapper adds, as a function of uint8 frames, usable without an env
    (to encode a dataset once, :mod:`slot_repr.feature_cache`); the wrappers call one.

    ``features(frames [N, H, W, 3] uint8) -> [N, C, h, w]`` of ``dtype``, with ``features.key``
    the observation key and ``features.space`` the Box of one value.

    Args:
        output: the key of the output (``slot_features``, ``slot_masks``, ``ae_features``,
            ``moco_features``, see :data:`OUTPUTS`).
        encoder: a frozen model of the kind the output needs (:func:`slot_repr.load_encoder`).
        frame_size: ``(H, W)`` of the frames it is given.
        feature_size: ``None`` (the frame's size), ``(h, w)``, or ``"native"`` (the
            encoder's own map size).
        concat_rgb: ``[rgb / 255, features]`` (the frame area-resized to ``(h, w)``).
        device: where the encoder runs ("auto": CUDA when present).
        batch_size: frames per encoder call.
        dtype: of the values: float32, or float16 (what a feature cache stores, so values
            computed in an env equal the cached ones).
        tile_memo: for ``slot_tokens`` of a fast reading, tiles remembered so that those an
            earlier frame showed are not read again (the values do not change:
            :func:`slot_repr.objects.memo_for`); 0: none.
    """

    def __init__(self, output: str, encoder: nn.Module, frame_size: tuple[int, int],
                 feature_size: FeatureSize = None, concat_rgb: bool = False,
                 device: str = "auto", batch_size: int = 64, dtype: Any = np.float32,
                 tile_memo: int = TILE_MEMO):
        if isinstance(output, _EncoderOutput):
            output = output.key
        if output not in OUTPUTS:
            raise ValueError(f"output must be one of {sorted(OUTPUTS)}, got {output!r}")
        self.output = OUTPUTS[output]
        if concat_rgb and (self.output.masks or self.output.tokens):
            raise ValueError(f"concat_rgb applies to feature maps, not to {self.output.key}")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float16):
            raise ValueError(f"dtype must be float32 or float16, got {dtype!r}")
        self.key = self.output.key
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.feature_size = feature_size
        self.concat_rgb = bool(concat_rgb)
        self._size = None if self.output.tokens else _output_size(feature_size,
                                                                  self.frame_size)
        self._encoding = FrozenEncoding(encoder, self.output.required, device, batch_size)
        self._memo = (memo_for(self._encoding.encoder, tile_memo) if self.output.tokens
                      else None)
        probe = self(np.zeros((1, *self.frame_size, 3), np.uint8))[0]
        low, high = (0.0, 1.0) if self.output.masks else (-np.inf, np.inf)
        self.space = spaces.Box(low, high, probe.shape, self.dtype)

    def settings(self) -> dict[str, Any]:
        """What decides the values besides the encoder's weights (JSON-able)."""
        size = self.feature_size
        settings = {"output": self.key, "frame_size": list(self.frame_size),
                    "feature_size": list(size) if isinstance(size, tuple | list) else size,
                    "concat_rgb": self.concat_rgb, "dtype": self.dtype.name}
        if self.output.tokens:
            config = self._encoding.encoder.config
            settings["feature_size"] = None
            settings["reading"] = {k: v for k, v in dataclasses.asdict(config.reading).items()
                                   if not (k in READING_ADDED and v == READING_ADDED[k])}
            # what the values are: bf16 only where it runs (a cache made without it differs)
            settings["reading"]["read_bf16"] = (config.reading.read_bf16
                                                and bf16_kernels(self._encoding.device))
        return settings

    def _read(self, model: nn.Module, x: torch.Tensor, _frame: tuple[int, int]) -> torch.Tensor:
        if self.output.tokens:
            return self.output.read(model, x, self._memo).float()
        return _resize(self.output.read(model, x), self._size)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 frames ``[N, H, W, 3]`` to ``[N, C, h, w]`` of ``dtype``."""
        rgb = frames_of(rgb, self.frame_size)
        out = self._encoding(rgb, self._read)
        if self.concat_rgb:
            return self.with_frames(rgb, out)
        return out.astype(self.dtype, copy=False)

    def with_frames(self, rgb: np.ndarray, maps: np.ndarray) -> np.ndarray:
        """``[rgb / 255, maps]`` of ``dtype`` (the frames area-resized to the maps' size): what
        ``concat_rgb`` makes of these frames' feature maps, also when the maps come from a
        feature cache entry made without it (the same values: float16 maps are exact in
        float32)."""
        rgb = frames_of(rgb, self.frame_size)
        # read-only frames (a memory-mapped dataset) are copied, not handed to torch as is
        frames = torch.from_numpy(np.require(rgb, requirements=["C", "W"]))
        frames = frames.permute(0, 3, 1, 2).float()
        frames = frames / 255.0
        if frames.shape[-2:] != maps.shape[-2:]:
            frames = F.interpolate(frames, size=maps.shape[-2:], mode="area")
        return np.concatenate([frames.numpy(), maps], axis=1).astype(self.dtype, copy=False)


class _EncoderWrapper:
    """Shared body of the single-env and vector wrappers: the added space and the encoding."""

    output: _EncoderOutput

    def _setup(self, single: gym.Space, encoder: nn.Module | FrozenFeatures, concat_rgb: bool,
               feature_size: FeatureSize, device: str, batch_size: int,
               dtype: Any = np.float32, objects: bool = False) -> spaces.Dict:
        rgb = _rgb_space(single)
        self.objects = None
        if objects:
            if not isinstance(encoder, SlotAttentionAutoEncoder):
                raise ValueError(f"objects=True reads a Slot Attention model's segments; "
                                 f"{type(self).__name__} was given a "
                                 f"{type(encoder).__name__}")
            self.objects = FrozenObjects(encoder, rgb.shape[-3:-1], device, batch_size)
        if isinstance(encoder, FrozenFeatures):
            self.features = encoder
            own = getattr(type(self), "output", None)
            if own is not None and own.key != encoder.key:
                raise ValueError(f"{type(self).__name__} adds {own.key!r}; the features "
                                 f"given compute {encoder.key!r}")
            if encoder.frame_size != tuple(rgb.shape[-3:-1]):
                raise ValueError(f"the features encode frames of {encoder.frame_size}, the "
                                 f"env gives {tuple(rgb.shape[-3:-1])}")
        else:
            self.features = FrozenFeatures(self.output, encoder, rgb.shape[-3:-1],
                                           feature_size, concat_rgb, device, batch_size, dtype)
        self.output = self.features.output
        added = self.objects.spaces if self.objects is not None else {}
        return spaces.Dict({**single.spaces, self.output.key: self.features.space, **added})

    def _encode(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """uint8 frames ``[N, H, W, 3]`` to the added values: ``[N, C, h, w]`` under the
        output's key, and the object reading's with ``objects``."""
        added = {self.output.key: self.features(rgb)}
        return {**added, **self.objects(rgb)} if self.objects is not None else added


class _SingleEncoderWrapper(_EncoderWrapper, gym.ObservationWrapper):
    def __init__(self, env: gym.Env, encoder: nn.Module | FrozenFeatures,
                 concat_rgb: bool = False, feature_size: FeatureSize = None,
                 device: str = "auto", batch_size: int = 64, dtype: Any = np.float32,
                 objects: bool = False):
        """Args:
            env: an env with a Dict observation holding ``rgb`` (for a VectorEnv, the class
                of the same name in :mod:`slot_repr.wrappers.vector`).
            encoder: a frozen model of the right kind (:func:`slot_repr.load_encoder`), or a
                built :class:`FrozenFeatures` (then the other arguments are ignored).
            concat_rgb: put ``[rgb / 255, features]`` under the key.
            feature_size: ``None`` (the frame's size), ``(h, w)``, or ``"native"`` (the
                encoder's own map size).
            device: where the encoder runs ("auto": CUDA when present).
            batch_size: frames per encoder call.
            dtype: float32 (default) or float16 values.
            objects: also add a Slot Attention model's object reading (slot_repr.objects).
        """
        if isinstance(env, gym.vector.VectorEnv):
            name = type(self).__name__
            raise TypeError(f"{name} wraps a single env, got the VectorEnv {env}: use "
                            f"slot_repr.wrappers.vector.{name}")
        gym.ObservationWrapper.__init__(self, env)
        self.observation_space = self._setup(env.observation_space, encoder, concat_rgb,
                                             feature_size, device, batch_size, dtype, objects)

    def observation(self, observation):
        added = self._encode(np.asarray(observation["rgb"])[None])
        return {**observation, **{key: value[0] for key, value in added.items()}}


class FeatureWrapper(_SingleEncoderWrapper):
    """Add what a built :class:`FrozenFeatures` computes, under its key."""

    def __init__(self, env: gym.Env, features: FrozenFeatures):
        if not isinstance(features, FrozenFeatures):
            raise TypeError(f"features must be a FrozenFeatures, got {type(features).__name__}")
        super().__init__(env, features)


class SlotFeatureWrapper(_SingleEncoderWrapper):
    """Add phi(I) of a frozen Slot Attention encoder, ``slot_features [C, h, w]``."""

    output = OUTPUTS["slot_features"]


class SlotTokenWrapper(_SingleEncoderWrapper):
    """Add the object reading of a frozen Slot Attention model as tokens, ``slot_tokens
    [S, D + 4]`` (slot vector, centroid y x, area, valid; :func:`slot_repr.objects.token_reading`).
    """

    output = OUTPUTS["slot_tokens"]


class SlotMaskWrapper(_SingleEncoderWrapper):
    """Add the K slot masks of a frozen Slot Attention autoencoder, ``slot_masks [K, h, w]``."""

    output = OUTPUTS["slot_masks"]


class AutoencoderFeatureWrapper(_SingleEncoderWrapper):
    """Add phi(I) of a frozen autoencoder, ``ae_features [C, h, w]``."""

    output = OUTPUTS["ae_features"]


class MoCoFeatureWrapper(_SingleEncoderWrapper):
    """Add phi(I) of a frozen MoCo query encoder, ``moco_features [C, h, w]``."""

    output = OUTPUTS["moco_features"]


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

__all__ = ["OUTPUTS", "AutoencoderFeatureWrapper", "FeatureSize", "FeatureWrapper",
           "FrozenFeatures", "GTSegmentationWrapper", "MoCoFeatureWrapper", "SlotFeatureWrapper",
           "SlotMaskWrapper", "SlotTokenWrapper", "vector"]
