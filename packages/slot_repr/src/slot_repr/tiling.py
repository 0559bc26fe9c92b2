"""Whole frames read by a crop-trained Slot Attention model: tiles, then merged segments.

A model trained on crops (``train_crop``) binds objects that fill a few % of a crop, not
those of a whole frame seen at once (results/slot-cpu). So a whole frame is read as tiles of
the crop size at half-crop strides, each at its place in the frame (positions are the
frame's, as in training). Every pixel takes the argmax slot (of the masks as
``posterior_sigma`` reads them) of the tile whose centre is nearest; two slots of
overlapping tiles are one segment when their argmax regions agree on the overlap (IoU above
``merge_iou``), transitively. A frame so gets a number of segments of its own; they are
ordered by area and padded with empty ones to a fixed count, so that batches stack.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from slot_repr.modules import crop_frames

CROPS_PER_PASS = 512
"""Tiles per forward pass: bounds the memory of a batch of frames."""


@dataclass(frozen=True)
class TileLayout:
    """Where the tiles of a frame lie and which pixels each owns."""

    corners: np.ndarray
    """``[T, 2]`` top-left (y, x) of every tile."""
    owner: np.ndarray
    """``[H, W]`` the tile whose centre is nearest each pixel (among those covering it)."""
    local: tuple[np.ndarray, np.ndarray]
    """``[H, W]`` y and x of each pixel inside its owner tile."""
    overlaps: tuple[tuple[int, int, tuple[slice, slice], tuple[slice, slice]], ...]
    """Every pair of overlapping tiles (i < j) with their common region, in each's own
    coordinates."""


def tile_corners(size: tuple[int, int], crop: tuple[int, int]) -> np.ndarray:
    """Top-left corners at half-crop strides, the last row and column flush with the edge."""
    axes = [sorted(set(range(0, full - c + 1, max(1, c // 2))) | {full - c})
            for full, c in zip(size, crop, strict=True)]
    return np.array([(t, s) for t in axes[0] for s in axes[1]])


@functools.lru_cache(maxsize=8)  # read_tiled runs once a batch; the layout is the model's
def tile_layout(size: tuple[int, int], crop: tuple[int, int]) -> TileLayout:
    (h, w), (ch, cw) = size, crop
    corners = tile_corners(size, crop)
    ys, xs = np.mgrid[0:h, 0:w]
    top, left = corners[:, 0, None, None], corners[:, 1, None, None]
    inside = (ys >= top) & (ys < top + ch) & (xs >= left) & (xs < left + cw)
    distance = (ys - top - ch / 2 + 0.5) ** 2 + (xs - left - cw / 2 + 0.5) ** 2
    owner = np.where(inside, distance, np.inf).argmin(axis=0)
    overlaps = []
    for i, (yi, xi) in enumerate(corners):
        for j in range(i + 1, len(corners)):
            yj, xj = corners[j]
            y0, y1 = max(yi, yj), min(yi, yj) + ch
            x0, x1 = max(xi, xj), min(xi, xj) + cw
            if y0 < y1 and x0 < x1:
                overlaps.append((i, j, (slice(y0 - yi, y1 - yi), slice(x0 - xi, x1 - xi)),
                                 (slice(y0 - yj, y1 - yj), slice(x0 - xj, x1 - xj))))
    return TileLayout(corners, owner, (ys - corners[owner, 0], xs - corners[owner, 1]),
                      tuple(overlaps))


def _root(parent: np.ndarray, i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = int(parent[i])
    return i


def merge_tiles(labels: np.ndarray, layout: TileLayout, num_slots: int, merge_iou: float
                ) -> np.ndarray:
    """``[H, W]`` segment ids (0 = the largest segment) of one frame from its tiles' argmax
    slots ``labels [T, h, w]``."""
    k = num_slots
    parent = np.arange(len(labels) * k)
    for i, j, region_i, region_j in layout.overlaps:
        a, b = labels[i][region_i].ravel(), labels[j][region_j].ravel()
        inter = np.bincount(a * k + b, minlength=k * k).reshape(k, k)
        union = inter.sum(axis=1, keepdims=True) + inter.sum(axis=0, keepdims=True) - inter
        for s, r in zip(*np.nonzero(inter > merge_iou * np.maximum(union, 1)), strict=True):
            parent[_root(parent, i * k + s)] = _root(parent, j * k + r)
    roots = np.array([_root(parent, u) for u in range(len(parent))])
    owner = layout.owner
    pixel = owner * k + labels[owner, layout.local[0], layout.local[1]]  # the owner's slot
    segment, area = np.unique(roots[pixel], return_inverse=True, return_counts=True)[1:]
    rank = np.empty(len(area), dtype=np.int64)
    rank[np.argsort(-area, kind="stable")] = np.arange(len(area))
    return rank[segment].reshape(pixel.shape)


@torch.no_grad()
def read_tiled(model, image: torch.Tensor, max_segments: int, merge_iou: float
               ) -> dict[str, torch.Tensor]:
    """Whole frames ``[B, 3, H, W]`` read tile by tile by a crop-trained ``model``.

    Returns ``masks [B, S, H, W]`` (one-hot segments, S = ``max_segments``; beyond it the
    smallest segments are one: the last), ``slots [B, S, D]`` (each segment's mean of its
    tiles' slot vectors, weighted by the pixels each gave it; zeros for padding),
    ``recon [B, 3, H, W]`` (each pixel from its owner tile's reconstruction) and
    ``count [B]`` (segments before capping).
    """
    c = model.config
    (h, w), crop, k = c.image_size, c.train_crop, c.num_slots
    layout = tile_layout((h, w), tuple(crop))
    corners = torch.from_numpy(layout.corners).long().to(image.device)
    frames_per_pass = max(1, CROPS_PER_PASS // len(corners))
    masks = torch.zeros(len(image), max_segments, h, w, device=image.device)
    slots = torch.zeros(len(image), max_segments, c.slot_dim, device=image.device)
    recon = torch.empty_like(image)
    counts = torch.zeros(len(image), dtype=torch.long)
    owner, ly, lx = (torch.from_numpy(a).to(image.device)
                     for a in (layout.owner, *layout.local))
    for start in range(0, len(image), frames_per_pass):
        chunk = image[start:start + frames_per_pass]
        offset = corners.repeat(len(chunk), 1)
        crops = crop_frames(chunk.repeat_interleave(len(corners), dim=0), offset, crop)
        out = model(crops, offset)
        tiles = model.posterior(out, crops, offset)[:, :k].argmax(dim=1).view(
            len(chunk), len(corners), *crop)
        tile_recon = out["recon"].view(len(chunk), len(corners), 3, *crop)
        tile_slots = out["slots"].float().view(len(chunk), len(corners) * k, -1)
        for b in range(len(chunk)):
            frame = start + b
            recon[frame] = tile_recon[b, owner, :, ly, lx].permute(2, 0, 1)
            segment = torch.from_numpy(merge_tiles(tiles[b].cpu().numpy(), layout, k,
                                                   merge_iou)).to(image.device)
            counts[frame] = int(segment.max()) + 1
            segment = segment.clamp(max=max_segments - 1)
            masks[frame] = (segment[None] == torch.arange(max_segments, device=image.device)
                            [:, None, None]).float()
            pixel = owner * k + tiles[b][owner, ly, lx]  # the tile slot each pixel shows
            weight = torch.zeros(max_segments, len(corners) * k, device=image.device)
            weight.index_put_((segment.flatten(), pixel.flatten()),
                              torch.ones(h * w, device=image.device), accumulate=True)
            slots[frame] = weight @ tile_slots[b] / weight.sum(dim=1, keepdim=True).clamp(min=1)
    return {"masks": masks, "slots": slots, "recon": recon, "count": counts}
