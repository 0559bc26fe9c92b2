"""Image augmentation of training batches.

A policy trained on a few dozen demonstrations memorises where things were in them; shifting
every training image by a few pixels (DrQ's random shift: replicate-pad, then crop at a
random offset) makes the encoder read positions relative to what it sees instead.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """Shift each image of a batch by its own random offset of up to ``pad`` pixels.

    Args:
        images: ``[B, C, H, W]`` float; every channel of an image (a stacked history, its
            features) moves together.
        pad: the largest shift in pixels along each axis (0: the images unchanged).
        generator: a CPU generator that draws the offsets.

    Returns:
        ``[B, C, H, W]``: the images, edge pixels repeated where they moved away.
    """
    if pad < 0:
        raise ValueError(f"pad must be >= 0 pixels, got {pad}")
    if pad == 0:
        return images
    b, _, h, w = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    dy, dx = torch.randint(0, 2 * pad + 1, (2, b), generator=generator).to(images.device)
    rows = dy[:, None] + torch.arange(h, device=images.device)  # [B, H]
    cols = dx[:, None] + torch.arange(w, device=images.device)  # [B, W]
    batch = torch.arange(b, device=images.device)[:, None, None]
    # advanced indices on dims 0, 2, 3 with a slice between: [B, H, W, C]
    return padded[batch, :, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)
