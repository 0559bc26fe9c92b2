"""An image encoder that says where things are: CoordConv, keypoints and a goal query.

A goal-conditioned policy must turn "the target is block j" into "the target is there". An
encoder that ends in a global average pool keeps what each channel saw, not where; this one
reads position out explicitly:

- coordinate channels (y, x in [-1, 1]) on the input and again on the feature map, so a
  convolution and an attention key can tell positions apart (CoordConv);
- ``keypoints`` goal-free keypoints: a 1x1 conv to K maps, each map's expected (x, y) under a
  softmax over positions (a spatial soft-argmax, as robomimic's and Diffusion Policy's);
- a goal query: the target's embedding is the query of a multi-head attention over the
  feature map's positions; each head returns the expected (x, y) of its attention and the
  attended value vector. Several heads, since blocks of one colour come in pairs.

Shapes: ``[B, C, H, W]`` in, ``[B, out_dim]`` out.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ibc_policy.film import FiLM


def coordinate_grid(h: int, w: int, like: torch.Tensor) -> torch.Tensor:
    """``[2, H, W]``: each pixel's (y, x), rows top to bottom and columns left to right, in
    [-1, 1] (pixel centres on a linspace, so a 1-pixel map sits at 0)."""
    ys = torch.linspace(-1, 1, h, device=like.device, dtype=like.dtype)
    xs = torch.linspace(-1, 1, w, device=like.device, dtype=like.dtype)
    return torch.stack(torch.meshgrid(ys, xs, indexing="ij"))


def add_coordinates(x: torch.Tensor, grid: torch.Tensor | None = None) -> torch.Tensor:
    """``[B, C, H, W] -> [B, C + 2, H, W]``: the pixel coordinates (``grid``, made when not
    given) as two more channels."""
    if grid is None:
        grid = coordinate_grid(x.shape[2], x.shape[3], x)
    return torch.cat([x, grid.expand(len(x), -1, -1, -1)], dim=1)


def expected_position(weights: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """``weights [B, M, H*W]`` (each row sums to 1) and ``grid [2, H, W]`` -> ``[B, M, 2]``:
    the expected (x, y) of each distribution."""
    yx = grid.flatten(1)  # [2, HW]
    return torch.einsum("bmp,cp->bmc", weights, yx).flip(-1)


class SpatialReadout(nn.Module):
    """Feature map ``[B, D, H, W]`` (+ target ``[B]``) -> keypoints, the goal's positions and
    what the goal heads attended to: ``[B, 2K + heads * (2 + value_dim)]``."""

    def __init__(self, channels: int, keypoints: int, num_targets: int, heads: int,
                 key_dim: int = 16, value_dim: int = 16, scale: float | None = None,
                 norm: bool = False):
        super().__init__()
        self.norm = nn.InstanceNorm2d(channels) if norm else None
        self.heads, self.key_dim, self.value_dim = heads, key_dim, value_dim
        self.keypoints = nn.Conv2d(channels, keypoints, 1) if keypoints else None
        # a learnable log-scale per softmax (keypoints, then goal heads), or none
        self.log_scale = None if scale is None else nn.Parameter(
            torch.full((keypoints + heads,), math.log(scale)))
        if heads:
            self.query = nn.Embedding(num_targets, heads * key_dim)
            self.key = nn.Conv2d(channels + 2, heads * key_dim, 1)
            self.value = nn.Conv2d(channels + 2, heads * value_dim, 1)
        self.out_dim = 2 * keypoints + heads * (2 + value_dim)

    def forward(self, x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        grid = coordinate_grid(*x.shape[2:], x)
        maps, attention, values = self.softmaxes(x, target, grid)
        parts = []
        if maps is not None:
            parts.append(expected_position(maps, grid).flatten(1))
        if attention is not None:
            what = torch.einsum("bmp,bmdp->bmd", attention, values)
            parts += [expected_position(attention, grid).flatten(1), what.flatten(1)]
        return torch.cat(parts, dim=-1)

    def softmaxes(self, x: torch.Tensor, target: torch.Tensor, grid: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor | None]:
        """The distributions over positions the readout reads: the keypoints' ``[B, K, H*W]``,
        the goal heads' ``[B, heads, H*W]`` and the heads' values ``[B, heads, value_dim,
        H*W]`` (None where there are none)."""
        if grid is None:
            grid = coordinate_grid(*x.shape[2:], x)
        scored = x if self.norm is None else self.norm(x)  # what the softmax logits read
        maps = attention = values = None
        if self.keypoints is not None:
            logits = self.keypoints(scored).flatten(2).float()
            if self.log_scale is not None:
                logits = logits * self.log_scale[:logits.shape[1], None].exp()
            maps = logits.softmax(-1).to(x.dtype)
        if self.heads:
            b, m = len(x), self.heads
            q = self.query(target.long()).view(b, m, 1, self.key_dim).to(x.dtype)
            k = self.key(add_coordinates(scored, grid)).flatten(2).view(b, m, self.key_dim, -1)
            values = self.value(add_coordinates(x, grid)).flatten(2).view(
                b, m, self.value_dim, -1)
            logits = (q @ k).squeeze(2).float() / math.sqrt(self.key_dim)  # [B, M, HW]
            if self.log_scale is not None:
                logits = logits * self.log_scale[-m:, None].exp()
            attention = logits.softmax(-1).to(x.dtype)
        return maps, attention, values


class SpatialEncoder(nn.Module):
    """CoordConv stack (conv 3x3 + ReLU per entry of ``channels``, each at its stride), then
    the :class:`SpatialReadout`. ``[B, C, H, W] (+ target [B]) -> [B, out_dim]``.

    With ``film`` every conv is FiLM-conditioned on the target, ``conv(x) * (1 + gamma) +
    beta`` before its ReLU (gamma, beta looked up per target, starting at 0: the plain
    stack), so a channel can come to mean "is the goal block" as a GT goal mask does, and the
    goal-free keypoints can follow it."""

    def __init__(self, in_channels: int, channels: tuple[int, ...], strides: tuple[int, ...],
                 keypoints: int, num_targets: int, heads: int, scale: float | None = None,
                 norm: bool = False, film: bool = False):
        super().__init__()
        layers: list[nn.Module] = []
        self.films = nn.ModuleList()
        width = in_channels + 2
        for c, s in zip(channels, strides, strict=True):
            layers += [nn.Conv2d(width, c, 3, stride=s, padding=1), nn.ReLU()]
            if film:
                self.films.append(FiLM(num_targets, c))
            width = c
        self.net = nn.Sequential(*layers)  # the parameter names saved policies carry
        self.readout = SpatialReadout(width, keypoints, num_targets, heads, scale=scale,
                                      norm=norm)
        self.out_dim = self.readout.out_dim

    def forward(self, x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        # NCHW: training steps ran 1.5x faster than channels-last on this CPU (whose strided
        # convolutions' backward copied the maps back and forth)
        x = add_coordinates(x)
        if not self.films:
            return self.readout(self.net(x), target)
        for i, film in enumerate(self.films):
            conv, relu = self.net[2 * i:2 * i + 2]
            x = relu(film.modulate(conv(x), target))
        return self.readout(x, target)
