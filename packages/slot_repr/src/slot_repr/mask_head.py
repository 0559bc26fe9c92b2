"""A mask head for the fast reading: each tile's attention maps turned into the masks its own
decoder would draw.

The fast reading (``inference="fast"``, slot_repr.tiling.read_fast) takes a tile's last
attention map, sharpened by its pixels' colours, as its masks. The attention spreads past a
block's edge onto the table and the rod, so its blocks' IoU stays below the tiled reading's
(results/slot-cpu/posterior_probe). The head reads, for every tile pixel and slot, the
attention there and around it, the pixel's colour and the slot's, and is trained to give the
label the tiled reading gives that pixel: the decoder's mixture posterior of the *same*
tile's *same* slots (no matching between readings, and no ground truth: the model's own
decoder is the teacher). ``inference="fast-head"`` reads with it; tools/train_mask_head.py
trains it on a model's frames.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from slot_repr import tiling
from slot_repr.device import bf16_kernels
from slot_repr.modules import crop_frames, to_model_input

HIDDEN = (16, 16)
"""The head's hidden widths (fixed: a reading setting would change every cache key)."""
FAST_SIGMA = 0.4
"""The std of the colour posterior the head corrects: the fast reading's (its benchmark's)."""


TILES_PER_CHUNK = 4
"""Tiles whose pixels go through the MLP together: their hidden activations ([16, 4 x 8 x
1024] floats, 2 MB) stay near the core (a frame's 55 tiles 3x faster than 8 at a time on an
AMD EPYC core, whose 4 MB ones miss)."""


@functools.lru_cache(maxsize=8)
def _band(side: int, width: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """``[side, side]`` the 1-D mean over ``width`` neighbours (fewer at the edges) as a
    matrix."""
    i = torch.arange(side, device=device)
    near = ((i[:, None] - i[None]).abs() <= width // 2).to(dtype)
    return near / near.sum(dim=1, keepdim=True)


def _box_mean(maps: torch.Tensor, side: int, width: int = 5) -> torch.Tensor:
    """``[N, K, side * side]`` maps averaged over ``width`` x ``width`` pixels around (fewer at
    the edges): a clipped window is a rectangle, so the 2-D mean is the 1-D mean along
    columns of the 1-D mean along rows, two small matrix products (5x faster than pooling)."""
    n, k, p = maps.shape
    band = _band(side, width, maps.device, maps.dtype)
    return (band @ maps.view(n * k, side, side) @ band.T).reshape(n, k, p)


def pixel_features(attn: torch.Tensor, colours: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """From ``attn [N, K, P]`` (square tiles) and ``colours [N, P, 3]``: the scalars ``[5, N,
    K, P]`` of every tile pixel and slot (log attention there and over the 5x5 around, the
    colour error to the slot's colour, their posterior and its log-share among the slots),
    each slot's colour ``[N, K, 3]`` (the mean over its attention's core, attention ** 16:
    the attention's long tail over the table would pull it towards the table's) and the
    colour posterior ``[N, K, P]``."""
    n, k, p = attn.shape
    log_attn = attn.clamp_min(1e-6).log()
    core = attn * attn
    for _ in range(3):  # ** 16 by squaring
        core = core * core
    mean = (core / core.sum(-1, keepdim=True).clamp_min(1e-12)) @ colours
    error = ((colours * colours).sum(-1)[:, None] - 2 * mean @ colours.transpose(1, 2)
             + (mean * mean).sum(-1)[..., None])
    posterior = log_attn - error / (2 * FAST_SIGMA ** 2)
    maps = (log_attn / 6, _box_mean(log_attn, int(round(p ** 0.5))) / 6, error,
            posterior / 12, posterior.log_softmax(dim=1) / 6)
    return torch.stack(maps), mean, posterior


class MaskHead(nn.Module):
    """A per-pixel MLP, the same for every slot: logits ``[N, K, P]`` of each tile pixel's
    slot, as a correction of the colour posterior (zero at initialisation, so an untrained
    head reads as the posterior). Its first layer is split by what the inputs vary over (the
    pixel's colour is added once a pixel, the slot's once a slot): no ``[N, K, P, 11]``
    input is built. The layers run channels first (``weight @ [C, N * K * P]``), a few tiles
    at a time (``TILES_PER_CHUNK``): 3-4x faster on a CPU core than rows of features."""

    def __init__(self, hidden: tuple[int, ...] = HIDDEN):
        super().__init__()
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden widths must be >= 1, got {hidden}")
        self.scalars = nn.Linear(5, hidden[0])
        self.pixel = nn.Linear(3, hidden[0], bias=False)
        self.slot = nn.Linear(3, hidden[0], bias=False)
        layers: list[nn.Module] = []
        for width, after in zip(hidden, (*hidden[1:], 1), strict=True):
            layers += [nn.ReLU(), nn.Linear(width, after)]
        self.rest = nn.Sequential(*layers)
        nn.init.zeros_(layers[-1].weight)
        nn.init.zeros_(layers[-1].bias)

    def forward(self, attn: torch.Tensor, colours: torch.Tensor) -> torch.Tensor:
        return torch.cat([self._logits(a, c) for a, c in
                          zip(attn.float().split(TILES_PER_CHUNK),
                              colours.float().split(TILES_PER_CHUNK), strict=True)])

    def _logits(self, attn: torch.Tensor, colours: torch.Tensor) -> torch.Tensor:
        n, k, p = attn.shape
        scalars, mean, posterior = pixel_features(attn, colours)
        first = (self.scalars.weight @ scalars.view(5, -1)).view(-1, n, k, p)
        pixel = self.pixel.weight @ colours.reshape(-1, 3).T  # [H, N * P]
        slot = torch.addmm(self.scalars.bias[:, None], self.slot.weight,
                           mean.reshape(-1, 3).T)  # [H, N * K], with the first bias
        first += pixel.view(-1, n, 1, p)  # in place: no [H, N, K, P] sum is made
        first += slot.view(-1, n, k, 1)
        x = first.view(len(first), -1)
        for layer in self.rest:
            x = x.relu_() if isinstance(layer, nn.ReLU) else _channels_first(layer, x)
        return posterior + x.view(n, k, p)


def _channels_first(layer: nn.Linear, x: torch.Tensor) -> torch.Tensor:
    """``layer`` applied to the columns of ``x [in, M]``: ``[out, M]``."""
    if layer.bias is None:
        return layer.weight @ x
    return torch.addmm(layer.bias[:, None], layer.weight, x)


@dataclass(frozen=True)
class MaskHeadTraining:
    """How the head is trained (tools/train_mask_head.py's options)."""

    frames: int = 400
    """Evenly spaced frames of the dataset whose tiles are the training set (the last tenth
    held out for the agreement figure)."""
    steps: int = 3000
    """Adam steps (the learning rate cosine-annealed to 0 over them)."""
    batch_tiles: int = 64
    """Tiles a step (each gives K x P rows: every pixel with every slot)."""
    lr: float = 3e-3
    """Adam's learning rate at the start."""
    teacher_sigma: float = 0.2
    """The tiled reading's posterior sigma: the teacher's labels (results/slot-cpu/bp8's)."""
    seed: int = 0
    """Seeds the head's initialisation and the batches."""
    log_every: int = 250
    """Steps between the logged mean losses."""

    def __post_init__(self) -> None:
        if min(self.frames, self.steps, self.batch_tiles, self.log_every) < 1 or self.lr <= 0:
            raise ValueError(f"frames, steps, batch_tiles and log_every must be >= 1 and lr "
                             f"> 0, got {self.frames}, {self.steps}, {self.batch_tiles}, "
                             f"{self.log_every}, {self.lr}")
        if self.frames < 2:
            raise ValueError(f"frames must be >= 2 (a tenth is held out), got {self.frames}")


@dataclass
class Tiles:
    """Tiles as the fast reading binds them, with the teacher's labels."""

    attn: torch.Tensor
    """``[N, K, P]`` float16."""
    colours: torch.Tensor
    """``[N, P, 3]`` float16, model input units."""
    labels: torch.Tensor
    """``[N, P]`` uint8: the tiled reading's slot of each pixel."""

    def __len__(self) -> int:
        return len(self.attn)


@torch.no_grad()
def teacher_tiles(model, frames: np.ndarray, teacher_sigma: float) -> Tiles:
    """Every tile of uint8 ``frames [F, H, W, 3]`` bound as ``model``'s fast reading binds
    it (under bf16 where the CPU has the kernels), labelled by the decoder's mixture posterior
    (std ``teacher_sigma``) of the same slots."""
    c = model.config
    crop = tuple(c.training.train_crop)
    layout = tiling.tile_layout(tuple(c.image_size), crop, c.reading.tile_stride)
    corners = torch.from_numpy(layout.corners).long()
    index = torch.from_numpy(tiling.tile_positions(layout, c.image_size[1], crop))
    bf16 = bf16_kernels("cpu")
    attns, colours, labels = [], [], []
    for frame in frames:
        image = to_model_input(torch.from_numpy(frame[None]))
        crops = crop_frames(image.repeat_interleave(len(corners), 0), corners, crop)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            slots, attn = (tiling.bind_shared(model, image, index)
                           if c.training.crop_context else model.bind(crops, corners))
            out = model.decode(slots, corners, crop)
        posterior = tiling.mixture_posterior(out, crops, teacher_sigma)
        labels.append(posterior.argmax(1).flatten(1).to(torch.uint8))
        attns.append(attn.half())
        colours.append(crops.flatten(2).transpose(1, 2).half())
    return Tiles(torch.cat(attns), torch.cat(colours), torch.cat(labels))


def train_mask_head(tiles: Tiles, config: MaskHeadTraining,
                    progress=None) -> tuple[MaskHead, list[dict[str, float]]]:
    """A head trained by cross-entropy to the teacher's labels on random batches of
    ``tiles``; returns it (eval mode) and the mean loss every ``log_every`` steps.
    ``progress(step, loss)``: called at each log."""
    generator = torch.Generator().manual_seed(config.seed)
    torch.manual_seed(config.seed)
    head = MaskHead()
    optimizer = torch.optim.Adam(head.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, config.steps)
    log, running = [], []
    for step in range(1, config.steps + 1):
        pick = torch.randint(len(tiles), (config.batch_tiles,), generator=generator)
        loss = F.cross_entropy(head(tiles.attn[pick], tiles.colours[pick]),
                               tiles.labels[pick].long())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
        running.append(loss.item())
        if step % config.log_every == 0 or step == config.steps:
            log.append({"step": step, "train/cross_entropy": float(np.mean(running))})
            running = []
            if progress is not None:
                progress(step, log[-1]["train/cross_entropy"])
    return head.eval(), log


@torch.no_grad()
def agreement(head: MaskHead | None, tiles: Tiles, chunk: int = 512) -> float:
    """Share of tile pixels labelled as the teacher labels them (None: by the colour
    posterior the head starts from)."""
    hits = 0
    for start in range(0, len(tiles), chunk):
        attn = tiles.attn[start:start + chunk].float()
        colours = tiles.colours[start:start + chunk].float()
        logits = pixel_features(attn, colours)[2] if head is None else head(attn, colours)
        hits += (logits.argmax(1) == tiles.labels[start:start + chunk].long()).sum().item()
    return hits / tiles.labels.numel()
