"""What the localization probes read from each frozen encoder, per frame.

| encoder | key | shape | probe |
|---|---|---|---|
| slot | ``centres`` | ``[K, 2]`` mask centres of mass (the paper's input) | mlp |
| slot | ``slot_set`` | ``[K, 6 + 3 + D]`` mask moments, mean colour, slot vector | slots |
| ae | ``pooled`` | ``[C]`` global-average-pooled features | mlp |
| moco | ``embedding`` | ``[128]`` | mlp |
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from slot_repr.encoding import FrozenEncoding
from slot_repr.localization import mask_features
from slot_repr.registry import model_name


def _slot_set(model: nn.Module, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    out = model(x)  # masks at the model's size
    return torch.cat([mask_features(out["masks"], x), out["slots"].float()], dim=-1)


def _pooled(model: nn.Module, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    return model.pooled(x).float()


def _embedding(model: nn.Module, x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    return model.embedding(x).float()


def probe_inputs(encoder: nn.Module, frames: np.ndarray, device: str = "auto",
                 batch_size: int = 64) -> dict[str, np.ndarray]:
    """Encodes uint8 frames ``[N, H, W, 3]`` into the probe inputs of the table above."""
    name = model_name(encoder)
    encoding = FrozenEncoding(encoder, device=device, batch_size=batch_size)
    if name == "slot":
        slot_set = encoding(frames, _slot_set)
        return {"centres": slot_set[..., 1:3].copy(), "slot_set": slot_set}
    if name == "ae":
        return {"pooled": encoding(frames, _pooled)}
    if name == "moco":
        return {"embedding": encoding(frames, _embedding)}
    raise TypeError(f"no probe inputs for a {name} encoder")
