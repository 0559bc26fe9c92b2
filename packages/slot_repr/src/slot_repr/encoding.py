"""A frozen encoder as a batched function of uint8 frames (used by wrappers and probes)."""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from slot_repr.device import pick_device
from slot_repr.interface import Encoder
from slot_repr.modules import to_model_input

Output = torch.Tensor | dict[str, torch.Tensor]
EncodeFn = Callable[[Encoder, torch.Tensor, tuple[int, int]], Output]
"""``fn(model, x, frame_size)``: x is a ``[B, 3, h, w]`` batch in [-1, 1] at the model's size;
it returns a tensor or a dict of tensors, batch first."""


class FrozenEncoding:
    """Runs ``fn`` of a frozen copy of an encoder over uint8 frames ``[N, H, W, 3]`` in batches.

    The encoder is copied (then moved to ``device``, put in eval mode and frozen), so the
    caller's model is left as it was: still on its device, still trainable. Frames are
    area-resized to the model's image size; ``fn`` gets the original frame size to resize its
    output back when it wants to.

    Args:
        encoder: any :class:`~slot_repr.interface.Encoder`.
        required: a class the encoder must be an instance of (e.g. a wrapper that reads slot
            masks needs a :class:`~slot_repr.SlotAttentionAutoEncoder`).
        device: where the copy runs ("auto": CUDA when present).
        batch_size: frames per call of ``fn``.
    """

    def __init__(self, encoder: Encoder, required: type | None = None, device: str = "auto",
                 batch_size: int = 64):
        if required is not None and not isinstance(encoder, required):
            raise TypeError(f"expected a {required.__name__}, got {type(encoder).__name__}")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.device = pick_device(device)
        self.encoder = copy.deepcopy(encoder).to(self.device).eval().requires_grad_(False)
        self.size = tuple(encoder.config.image_size)
        self.batch_size = batch_size

    @torch.no_grad()
    def __call__(self, rgb: np.ndarray, fn: EncodeFn) -> np.ndarray | dict[str, np.ndarray]:
        outputs: list[Output] = []
        for start in range(0, len(rgb), self.batch_size):
            batch = np.array(rgb[start:start + self.batch_size])  # a copy: inputs may be read-only
            x = to_model_input(torch.from_numpy(batch))
            if tuple(x.shape[-2:]) != self.size:
                x = F.interpolate(x, size=self.size, mode="area")
            outputs.append(fn(self.encoder, x.to(self.device), tuple(rgb.shape[1:3])))
        if isinstance(outputs[0], dict):
            return {k: torch.cat([o[k].float().cpu() for o in outputs]).numpy()
                    for k in outputs[0]}
        return torch.cat([o.cpu() for o in outputs]).numpy()


def frames_of(rgb, frame_size: tuple[int, int]) -> np.ndarray:
    """``rgb`` as a uint8 ``[N, H, W, 3]`` array of ``frame_size``; ValueError naming what
    it is otherwise."""
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[1:] != (*frame_size, 3):
        raise ValueError(f"frames must be uint8 [N, {frame_size[0]}, {frame_size[1]}, 3], "
                         f"got {rgb.dtype} {list(rgb.shape)}")
    return rgb


def resize_frames(frames: np.ndarray, size: tuple[int, int], nearest: bool = False
                  ) -> np.ndarray:
    """uint8 frames ``[N, H, W, 3]`` (or id maps ``[N, H, W]`` with ``nearest``) to ``size``.

    Area averaging for images, as the encoders see them; nearest for ids, which must not blend.
    """
    size = tuple(size)
    if frames.shape[1:3] == size:
        return frames
    x = torch.from_numpy(np.require(frames, requirements=["C", "W"]))  # a read-only view is copied
    x = x.unsqueeze(1).float() if nearest else x.permute(0, 3, 1, 2).float()
    y = F.interpolate(x, size=size, mode="nearest" if nearest else "area")
    y = y[:, 0] if nearest else y.permute(0, 2, 3, 1)
    return y.round().clamp(0, 255).to(torch.uint8).numpy()
