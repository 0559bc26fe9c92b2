"""A stable-baselines3 features extractor for observations with encoder outputs.

Every 3-D Box is an image-like map, channels first ``[C, H, W]``: the layout every key of
:mod:`slot_repr.wrappers` is added in, and the one SB3 gives uint8 images (``rgb [H, W, 3]``
is transposed by SB3's ``VecTransposeImage`` and divided by 255 before the extractor). Each
map goes through a small CNN; vector and discrete keys are flattened; everything is
concatenated. The layout is read from that convention, never from a key's name.
"""

from __future__ import annotations

import torch
from gymnasium import spaces
from torch import nn

try:
    from stable_baselines3.common.preprocessing import get_flattened_obs_dim
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
except ImportError as e:  # optional dependency
    raise ImportError(
        "slot_repr.sb3 needs stable-baselines3: pip install 'slot-repr[sb3]'") from e


class _MapEncoder(nn.Module):
    def __init__(self, channels: int, out_dim: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(channels, 32, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(64, out_dim), nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.float())


class EncodedObservationExtractor(BaseFeaturesExtractor):
    """Features for ``PPO("MultiInputPolicy", env)`` on wrapped BlockPush observations.

    Args:
        observation_space: a Dict space (e.g. of :class:`~slot_repr.wrappers.SlotFeatureWrapper`).
        map_features: output size of each map's CNN.
    """

    def __init__(self, observation_space: spaces.Dict, map_features: int = 64):
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(f"expected a Dict observation space, got {observation_space}")
        encoders: dict[str, nn.Module] = {}
        total = 0
        for key, space in observation_space.spaces.items():
            if isinstance(space, spaces.Box) and len(space.shape) == 3:
                encoders[key] = _MapEncoder(space.shape[0], map_features)  # [C, H, W]
                total += map_features
            else:
                encoders[key] = nn.Flatten()
                total += get_flattened_obs_dim(space)
        super().__init__(observation_space, features_dim=total)
        self.extractors = nn.ModuleDict(encoders)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([self.extractors[k](observations[k].float())
                          for k in self.extractors], dim=1)


def policy_kwargs(map_features: int = 64) -> dict:
    """``policy_kwargs`` for SB3 algorithms using :class:`EncodedObservationExtractor`."""
    return {"features_extractor_class": EncodedObservationExtractor,
            "features_extractor_kwargs": {"map_features": map_features}}


__all__ = ["EncodedObservationExtractor", "policy_kwargs"]
