"""Whole frames read by a crop-trained Slot Attention model: tiles, then merged segments.

A model trained on crops (``train_crop``) binds objects that fill a few % of a crop, not
those of a whole frame seen at once (results/slot-cpu). So a whole frame is read as tiles of
the crop size at half-crop strides (or ``tile_stride``), each at its place in the frame
(positions are the frame's, as in training). Every pixel takes the argmax slot (of the masks as
``posterior_sigma`` reads them) of the tile whose centre is nearest; two slots of
overlapping tiles are one segment when their argmax regions agree on the overlap (IoU above
``merge_iou``) and, with ``merge_colour``, their mean colours on their tiles are close,
transitively. (Transitive merging at IoU alone chains a slot that holds a block and some table
to the table's: on BlockPush8 that hides 11% of the visible blocks in another object's
segment, about 4 points of it in the table's; the colour gate stops the chain.) A frame so
gets a number of segments of its own; they are ordered by area and padded with empty ones to
a fixed count, so that batches stack.
"""

from __future__ import annotations

import functools
import hashlib
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from slot_repr.modules import crop_frames

CROPS_PER_PASS = {"cuda": 512, "cpu": 64}
"""Tiles per forward pass, by device type: bounds the memory of a batch of frames, and on a
CPU keeps a pass's activations in its caches (a 96x192 frame's 55 tiles read 1.5x faster
one frame a pass than 9 frames a pass: 184 against 279 ms a frame on one AVX2 core)."""


def frames_per_pass(tiles: int, device: torch.device) -> int:
    return max(1, CROPS_PER_PASS.get(device.type, CROPS_PER_PASS["cpu"]) // tiles)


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
    overlap_pixels: tuple[np.ndarray, np.ndarray, np.ndarray]
    """Every pixel of every overlap as a flat index into ``labels [T, h, w]`` in tile i and
    in tile j, and the overlap's number (what merging counts)."""


def tile_corners(size: tuple[int, int], crop: tuple[int, int], stride: int | None = None
                 ) -> np.ndarray:
    """Top-left corners every ``stride`` pixels (None: half the crop), the last row and column
    flush with the edge."""
    axes = [sorted(set(range(0, full - c + 1, max(1, stride or c // 2))) | {full - c})
            for full, c in zip(size, crop, strict=True)]
    return np.array([(t, s) for t in axes[0] for s in axes[1]])


@functools.lru_cache(maxsize=8)  # read_tiled runs once a batch; the layout is the model's
def tile_layout(size: tuple[int, int], crop: tuple[int, int], stride: int | None = None
                ) -> TileLayout:
    (h, w), (ch, cw) = size, crop
    corners = tile_corners(size, crop, stride)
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
    grid = np.arange(ch * cw).reshape(ch, cw)
    first = [i * ch * cw + grid[region_i].ravel() for i, _, region_i, _ in overlaps]
    second = [j * ch * cw + grid[region_j].ravel() for _, j, _, region_j in overlaps]
    pair = [np.full(f.size, n) for n, f in enumerate(first)]
    return TileLayout(corners, owner, (ys - corners[owner, 0], xs - corners[owner, 1]),
                      tuple(overlaps), tuple(np.concatenate(a) if a else np.zeros(0, int)
                                             for a in (first, second, pair)))


def _components(edges: np.ndarray, nodes: int) -> np.ndarray:
    """The smallest node of each node's connected component, ``edges [E, 2]``."""
    root = np.arange(nodes)
    while True:  # min-label propagation: as many rounds as the longest chain of merges
        low = np.minimum(root[edges[:, 0]], root[edges[:, 1]])
        new = root.copy()
        np.minimum.at(new, edges[:, 0], low)
        np.minimum.at(new, edges[:, 1], low)
        new = new[new]  # jump to the root's root
        if np.array_equal(new, root):
            return root
        root = new


def merge_tiles(labels: np.ndarray, layout: TileLayout, num_slots: int, merge_iou: float,
                colours: np.ndarray | None = None, merge_colour: float | None = None
                ) -> np.ndarray:
    """``[H, W]`` segment ids (0 = the largest segment) of one frame from its tiles' argmax
    slots ``labels [T, h, w]``; segments of equal area are ordered by their first tile
    slot. ``merge_colour``: two tile slots merge only when also the mean colours of their
    pixels in ``colours [T, h, w, 3]`` (the tiles' RGB in [0, 1]) are closer than it
    (Euclidean)."""
    k = num_slots
    first, second, pair = layout.overlap_pixels
    flat = labels.reshape(-1)
    inter = np.bincount((pair * k + flat[first]) * k + flat[second],
                        minlength=len(layout.overlaps) * k * k).reshape(-1, k, k)
    union = inter.sum(axis=2, keepdims=True) + inter.sum(axis=1, keepdims=True) - inter
    n, s, r = np.nonzero(inter > merge_iou * np.maximum(union, 1))
    tiles = np.array([(i, j) for i, j, _, _ in layout.overlaps], int).reshape(-1, 2)
    edges = np.stack([tiles[n, 0] * k + s, tiles[n, 1] * k + r], axis=1)
    if merge_colour is not None:
        if colours is None:
            raise ValueError("merge_colour needs the tiles' colours")
        mean = slot_colours(labels, colours, k)
        edges = edges[np.linalg.norm(mean[edges[:, 0]] - mean[edges[:, 1]], axis=1)
                      < merge_colour]
    roots = _components(edges, len(labels) * k)
    owner = layout.owner
    pixel = owner * k + labels[owner, layout.local[0], layout.local[1]]  # the owner's slot
    segment, area = np.unique(roots[pixel], return_inverse=True, return_counts=True)[1:]
    rank = np.empty(len(area), dtype=np.int64)
    rank[np.argsort(-area, kind="stable")] = np.arange(len(area))
    return rank[segment].reshape(pixel.shape)


def slot_colours(labels: np.ndarray, colours: np.ndarray, num_slots: int) -> np.ndarray:
    """``[T * K, 3]`` the mean colour of each tile slot's argmax pixels (``labels [T, h, w]``,
    ``colours [T, h, w, 3]``); zeros for a slot with none."""
    index = (np.arange(len(labels))[:, None, None] * num_slots + labels).ravel()
    size = len(labels) * num_slots
    total = np.stack([np.bincount(index, colours[..., c].ravel(), size) for c in range(3)],
                     axis=1)
    return total / np.maximum(np.bincount(index, minlength=size), 1)[:, None]


@torch.no_grad()
def read_tiled(model, image: torch.Tensor, max_segments: int, merge_iou: float,
               bf16: bool = False, merge_colour: float | None = None
               ) -> dict[str, torch.Tensor]:
    """Whole frames ``[B, 3, H, W]`` read tile by tile by a crop-trained ``model``: each tile
    through the whole model (phi on the crop, Slot Attention, the decoder), its masks as
    ``posterior_sigma`` reads them; ``bf16``: the model under bfloat16 autocast;
    ``merge_colour``: as in :func:`merge_tiles`.

    Returns :func:`segments`' ``masks``, ``slots`` and ``count``, and ``recon [B, 3, H, W]``
    (each pixel from its owner tile's reconstruction).
    """
    c = model.config
    (h, w), crop, k = c.image_size, c.training.train_crop, c.num_slots
    layout = tile_layout((h, w), tuple(crop), c.reading.tile_stride)
    corners = torch.from_numpy(layout.corners).long().to(image.device)
    per_pass = frames_per_pass(len(corners), image.device)
    owner, ly, lx = _pixel_maps(layout, image.device)
    parts = []
    for start in range(0, len(image), per_pass):
        chunk = image[start:start + per_pass]
        offset = corners.repeat(len(chunk), 1)
        crops = crop_frames(chunk.repeat_interleave(len(corners), dim=0), offset, crop)
        with torch.autocast(image.device.type, dtype=torch.bfloat16, enabled=bf16):
            out = model(crops, offset)
        labels = model.posterior(out, crops).argmax(dim=1)
        tile_recon = out["recon"].float().view(len(chunk), len(corners), 3, *crop)
        parts.append({**segments(labels, out["slots"], layout, k, max_segments, merge_iou,
                                 _pixels(crops), merge_colour),
                      "recon": tile_recon[:, owner, :, ly, lx].permute(2, 3, 0, 1)})
    return _joined(parts)


MaskLogits = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""Tiles' attention ``[N, K, P]`` and pixel colours ``[N, P, 3]`` -> logits ``[N, K, P]`` of
each pixel's slot (slot_repr.mask_head.MaskHead)."""

ReadTiles = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
"""Tiles ``crops [N, 3, h, w]`` at ``offset [N, 2]`` -> argmax slots ``[N, h, w]`` and slots
``[N, K, D]``."""


class TileMemo:
    """Tile readings already made, found again by the tile's place and pixels (an LRU of
    ``capacity`` tiles).

    A tile's reading (its argmax slot map and its slot vectors) depends on nothing but its
    crop and its place in the frame (learned slot initialisation, no noise at inference), so
    a tile seen before need not be read again: between consecutive frames of a BlockPush8
    episode the arm's motion changes about 43% of the 55 tiles, and the others are here. One
    memo serves one model under one reading (its keys hold neither); readings through it
    equal those without it.
    """

    def __init__(self, capacity: int = 4096):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._entries: OrderedDict[bytes, tuple[torch.Tensor, torch.Tensor]] = OrderedDict()
        self.hits = self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def read(self, crops: torch.Tensor, offset: torch.Tensor, read_tiles: ReadTiles
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """``read_tiles(crops, offset)`` (labels ``[N, h, w]``, slots ``[N, K, D]``) of the
        tiles not seen before (each distinct one once); the others from the memo."""
        pixels = crops.detach().float().cpu().numpy()
        places = offset.detach().cpu().numpy().astype(np.int64)
        keys = [places[i].tobytes() + hashlib.blake2b(pixels[i].tobytes(),
                                                      digest_size=16).digest()
                for i in range(len(crops))]
        found = {key: self._entries[key] for key in set(keys) if key in self._entries}
        first: dict[bytes, int] = {}  # each unseen tile's first position in this batch
        for i, key in enumerate(keys):
            if key not in found:
                first.setdefault(key, i)
        new = list(first)
        if new:
            labels, slots = read_tiles(crops[list(first.values())],
                                       offset[list(first.values())])
            for key, tile_labels, tile_slots in zip(new, labels.to(torch.uint8), slots.float(),
                                                    strict=True):
                found[key] = (tile_labels, tile_slots)
        self.hits += len(keys) - len(new)
        self.misses += len(new)
        for key in found:  # the newest last: the least recently used go first
            self._entries[key] = found[key]
            self._entries.move_to_end(key)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)
        return (torch.stack([found[key][0] for key in keys]).long(),
                torch.stack([found[key][1] for key in keys]))


class BackgroundTiles:
    """The tiles of a model's median frame (``background [3, H, W]``, model input: the empty
    board), read once: a tile of a frame that shows exactly the median frame's pixels at its
    place takes their reading without being read (23-26% of the tiles of a held-out
    BlockPush8 frame, 37% on BlockPush4). Exact for the reason :class:`TileMemo` is; it
    needs no earlier frame, so an independent frame gains too. One serves one model under
    one reading (the model keeps it: ``SlotAttentionAutoEncoder.background_tiles``)."""

    def __init__(self, background: torch.Tensor, layout: TileLayout, crop: tuple[int, int]):
        device = background.device
        index = torch.from_numpy(tile_positions(layout, background.shape[-1], crop)).to(device)
        self.pixels = _gathered_crops(background[None], index, crop)
        self.corners = torch.from_numpy(layout.corners).long().to(device)
        self.place = torch.full(background.shape[-2:], -1, dtype=torch.long, device=device)
        self.place[self.corners[:, 0], self.corners[:, 1]] = torch.arange(len(self.corners),
                                                                            device=device)
        self.labels: torch.Tensor | None = None
        self.slots: torch.Tensor | None = None

    def read(self, crops: torch.Tensor, offset: torch.Tensor, read_tiles: ReadTiles
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """``read_tiles(crops, offset)`` for the tiles that are not the median frame's."""
        if self.labels is None:
            labels, slots = read_tiles(self.pixels, self.corners)
            self.labels, self.slots = labels.long(), slots.float()
        place = self.place[offset[:, 0], offset[:, 1]]
        if (place < 0).any():
            raise ValueError("BackgroundTiles reads tiles at its layout's corners only")
        fresh = ~(crops == self.pixels[place]).flatten(1).all(dim=1)
        labels, slots = self.labels[place], self.slots[place]
        if fresh.any():
            new_labels, new_slots = read_tiles(crops[fresh], offset[fresh])
            labels[fresh], slots[fresh] = new_labels.long(), new_slots.float()
        return labels, slots


@torch.no_grad()
def read_fast(model, image: torch.Tensor, max_segments: int, merge_iou: float,
              posterior_sigma: float = 0.0, bf16: bool = False, memo: TileMemo | None = None,
              merge_colour: float | None = None, head: MaskLogits | None = None,
              background: BackgroundTiles | None = None) -> dict[str, torch.Tensor]:
    """The tiled reading of :func:`read_tiled` without the decoder: every tile's Slot
    Attention runs in one batch and a tile's masks are its last attention map. phi runs as
    the model was trained: for a ``crop_context`` model once on the whole frame, its
    position-wise projections (position embedding, MLP, keys, values) gathered per tile;
    otherwise on each tile's crop, zero-padded at the crop's edges as in training (running
    it once on the frame changes the features near a tile's edge, and such a model's
    binding is lost: results/slot-cpu).

    ``posterior_sigma`` > 0 sharpens the attention as the decoder's masks are sharpened
    (SlotAttentionAutoEncoder.posterior), with each slot's colour its attention-weighted mean
    colour in place of the decoder's drawing. ``bf16``: phi, the projections and the
    attention under bfloat16 autocast (on CPUs with AVX-512 BF16 or AMX, and GPUs, 2-4x
    faster). ``memo``: tiles seen before are not read again (:class:`TileMemo`; not for a
    ``crop_context`` model, whose tiles see the frame around them). ``merge_colour``: as in
    :func:`merge_tiles`. ``head``: a tile's masks are the argmax of ``head(attn, colours)``
    in place of the colour posterior (slot_repr.mask_head). ``background``: tiles that show
    the model's median frame are not read (:class:`BackgroundTiles`; not for a
    ``crop_context`` model either). Returns :func:`segments`' ``masks``, ``slots`` and
    ``count``.
    """
    c = model.config
    (h, w), crop, k = c.image_size, c.training.train_crop, c.num_slots
    if (memo is not None or background is not None) and c.training.crop_context:
        raise ValueError("a TileMemo or BackgroundTiles reads tiles by their own pixels; a "
                         "crop_context model's tiles also see the frame around them")
    layout = tile_layout((h, w), tuple(crop), c.reading.tile_stride)
    index = torch.from_numpy(tile_positions(layout, w, crop)).to(image.device)
    corners = torch.from_numpy(layout.corners).long().to(image.device)
    per_pass = frames_per_pass(len(corners), image.device)
    read_tiles = functools.partial(_read_crops, model, posterior_sigma=posterior_sigma,
                                   bf16=bf16, head=head)
    if background is not None:
        read_tiles = functools.partial(background.read, read_tiles=read_tiles)
    parts = []
    for start in range(0, len(image), per_pass):
        chunk = image[start:start + per_pass]
        if c.training.crop_context:
            with torch.autocast(image.device.type, dtype=torch.bfloat16, enabled=bf16):
                slots, attn = bind_shared(model, chunk, index)
            colours = per_tile(chunk.flatten(2).transpose(1, 2), index)
            labels = _tile_labels(attn.float(), colours, posterior_sigma, crop, head)
            pixels = colours.view(len(colours), *crop, 3)
        else:
            offset = corners.repeat(len(chunk), 1)
            crops = _gathered_crops(chunk, index, crop)
            labels, slots = (read_tiles(crops, offset) if memo is None
                             else memo.read(crops, offset, read_tiles))
            pixels = _pixels(crops)
        parts.append(segments(labels, slots, layout, k, max_segments, merge_iou, pixels,
                              merge_colour))
    return _joined(parts)


def _joined(parts: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The passes' outputs as one batch (one pass's as they are: a frame's masks are 4.7 MB,
    and copying them cost a CPU core 1-3 ms)."""
    if len(parts) == 1:
        return parts[0]
    return {key: torch.cat([part[key] for part in parts]) for key in parts[0]}


def _gathered_crops(frames: torch.Tensor, index: torch.Tensor, crop: tuple[int, int]
                    ) -> torch.Tensor:
    """The tiles ``index`` (:func:`tile_positions`) of ``frames [B, 3, H, W]`` as crops
    ``[B * T, 3, h, w]``, gathered as the pixels of the frame they are: channels-last, as phi
    reads best."""
    return per_tile(frames.flatten(2).transpose(1, 2), index).view(-1, *crop, 3).permute(
        0, 3, 1, 2)


def _read_crops(model, crops: torch.Tensor, offset: torch.Tensor, posterior_sigma: float,
                bf16: bool, head: MaskLogits | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Tiles ``crops [N, 3, h, w]`` at ``offset``: argmax slot ``[N, h, w]``, slots."""
    if bf16:  # oneDNN's bf16 convolutions on channels-last input: phi 1.3x faster on a CPU
        crops = crops.contiguous(memory_format=torch.channels_last)
    with torch.autocast(crops.device.type, dtype=torch.bfloat16, enabled=bf16):
        slots, attn = model.bind(crops, offset)
    return _tile_labels(attn.float(), crops.flatten(2).transpose(1, 2), posterior_sigma,
                        crops.shape[-2:], head), slots


def _tile_labels(attn: torch.Tensor, colours: torch.Tensor, posterior_sigma: float,
                 crop, head: MaskLogits | None = None) -> torch.Tensor:
    """Each tile pixel's slot: the attention's argmax (sharpened by the colours), or the
    ``head``'s."""
    if head is not None:
        attn = head(attn, colours)
    elif posterior_sigma > 0:
        attn = colour_posterior(attn, colours, posterior_sigma)
    return attn.max(dim=1).indices.view(-1, *crop)  # 8x argmax's speed over K here


def bind_shared(model, frames: torch.Tensor, index: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """Slot Attention on every tile ``index [T, P]`` of ``frames`` with phi and the
    position-wise projections computed once per frame: ``slots [B * T, K, D]``, ``attn``."""
    features = model.features(frames)
    x = model.encoder_mlp(model.encoder_pos(features).flatten(2).transpose(1, 2))
    keys, values = (per_tile(v, index) for v in model.slot_attention.project(x))
    return model.slot_attention.iterate(keys, values, model.slots_init(len(keys)))


def per_tile(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``[B, H * W, C]`` per position of whole frames -> ``[B * T, P, C]``, the P positions
    ``index [T, P]`` (:func:`tile_positions`) of each of a frame's T tiles, side by side."""
    b, n, channels = values.shape
    rows = (index[None] + n * torch.arange(b, device=index.device)[:, None, None]).flatten()
    return torch.index_select(values.reshape(b * n, channels), 0, rows).view(
        b * len(index), index.shape[1], channels)


def mixture_posterior(out: dict[str, torch.Tensor], image: torch.Tensor, sigma: float
                      ) -> torch.Tensor:
    """Log-responsibilities ``[N, K, H, W]`` (unnormalised) of a decoder's K slots for the
    pixels of ``image [N, 3, H, W]``: its masks (``out["masks"]``) as the prior and a Gaussian
    (std ``sigma``) of each pixel's colour around the colour each slot draws there
    (``out["slot_rgb"]``)."""
    error = (out["slot_rgb"].float() - image.float().unsqueeze(1)).pow(2).sum(dim=2)
    return out["masks"].float().clamp_min(1e-6).log() - error / (2 * sigma ** 2)


def colour_posterior(attn: torch.Tensor, colours: torch.Tensor, sigma: float) -> torch.Tensor:
    """Log-responsibilities ``[N, K, P]`` of K slots for P pixels: the attention ``attn
    [N, K, P]`` as the prior and a Gaussian (std ``sigma``) of each pixel's colour
    ``colours [N, P, 3]`` around the slot's attention-weighted mean colour."""
    weights = attn / attn.sum(dim=-1, keepdim=True).clamp_min(1e-8)
    mean = weights @ colours  # [N, K, 3]
    error = (colours[:, None] - mean[:, :, None]).pow(2).sum(dim=-1)
    return attn.clamp_min(1e-6).log() - error / (2 * sigma ** 2)


def tile_positions(layout: TileLayout, width: int, crop: tuple[int, int]) -> np.ndarray:
    """``[T, h * w]`` the flat frame index (row * width + column) of every pixel of every
    tile, in the tile's row-major order."""
    ys, xs = np.mgrid[0:crop[0], 0:crop[1]]
    rows = layout.corners[:, 0, None, None] + ys
    columns = layout.corners[:, 1, None, None] + xs
    return (rows * width + columns).reshape(len(layout.corners), -1)


def _pixel_maps(layout: TileLayout, device) -> tuple[torch.Tensor, ...]:
    """The layout's owner tile and in-tile (y, x) of every frame pixel, as tensors."""
    return tuple(torch.from_numpy(a).to(device) for a in (layout.owner, *layout.local))


def _pixels(crops: torch.Tensor) -> torch.Tensor:
    """Tiles ``[N, 3, h, w]`` as their pixels' colours ``[N, h, w, 3]``."""
    return crops.permute(0, 2, 3, 1)


def segments(labels: torch.Tensor, tile_slots: torch.Tensor, layout: TileLayout,
             num_slots: int, max_segments: int, merge_iou: float,
             colours: torch.Tensor | None = None, merge_colour: float | None = None
             ) -> dict[str, torch.Tensor]:
    """Frames' segments from their tiles' argmax slots ``labels [B * T, h, w]`` and slot
    vectors ``tile_slots [B * T, K, D]`` (T tiles a frame, in the layout's order);
    ``merge_colour`` gates the merges by the tiles' ``colours [B * T, h, w, 3]`` (model
    input, in [-1, 1]) as in :func:`merge_tiles`.

    Returns ``masks [B, S, H, W]`` (one-hot segments ordered by area, S = ``max_segments``;
    beyond it the smallest segments are one: the last), ``slots [B, S, D]`` (each segment's
    mean of its tiles' slot vectors, weighted by the pixels each gave it; zeros for padding)
    and ``count [B]`` (segments before capping).
    """
    t, k = len(layout.corners), num_slots
    device = labels.device
    labels = labels.view(-1, t, *labels.shape[-2:])
    tile_slots = tile_slots.float().view(len(labels), t * k, -1)
    owner, ly, lx = _pixel_maps(layout, device)
    h, w = owner.shape
    if merge_colour is not None:  # [0, 1] RGB, as merge_colour is measured in
        colours = ((colours.float().view(len(labels), t, *labels.shape[-2:], 3) + 1) / 2
                   ).cpu().numpy()
    frame_labels = labels.cpu().numpy()
    segment = torch.from_numpy(np.stack([
        merge_tiles(frame_labels[b], layout, k, merge_iou,
                    colours[b] if merge_colour is not None else None, merge_colour)
        for b in range(len(labels))])).to(device).view(len(labels), h * w)
    counts = segment.max(dim=1).values.cpu() + 1
    segment = segment.clamp(max=max_segments - 1)
    # one-hot by scatter: building it by comparison costs 1-4 ms a frame on a CPU core
    masks = torch.zeros(len(labels), max_segments, h * w, device=device).scatter_(
        1, segment[:, None], 1.0).view(len(labels), max_segments, h, w)
    pixel = owner * k + labels[:, owner, ly, lx]  # [B, H, W]: the tile slot each pixel shows
    weight = torch.zeros(len(labels), max_segments * t * k, device=device).scatter_add_(
        1, segment * (t * k) + pixel.view(len(labels), -1),
        torch.ones(segment.shape, device=device)).view(len(labels), max_segments, t * k)
    slots = weight @ tile_slots / weight.sum(dim=2, keepdim=True).clamp(min=1)
    return {"masks": masks, "slots": slots, "count": counts}
