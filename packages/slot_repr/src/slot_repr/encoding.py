"""A frozen encoder as a batched function of uint8 frames (used by wrappers and probes)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from slot_repr.modules import to_model_input
from slot_repr.registry import model_name
from slot_repr.training import pick_device

EncodeFn = Callable[[nn.Module, torch.Tensor, tuple[int, int]], torch.Tensor]
"""``fn(model, x, frame_size)``: x is a ``[B, 3, h, w]`` batch in [-1, 1] at the model's size."""


class FrozenEncoding:
    """Runs ``fn`` of a frozen encoder over uint8 frames ``[N, H, W, 3]`` in batches.

    Frames are area-resized to the model's image size; ``fn`` gets the original frame size
    to resize its output back when it wants to.
    """

    def __init__(self, encoder: nn.Module, expected: str | None = None, device: str = "auto",
                 batch_size: int = 64):
        if expected is not None and model_name(encoder) != expected:
            raise TypeError(f"expected a {expected} encoder, got {model_name(encoder)}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.device = pick_device(device)
        self.encoder = encoder.to(self.device).eval().requires_grad_(False)
        self.size = tuple(encoder.config.image_size)
        self.batch_size = batch_size

    @torch.no_grad()
    def __call__(self, rgb: np.ndarray, fn: EncodeFn) -> np.ndarray:
        outputs = []
        for start in range(0, len(rgb), self.batch_size):
            batch = np.ascontiguousarray(rgb[start:start + self.batch_size])
            x = to_model_input(torch.from_numpy(batch))
            if tuple(x.shape[-2:]) != self.size:
                x = F.interpolate(x, size=self.size, mode="area")
            outputs.append(fn(self.encoder, x.to(self.device), tuple(rgb.shape[1:3])).cpu())
        return torch.cat(outputs).numpy()


def resize_frames(frames: np.ndarray, size: tuple[int, int], nearest: bool = False
                  ) -> np.ndarray:
    """uint8 frames ``[N, H, W, 3]`` (or id maps ``[N, H, W]`` with ``nearest``) to ``size``.

    Area averaging for images, as the encoders see them; nearest for ids, which must not blend.
    """
    size = tuple(size)
    if frames.shape[1:3] == size:
        return frames
    x = torch.from_numpy(np.ascontiguousarray(frames))
    x = x.unsqueeze(1).float() if nearest else x.permute(0, 3, 1, 2).float()
    y = F.interpolate(x, size=size, mode="nearest" if nearest else "area")
    y = y[:, 0] if nearest else y.permute(0, 2, 3, 1)
    return y.round().clamp(0, 255).to(torch.uint8).numpy()
