"""Batched image augmentations for MoCo v2, on tensors (no torchvision).

Random resized crop (area 0.2-1) with horizontal flip, colour jitter (0.4, 0.4, 0.4, 0.1)
with probability 0.8, grayscale with probability 0.2, and a 3x3 blur with probability 0.5.
Every draw comes from the given ``torch.Generator``, so a seeded run repeats exactly.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

_LUMA = torch.tensor([0.299, 0.587, 0.114])


def _uniform(n: int, low: float, high: float, generator, device) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=generator, device=device)


def random_resized_crop(x: torch.Tensor, generator: torch.Generator,
                        scale: tuple[float, float] = (0.2, 1.0)) -> torch.Tensor:
    """Crop a random area fraction in ``scale`` (aspect 3/4-4/3), flip half, resize back."""
    b, dev = x.shape[0], x.device
    area = _uniform(b, *scale, generator, dev)
    ratio = torch.exp(_uniform(b, math.log(3 / 4), math.log(4 / 3), generator, dev))
    sw = torch.sqrt(area * ratio).clamp(max=1.0)
    sh = torch.sqrt(area / ratio).clamp(max=1.0)
    cx = (_uniform(b, -1, 1, generator, dev)) * (1 - sw)
    cy = (_uniform(b, -1, 1, generator, dev)) * (1 - sh)
    flip = torch.where(torch.rand(b, generator=generator, device=dev) < 0.5, -1.0, 1.0)
    theta = torch.zeros(b, 2, 3, device=dev)
    theta[:, 0, 0], theta[:, 0, 2] = sw * flip, cx
    theta[:, 1, 1], theta[:, 1, 2] = sh, cy
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    return F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)


def colour_jitter(x01: torch.Tensor, generator: torch.Generator, strength: float = 0.4,
                  hue: float = 0.1, p: float = 0.8) -> torch.Tensor:
    """Brightness, contrast and saturation factors in [1 - s, 1 + s], a hue rotation."""
    b, dev = x01.shape[0], x01.device
    luma = _LUMA.to(dev, x01.dtype)
    apply = (torch.rand(b, generator=generator, device=dev) < p).view(b, 1, 1, 1)
    bright = _uniform(b, 1 - strength, 1 + strength, generator, dev).view(b, 1, 1, 1)
    contrast = _uniform(b, 1 - strength, 1 + strength, generator, dev).view(b, 1, 1, 1)
    saturation = _uniform(b, 1 - strength, 1 + strength, generator, dev).view(b, 1, 1, 1)
    angle = _uniform(b, -hue, hue, generator, dev) * 2 * math.pi
    y = x01 * bright
    grey = (y * luma.view(1, 3, 1, 1)).sum(1, keepdim=True)
    y = (y - grey.mean(dim=(2, 3), keepdim=True)) * contrast + grey.mean(dim=(2, 3), keepdim=True)
    grey = (y * luma.view(1, 3, 1, 1)).sum(1, keepdim=True)
    y = (y - grey) * saturation + grey
    y = _rotate_hue(y, angle)
    return torch.where(apply, y.clamp(0, 1), x01)


def _rotate_hue(x01: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate chroma about the grey axis by ``angle`` radians (YIQ-style)."""
    b = x01.shape[0]
    cos, sin = torch.cos(angle), torch.sin(angle)
    k = 1.0 / 3.0
    s3 = math.sqrt(1.0 / 3.0)
    # Rodrigues rotation about the (1, 1, 1) axis.
    m = torch.empty(b, 3, 3, device=x01.device, dtype=x01.dtype)
    m[:, 0, 0] = m[:, 1, 1] = m[:, 2, 2] = cos + k * (1 - cos)
    m[:, 0, 1] = m[:, 1, 2] = m[:, 2, 0] = k * (1 - cos) - s3 * sin
    m[:, 0, 2] = m[:, 1, 0] = m[:, 2, 1] = k * (1 - cos) + s3 * sin
    return torch.einsum("bij,bjhw->bihw", m, x01)


def moco_v2_augment(x: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """One MoCo v2 view of ``[B, 3, H, W]`` images in [-1, 1]."""
    b, dev = x.shape[0], x.device
    x01 = (random_resized_crop(x, generator) + 1) / 2
    x01 = colour_jitter(x01, generator)
    grey = (x01 * _LUMA.to(dev, x01.dtype).view(1, 3, 1, 1)).sum(1, keepdim=True)
    to_grey = (torch.rand(b, generator=generator, device=dev) < 0.2).view(b, 1, 1, 1)
    x01 = torch.where(to_grey, grey.expand_as(x01), x01)
    blurred = F.avg_pool2d(F.pad(x01, (1, 1, 1, 1), mode="replicate"), 3, stride=1)
    to_blur = (torch.rand(b, generator=generator, device=dev) < 0.5).view(b, 1, 1, 1)
    x01 = torch.where(to_blur, blurred, x01)
    return x01 * 2 - 1
