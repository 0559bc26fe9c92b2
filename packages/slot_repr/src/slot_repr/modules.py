"""Building blocks shared by the encoders: CNN, soft position embedding, broadcast decoder."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class EncoderSettings:
    """What every model shares: the frame size and the CNN encoder phi."""

    image_size: tuple[int, int] = (64, 128)
    """(H, W) of the frames the model takes."""
    channels: int = 64
    """Channels of phi's convolutions."""
    encoder_layers: int = 4
    """Convolutions of phi (each keeps the image size)."""
    encoder_kernel: int = 5
    """Odd kernel size of phi's convolutions (5, the official). Objects much smaller than the
    receptive field, layers x (kernel - 1) + 1 pixels, blur into the board and do not bind."""

    def __post_init__(self) -> None:
        h, w = (int(v) for v in self.image_size)
        if h < 4 or w < 4:
            raise ValueError(f"image_size must be (H, W) with both >= 4, got {self.image_size}")
        object.__setattr__(self, "image_size", (h, w))
        for name in ("channels", "encoder_layers"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.encoder_kernel < 1 or self.encoder_kernel % 2 == 0:
            raise ValueError(f"encoder_kernel must be odd and >= 1, got {self.encoder_kernel}")


def position_grid(height: int, width: int, device=None,
                  window: torch.Tensor | None = None) -> torch.Tensor:
    """``[H, W, 4]`` grid of (y, x, 1 - y, 1 - x), each in [0, 1] over the frame.

    With ``window`` ``[B, 4]`` (top, left, bottom, right of each crop in those frame
    coordinates) the grid is ``[B, H, W, 4]`` and spans each crop's part of the frame, so a
    model trained on crops sees the positions it will see on whole frames.
    """
    ramp_y = torch.linspace(0.0, 1.0, height, device=device)
    ramp_x = torch.linspace(0.0, 1.0, width, device=device)
    if window is None:
        y, x = torch.meshgrid(ramp_y, ramp_x, indexing="ij")
        return torch.stack([y, x, 1.0 - y, 1.0 - x], dim=-1)
    top, left, bottom, right = window.to(ramp_y).unbind(dim=1)
    y = (top[:, None] + (bottom - top)[:, None] * ramp_y)[:, :, None].expand(-1, -1, width)
    x = (left[:, None] + (right - left)[:, None] * ramp_x)[:, None, :].expand(-1, height, -1)
    return torch.stack([y, x, 1.0 - y, 1.0 - x], dim=-1)


def crop_window(offset: torch.Tensor, size: tuple[int, int], frame: tuple[int, int]
                ) -> torch.Tensor:
    """The :func:`position_grid` window ``[B, 4]`` of crops of ``size`` (h, w) whose top-left
    corners sit at ``offset`` ``[B, 2]`` (row, column) of a ``frame`` (H, W) grid, all in
    grid cells (pixels for an image, cells for the decoder's broadcast grid)."""
    offset = offset.float()
    span = torch.tensor([max(frame[0] - 1, 1), max(frame[1] - 1, 1)], device=offset.device)
    extent = torch.tensor([size[0] - 1, size[1] - 1], device=offset.device)
    return torch.cat([offset / span, (offset + extent) / span], dim=1)  # top, left, bottom, right


class SoftPositionEmbed(nn.Module):
    """Adds a learned linear map of the position grid to a ``[B, C, H, W]`` feature map."""

    def __init__(self, channels: int):
        super().__init__()
        self.proj = nn.Linear(4, channels)

    def forward(self, x: torch.Tensor, window: torch.Tensor | None = None) -> torch.Tensor:
        """``window`` ``[B, 4]``: the part of the frame each map covers (see
        :func:`position_grid`); None: the whole frame."""
        grid = position_grid(x.shape[-2], x.shape[-1], x.device, window).to(x.dtype)
        embedding = self.proj(grid)
        if window is None:
            return x + embedding.permute(2, 0, 1).unsqueeze(0)
        return x + embedding.permute(0, 3, 1, 2)


def relu_conv(in_channels: int, out_channels: int, kernel: int) -> nn.Conv2d:
    """A "same" convolution initialised for a ReLU after it (He, zero bias).

    PyTorch's default init shrinks the signal by ~2x per layer: after phi's four layers the
    features are ~40x smaller than the position embedding added to them, so Slot Attention
    starts out grouping by position alone and settles on stripes of the board, not objects.
    """
    conv = nn.Conv2d(in_channels, out_channels, kernel, padding=kernel // 2)
    nn.init.kaiming_uniform_(conv.weight, nonlinearity="relu")
    nn.init.zeros_(conv.bias)
    return conv


class CNNEncoder(nn.Module):
    """phi: ``layers`` stride-1 convolutions (``kernel`` x ``kernel``) with ReLU; the map keeps
    the image size.

    Input ``[B, 3, H, W]`` in [-1, 1]; output ``[B, C, H, W]`` (the map the wrappers expose).
    """

    def __init__(self, channels: int = 64, layers: int = 4, kernel: int = 5):
        super().__init__()
        convs: list[nn.Module] = []
        for i in range(layers):
            convs += [relu_conv(3 if i == 0 else channels, channels, kernel),
                      nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*convs)
        self.channels = channels

    @classmethod
    def from_settings(cls, settings: EncoderSettings) -> CNNEncoder:
        return cls(settings.channels, settings.encoder_layers, settings.encoder_kernel)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)


class BroadcastDecoder(nn.Module):
    """Spatial broadcast decoder made of upsampling and convolutions (no transposed convs).

    Each latent vector ``[N, D]`` is tiled on a small ``grid`` with its own position
    embedding, then doubled in size ``log2(H / grid_h)`` times (nearest upsampling followed by
    a 5x5 conv and ReLU), and mapped to ``out_channels`` by 5x5 and 3x3 convs.
    """

    def __init__(self, latent_dim: int, image_size: tuple[int, int], grid: tuple[int, int],
                 channels: int = 64, out_channels: int = 4, output_stride: int = 1):
        super().__init__()
        if output_stride < 1 or image_size[0] % output_stride or image_size[1] % output_stride:
            raise ValueError(f"output_stride {output_stride} must divide image size {image_size}")
        self.image_size = tuple(image_size)
        self.output_stride = output_stride
        (h, w), (gh, gw) = (image_size[0] // output_stride, image_size[1] // output_stride), grid
        ups = math.log2(h / gh) if gh > 0 else -1
        if h % gh or w % gw or h // gh != w // gw or ups != int(ups) or ups < 0:
            raise ValueError(
                f"decoder grid {grid} must divide the decoded size {(h, w)} by one power of 2 "
                f"in both directions (e.g. (8, 16) for (64, 128), (10, 20) for (160, 320))")
        self.grid = (gh, gw)
        self.cell = image_size[0] // gh  # image pixels per grid cell, per side
        self.pos = SoftPositionEmbed(latent_dim)
        stages: list[nn.Module] = []
        in_ch = latent_dim
        for _ in range(int(ups)):
            stages += [nn.Upsample(scale_factor=2, mode="nearest"),
                       relu_conv(in_ch, channels, 5), nn.ReLU(inplace=True)]
            in_ch = channels
        stages += [relu_conv(in_ch, channels, 5), nn.ReLU(inplace=True),
                   nn.Conv2d(channels, out_channels, 3, padding=1)]
        self.net = nn.Sequential(*stages)

    def forward(self, latents: torch.Tensor, offset: torch.Tensor | None = None,
                size: tuple[int, int] | None = None) -> torch.Tensor:
        """``[N, D]`` -> ``[N, out_channels, H, W]``.

        ``size`` (default the image size) with ``offset`` ``[N, 2]`` (each crop's top-left
        pixel, row and column) decodes crops of the frame there: the broadcast grid keeps its
        pixels per cell, so ``size`` and ``offset`` must be multiples of a cell, and each cell
        gets the position it has in the whole frame's grid.

        With ``output_stride`` s > 1 the 5x5 convolutions stop at ``H/s x W/s`` and the output
        is upsampled bilinearly: the full-resolution convolutions, run once per slot, are most
        of a training step, and this is the knob that makes CPU-sized runs affordable.
        """
        size = self.image_size if size is None else tuple(size)
        grid = self.grid_for(size)
        window = None
        if offset is not None:
            if bool((offset % self.cell).any()):
                raise ValueError(f"crop offsets must be multiples of {self.cell} pixels (a "
                                 f"decoder cell), got {offset.tolist()}")
            window = crop_window(offset // self.cell, grid, self.grid)
        x = latents[:, :, None, None].expand(-1, -1, *grid)
        y = self.net(self.pos(x, window))
        if self.output_stride > 1:
            y = F.interpolate(y, size=size, mode="bilinear", align_corners=False)
        return y

    def grid_for(self, size: tuple[int, int]) -> tuple[int, int]:
        """The broadcast grid that decodes to ``size`` (H, W); ValueError if none does."""
        if size[0] % self.cell or size[1] % self.cell:
            raise ValueError(f"decoded size {tuple(size)} must be a multiple of {self.cell} "
                             f"pixels (output stride x the decoder's upsampling)")
        return size[0] // self.cell, size[1] // self.cell


class FeatureMLP(nn.Module):
    """LayerNorm then a two-layer MLP over the flattened positions: ``[B, N, C]`` -> same."""

    def __init__(self, channels: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(channels), nn.Linear(channels, hidden),
                                 nn.ReLU(inplace=True), nn.Linear(hidden, hidden))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def to_model_input(rgb: torch.Tensor) -> torch.Tensor:
    """uint8 ``[B, H, W, 3]`` frames to float ``[B, 3, H, W]`` in [-1, 1]."""
    if rgb.dtype != torch.uint8:
        raise TypeError(f"frames must be uint8 [B, H, W, 3], got {rgb.dtype}")
    return rgb.permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


def crop_frames(x: torch.Tensor, offset: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``[B, C, h, w]``: each frame's crop of ``size`` at its ``offset`` (top, left)."""
    h, w = size
    return torch.stack([frame[:, top:top + h, left:left + w]
                        for frame, (top, left) in zip(x, offset.tolist(), strict=True)])
