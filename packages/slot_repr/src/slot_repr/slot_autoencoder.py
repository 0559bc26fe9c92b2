"""The Slot Attention autoencoder: CNN + position embedding, slots, broadcast decoder."""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from slot_repr.device import bf16_kernels
from slot_repr.localization import mask_features
from slot_repr.mask_head import MaskHead
from slot_repr.modules import (
    BroadcastDecoder,
    CNNEncoder,
    EncoderSettings,
    FeatureMLP,
    SoftPositionEmbed,
    crop_frames,
    crop_window,
    to_model_input,
)
from slot_repr.slot_attention import LearnedSlots, SampledSlots, SlotAttention
from slot_repr.tiling import (
    BackgroundTiles,
    TileMemo,
    mixture_posterior,
    read_fast,
    read_tiled,
    tile_layout,
)

REMOVED_OPTIONS: dict[str, Any] = {
    "decoder_learned_upsample": False, "position_keys": True, "foreground_weight": 0.0,
    "background_layer": False, "frame_slots": None, "subtract_background": False,
    "crop_uniform": 0.0}
"""SlotAttentionConfig options the studies of results/slot-cpu, slot-sprites-cpu and
slot-binding-cpu measured not to help, removed after commit 7c57b2c (which still builds
them), with the value every model now has. A checkpoint that saved one at that value loads;
one at another value is refused with the commit to load it with."""
REMOVED_AT = "7c57b2c"


@dataclass(frozen=True)
class SlotTraining:
    """How a Slot Attention model is trained, beyond the optimisation (TrainConfig): what
    its loss reconstructs. Defaults: whole frames and fixed slots, the paper's."""

    train_crop: tuple[int, int] | None = None
    """Train on random crops of this (h, w) of each frame instead of whole frames (None: whole
    frames, the paper's). A crop is centred near a pixel unlike the training frames' median
    (fitted without labels when training starts), its positions are those of the frame, and
    the model reads whole frames with the same slots (SlotReading: in tiles of this size).
    Each side must be a multiple of a decoder cell (image size / decoder grid). A step then
    costs a crop's pixels and small objects get a larger share of what it reconstructs."""
    crop_context: bool = False
    """With train_crop: phi sees each training crop's surroundings, running on the crop
    widened by its receptive radius on every side (kept inside the frame) of which the crop's
    part is kept; a crop's features are then the whole frame's at its pixels, so the fast
    reading runs phi once on the whole frame and reads what training saw."""
    foreground_scale: float = 0.25
    """Colour distance from the median frame (max over RGB, in [-1, 1] units) at which a pixel
    counts fully as foreground when crop centres are drawn; the weight ramps linearly up
    to it."""
    slot_noise_steps: int = 0
    """BO-QSA's training trick for learned slots: noise z * sigma * |mu| on them, sigma
    annealed from 1 to 0 over this many steps (0: off, the paper's; only with slot_init
    learned). Pair it with implicit (the straight-through last iteration) as BO-QSA does."""

    def __post_init__(self) -> None:
        if self.train_crop is not None:
            object.__setattr__(self, "train_crop", tuple(int(v) for v in self.train_crop))
        if self.crop_context and self.train_crop is None:
            raise ValueError("crop_context needs train_crop")
        if self.foreground_scale <= 0:
            raise ValueError(f"foreground_scale must be > 0, got {self.foreground_scale}")
        if self.slot_noise_steps < 0:
            raise ValueError(f"slot_noise_steps must be >= 0, got {self.slot_noise_steps}")


@dataclass(frozen=True)
class SlotReading:
    """How a trained model reads whole frames (masks, slots, probe inputs): settings of the
    reading, not of the weights (tools/set_inference.py changes them on a checkpoint)."""

    inference: Literal["whole", "tiled", "fast", "fast-head"] = "whole"
    """whole: one pass over the frame (the paper's). tiled: needs train_crop; the model runs
    on crops of its training size at half-crop strides and the slots of overlapping crops
    that agree are merged into segments (slot_repr.tiling): a crop-trained model binds the
    blocks there and not on a whole frame at once (results/slot-cpu). fast: the tiled reading
    with all tiles' Slot Attention in one batch and each tile's last attention map (sharpened
    by the mixture posterior of the colours, posterior_sigma) as its masks: no decoder; with
    crop_context phi also runs once on the whole frame (slot_repr.tiling.read_fast).
    fast-head: fast with each tile's masks from a mask head trained on the model's own tiled
    reading (slot_repr.mask_head, tools/train_mask_head.py; its weights are the model's)."""
    posterior_sigma: float = 0.0
    """0, the decoder's masks (the paper's); > 0, the mixture's posterior, each pixel's
    responsibility of slot k given the colour observed there, proportional to mask_k times a
    Gaussian likelihood of std posterior_sigma (in [-1, 1] units) of the pixel under slot k's
    drawn colour. The decoder's masks are the mixture's prior and blur edges at a stride-2
    decoder; the colour each slot draws sharpens them. 0.2 (about the likelihood scales of
    MONet-style models) was the best of 0.1-0.4 on training frames of BlockPush4
    (results/slot-cpu)."""
    tile_segments: int = 64
    """With inference tiled or fast: segments a frame is padded to (or capped at: the
    smallest beyond it become one), the K of the masks and probe inputs."""
    tile_merge_iou: float = 0.5
    """With inference tiled or fast: two slots of overlapping tiles are one segment when their
    argmax regions on the overlap have an IoU above this."""
    tile_merge_colour: float | None = None
    """With inference tiled or fast: two slots of overlapping tiles merge only when also the
    mean colours of their pixels in their tiles are closer than this (Euclidean, RGB in
    [0, 1]); None: at any colours. Merging at IoU alone is transitive and chains a slot
    holding a block and some table into the table's segment: on BlockPush8 frames 0.15
    lowers the blocks no segment is mostly on from 11% to 7% (results/in-progress/token-set)."""
    tile_stride: int | None = None
    """With inference tiled or fast: pixels between neighbouring tiles (None: half the crop;
    larger: fewer tiles, narrower overlaps to merge on)."""
    read_bf16: bool = False
    """With inference tiled or fast: the model under bfloat16 autocast where the device has
    bf16 kernels (about twice as fast on CPUs with AVX-512 BF16 or AMX, and on GPUs; on
    BlockPush8 the tiled reading's binding was unchanged, results/slot-cpu); float32 elsewhere
    (slot_repr.device.bf16_kernels: PyTorch's fallback kernels are 45x slower)."""

    def __post_init__(self) -> None:
        if self.inference not in ("whole", *TILE_READINGS):
            raise ValueError(f"inference must be whole, tiled, fast or fast-head, got "
                             f"{self.inference!r}")
        if self.posterior_sigma < 0:
            raise ValueError(f"posterior_sigma must be >= 0, got {self.posterior_sigma}")
        if self.tile_segments < 1 or not 0.0 <= self.tile_merge_iou < 1.0:
            raise ValueError(f"tile_segments must be >= 1 and tile_merge_iou in [0, 1), got "
                             f"{self.tile_segments} and {self.tile_merge_iou}")
        if self.tile_merge_colour is not None and self.tile_merge_colour <= 0:
            raise ValueError(f"tile_merge_colour must be > 0 (or None: no colour gate), got "
                             f"{self.tile_merge_colour}")


FAST_READINGS = ("fast", "fast-head")
"""Readings without the decoder (slot_repr.tiling.read_fast)."""
TILE_READINGS = ("tiled", *FAST_READINGS)
"""Readings of a crop-trained model's tiles, into a frame's segments."""

READING_FIELDS = tuple(f.name for f in dataclasses.fields(SlotReading))
"""The names of the reading settings (SlotReading), which decide how whole frames are read,
not the weights."""


@dataclass(frozen=True)
class SlotAttentionConfig(EncoderSettings):
    """A Slot Attention autoencoder: the model (defaults: the paper's, at 64x128), how it is
    trained (its training settings) and how it reads whole frames (its reading settings)."""

    num_slots: int = 7
    """K: the number of objects + 1 (7 / 11 / 11 for 1 / 4 / 8 blocks in the paper)."""
    slot_dim: int = 64
    """D: the width of a slot."""
    iters: int = 3
    """Attention iterations."""
    mlp_hidden: int = 128
    """Hidden width of the slots' residual MLP."""
    decoder_grid: tuple[int, int] = (8, 16)
    """Size the slots are broadcast to; doubled up to the image size."""
    decoder_channels: int = 64
    """Channels of the decoder's convolutions."""
    decoder_stride: int = 1
    """Decode at 1/stride of the image size, then upsample bilinearly (cheaper on CPUs)."""
    implicit: bool = False
    """Implicit differentiation through the last iteration (Chang et al. 2022)."""
    slot_init: Literal["learned", "sampled"] = "learned"
    """learned: K learnable fixed vectors (the paper's change); sampled: K draws from one
    learned Gaussian at every call (the original Slot Attention's)."""
    training: SlotTraining = dataclasses.field(default_factory=SlotTraining)
    """What the loss reconstructs: crops, their context, the slots' noise."""
    reading: SlotReading = dataclasses.field(default_factory=SlotReading)
    """How whole frames are read."""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "decoder_grid", tuple(int(v) for v in self.decoder_grid))
        crop, read = self.training.train_crop, self.reading
        if crop is not None:
            cell = self.image_size[0] // self.decoder_grid[0]
            if len(crop) != 2 or not all(cell <= c <= full and c % cell == 0
                                         for c, full in zip(crop, self.image_size, strict=True)):
                raise ValueError(f"train_crop must be (h, w) within image_size "
                                 f"{self.image_size} and multiples of the decoder cell "
                                 f"({cell} px), got {crop}")
        if read.inference != "whole" and crop is None:
            raise ValueError(f"inference {read.inference} reads tiles of the training crop: it "
                             f"needs train_crop")
        if read.tile_stride is not None and crop is not None and not (
                1 <= read.tile_stride < min(crop)):
            raise ValueError(f"tile_stride must be in 1..{min(crop) - 1} (tiles must overlap "
                             f"to be merged), got {read.tile_stride}")
        if self.slot_init not in ("learned", "sampled"):
            raise ValueError(f"slot_init must be learned or sampled, got {self.slot_init!r}")
        if self.training.slot_noise_steps and self.slot_init != "learned":
            raise ValueError(f"slot_noise_steps needs slot_init learned, got "
                             f"{self.slot_init!r}")
        for name in ("num_slots", "slot_dim", "iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    def with_reading(self, **reading: Any) -> SlotAttentionConfig:
        """This config with the ``reading`` settings (names of :data:`READING_FIELDS`)
        replaced."""
        unknown = sorted(set(reading) - set(READING_FIELDS))
        if unknown:
            raise ValueError(f"reading settings must be among {list(READING_FIELDS)}, got "
                             f"{unknown}")
        return dataclasses.replace(self, reading=dataclasses.replace(self.reading, **reading))

    @classmethod
    def of(cls, **options: Any) -> SlotAttentionConfig:
        """A config from options of any of its parts by name, e.g. ``of(num_slots=8,
        train_crop=(32, 32), inference="tiled")``: the short form of nesting them."""
        return cls.from_dict(options)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> SlotAttentionConfig:
        """The config a checkpoint saved (:meth:`to_dict`), or a flat one of the code before
        the split (every option at the top level; removed options only at
        :data:`REMOVED_OPTIONS`' values)."""
        values = dict(values)
        for name, kept in REMOVED_OPTIONS.items():
            value = values.pop(name, kept)
            if _plain(value) != _plain(kept):
                raise ValueError(f"{name}={value!r} is a removed option (measured not to "
                                 f"help); the code of commit {REMOVED_AT} builds and loads it "
                                 f"(git checkout {REMOVED_AT})")
        nested = {"training": SlotTraining, "reading": SlotReading}
        parts: dict[str, dict[str, Any]] = {name: dict(values.pop(name, None) or {})
                                            for name in nested}
        for name, part in nested.items():
            for f in dataclasses.fields(part):
                if f.name in values:  # the flat layout
                    parts[name][f.name] = values.pop(f.name)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        for name, part in nested.items():
            unknown += sorted(set(parts[name]) - {f.name for f in dataclasses.fields(part)})
        if unknown:
            raise ValueError(f"unknown slot config fields {unknown}")
        return cls(**{k: _tuples(v) for k, v in values.items()},
                   **{name: part(**{k: _tuples(v) for k, v in parts[name].items()})
                      for name, part in nested.items()})

    def flat_dict(self) -> dict[str, Any]:
        """Every option at one level, the removed ones at their values: the layout of the
        configs before the split, which content-addressed caches hashed."""
        flat = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in ("training", "reading")}
        return {**flat, **dataclasses.asdict(self.training), **dataclasses.asdict(self.reading),
                **REMOVED_OPTIONS}


def _tuples(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


class SlotAttentionAutoEncoder(nn.Module):
    """Decomposes a frame into K slots, each decoded to RGB and a mask logit.

    Input ``[B, 3, H, W]`` in [-1, 1]. The masks are a softmax over slots and the
    reconstruction is the mask-weighted sum of the slots' RGB; the loss is its MSE (of random
    crops with ``config.training.train_crop``).
    """

    read_background_tiles = True
    """Whether the fast reading takes the median frame's tiles from :meth:`background_tiles`
    (the same values; False reads every tile, as benchmarks compare)."""

    def __init__(self, config: SlotAttentionConfig):
        super().__init__()
        self.config = c = config
        self.encoder = CNNEncoder.from_settings(c)
        self.encoder_pos = SoftPositionEmbed(c.channels)
        self.encoder_mlp = FeatureMLP(c.channels, c.channels)
        self.slots_init = LearnedSlots(c.num_slots, c.slot_dim, c.training.slot_noise_steps) \
            if c.slot_init == "learned" else SampledSlots(c.num_slots, c.slot_dim)
        self.slot_attention = SlotAttention(c.channels, c.slot_dim, c.iters, c.mlp_hidden,
                                            implicit=c.implicit)
        self.decoder = BroadcastDecoder(c.slot_dim, c.image_size, c.decoder_grid,
                                        c.decoder_channels, out_channels=4,
                                        output_stride=c.decoder_stride)
        if self.uses_background:  # the median frame, in model input units; saved with it
            self.register_buffer("background", torch.zeros(3, *c.image_size))
        if c.reading.inference == "fast-head":  # trained by tools/train_mask_head.py
            self.mask_head = MaskHead()

    @property
    def uses_background(self) -> bool:
        """Whether the model needs the median frame (where crops are centred)."""
        return self.config.training.train_crop is not None

    @torch.no_grad()
    def fit_background(self, frames: np.ndarray, max_frames: int = 2000) -> None:
        """Set the median frame from uint8 frames ``[N, H, W, 3]`` (evenly spaced subset)."""
        if not self.uses_background:
            return
        idx = np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int)
        median = torch.from_numpy(np.median(frames[idx], axis=0).astype(np.uint8))
        self.background.copy_(to_model_input(median[None])[0])

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """phi(I): the CNN map before the position embedding, ``[B, C, H, W]``."""
        return self.encoder(image)

    @property
    def receptive_radius(self) -> int:
        """Pixels on each side of a pixel that phi's value there depends on."""
        return self.config.encoder_layers * (self.config.encoder_kernel // 2)

    def context_features(self, frames: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        """phi of the ``train_crop`` crops at ``offset`` of whole ``frames``, as the whole
        frame's phi has them: phi runs on each crop widened by :attr:`receptive_radius` on
        every side, shifted to stay inside the frame (where it meets the frame's edge, the
        padding is the whole frame's too), and the crop's part is kept."""
        crop = torch.tensor(self.config.training.train_crop, device=offset.device)
        frame = torch.tensor(frames.shape[-2:], device=offset.device)
        size = torch.minimum(crop + 2 * self.receptive_radius, frame)
        corner = torch.minimum((offset - self.receptive_radius).clamp(min=0), frame - size)
        windows = crop_frames(frames, corner, tuple(size.tolist()))
        return crop_frames(self.features(windows), offset - corner,
                           self.config.training.train_crop)

    def forward(self, image: torch.Tensor, offset: torch.Tensor | None = None,
                features: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Returns ``recon [B, 3, H, W]``, ``masks [B, K, H, W]``, ``slot_rgb
        [B, K, 3, H, W]``, ``slots [B, K, D]`` and ``attn [B, K, H*W]``.

        ``image`` is whole frames, or with ``offset`` ``[B, 2]`` (top-left pixel of each
        crop in its frame) crops of ``config.training.train_crop``; ``features``: their phi
        map when computed already (:meth:`context_features`)."""
        b, _, h, w = image.shape
        c = self.config
        expected = c.image_size if offset is None else c.training.train_crop
        if (h, w) != expected:
            raise ValueError(f"expected images of {expected}, got {(h, w)}")
        slots, attn = self.bind(image, offset, features)
        return {**self.decode(slots, offset, (h, w)), "slots": slots, "attn": attn}

    def bind(self, image: torch.Tensor, offset: torch.Tensor | None = None,
             features: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Slot Attention on a frame (or crop at ``offset``): ``slots [B, K, D]`` and the
        last iteration's ``attn [B, K, H*W]``."""
        b, _, h, w = image.shape
        if features is None:
            features = self.features(image)
        window = None if offset is None else crop_window(offset, (h, w), self.config.image_size)
        x = self.encoder_pos(features, window).flatten(2).transpose(1, 2)  # [B, N, C]
        return self.slot_attention(self.encoder_mlp(x), self.slots_init(b))

    def decode(self, slots: torch.Tensor, offset: torch.Tensor | None = None,
               size: tuple[int, int] | None = None) -> dict[str, torch.Tensor]:
        """Slots ``[B, K, D]`` to ``recon``, ``masks`` and ``slot_rgb`` of whole frames, or
        of crops of ``size`` at ``offset`` (any slots: e.g. a whole frame's, drawn on a crop
        of it)."""
        b, k = slots.shape[:2]
        h, w = self.config.image_size if size is None else size
        decoded = self.decoder(slots.reshape(b * k, -1),
                               None if offset is None else offset.repeat_interleave(k, dim=0),
                               (h, w)).reshape(b, k, 4, h, w)
        slot_rgb, logits = decoded[:, :, :3], decoded[:, :, 3]
        masks = logits.softmax(dim=1)
        recon = (masks.unsqueeze(2) * slot_rgb).sum(dim=1)
        return {"recon": recon, "masks": masks, "slot_rgb": slot_rgb}

    def read(self, image: torch.Tensor, memo: TileMemo | None = None
             ) -> dict[str, torch.Tensor]:
        """What a whole frame holds, as ``config.reading`` reads it: ``masks [B, S, H, W]``
        (S = K; tiled and fast: ``tile_segments`` one-hot segments), ``slots [B, S, D]`` and
        ``recon`` (not fast, which runs no decoder). ``memo``: with inference fast, tiles
        seen before are not read again (:class:`~slot_repr.tiling.TileMemo`)."""
        r = self.config.reading
        bf16 = r.read_bf16 and bf16_kernels(image.device)
        if r.inference == "tiled":
            return read_tiled(self, image, r.tile_segments, r.tile_merge_iou, bf16,
                              r.tile_merge_colour)
        if r.inference in FAST_READINGS:
            head = None if r.inference == "fast" else self.mask_head
            return read_fast(self, image, r.tile_segments, r.tile_merge_iou,
                             r.posterior_sigma, bf16, memo, r.tile_merge_colour, head,
                             self.background_tiles(image.device))
        out = self(image)
        return {**out, "masks": self.posterior(out, image)}

    def background_tiles(self, device: torch.device) -> BackgroundTiles | None:
        """The fast reading's :class:`~slot_repr.tiling.BackgroundTiles` of this model's median
        frame under its reading, made again whenever the reading, the device or any weight
        or buffer changed (their storage or version counter); None in training mode (slot
        noise), for a ``crop_context`` model, without a median frame and without
        :attr:`read_background_tiles`."""
        c = self.config
        if (self.training or not self.uses_background or c.training.crop_context
                or not self.read_background_tiles):
            return None
        key = (c.reading, str(device), tuple((t.data_ptr(), t._version) for t in
                                             itertools.chain(self.parameters(), self.buffers())))
        if getattr(self, "_background_key", None) != key:
            layout = tile_layout(tuple(c.image_size), tuple(c.training.train_crop),
                                 c.reading.tile_stride)
            self._background_tiles = BackgroundTiles(self.background.to(device), layout,
                                                     tuple(c.training.train_crop))
            self._background_key = key
        return self._background_tiles

    def posterior(self, out: dict[str, torch.Tensor], image: torch.Tensor) -> torch.Tensor:
        """The masks of ``out`` (this model's output on ``image``, frames or crops) as
        ``config.reading.posterior_sigma`` reads them: the decoder's, or the mixture's
        responsibilities given the observed colours."""
        sigma = self.config.reading.posterior_sigma
        if sigma <= 0:
            return out["masks"]
        return mixture_posterior(out, image, sigma).softmax(dim=1)

    def masks(self, image: torch.Tensor) -> torch.Tensor:
        """The masks of :meth:`read`, summing to 1 over the first axis."""
        return self.read(image)["masks"]

    def probe_inputs(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """``centres [B, S, 2]`` (mask centres of mass, the paper's probe input) and
        ``slot_set [B, S, 6 + 3 + D]`` (mask moments, mean colour, slot vector) of the
        object masks of :meth:`read`."""
        out = self.read(image)
        slot_set = torch.cat([mask_features(out["masks"], image), out["slots"].float()], dim=-1)
        return {"centres": slot_set[..., 1:3], "slot_set": slot_set}

    def loss(self, image: torch.Tensor, generator: torch.Generator | None = None
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reconstruction MSE of whole frames, or in training mode with ``train_crop`` of
        random crops drawn with ``generator``; the outputs carry what was reconstructed
        (``input``, and ``offset`` for crops)."""
        t = self.config.training
        offset = features = None
        if self.training and t.train_crop is not None:
            offset = self.crop_offsets(image, generator)
            if t.crop_context:
                features = self.context_features(image, offset)
            image = crop_frames(image, offset, t.train_crop)
        out = {**self(image, offset, features), "input": image, "offset": offset}
        return F.mse_loss(out["recon"], image), out

    def _foreground(self, image: torch.Tensor) -> torch.Tensor:
        """``[B, 1, H, W]`` in [0, 1]: how unlike the median frame each pixel is."""
        distance = (image - self.background.expand_as(image)).abs().amax(dim=1, keepdim=True)
        return (distance / self.config.training.foreground_scale).clamp(max=1.0)

    def crop_offsets(self, image: torch.Tensor, generator: torch.Generator | None
                      ) -> torch.Tensor:
        """``[B, 2]`` top-left corners of crops centred near a pixel drawn from each frame's
        foreground (uniformly where a frame has none), on the decoder's cell lattice."""
        b, _, h, w = image.shape
        weight = self._foreground(image).flatten(1)
        weight = weight / weight.sum(dim=1, keepdim=True).clamp(min=1e-12)
        pixel = torch.multinomial(weight + 1e-6, 1, generator=generator)[:, 0]
        centre = torch.stack([pixel // w, pixel % w], dim=1)
        cell = self.decoder.cell
        size = torch.tensor(self.config.training.train_crop, device=image.device)
        last = torch.tensor([h, w], device=image.device) - size  # the last top-left that fits
        top_left = (centre - size // 2 + cell // 2) // cell * cell  # the nearest lattice point
        return torch.minimum(top_left.clamp(min=0), last)


def with_reading(model: SlotAttentionAutoEncoder, reading: dict[str, Any]
                 ) -> SlotAttentionAutoEncoder:
    """A copy of ``model`` (same weights, same mode) that reads whole frames with the
    ``reading`` settings (names of :data:`READING_FIELDS`) in place of its own."""
    if not isinstance(model, SlotAttentionAutoEncoder):
        raise TypeError(f"reading settings apply to a Slot Attention model, got "
                        f"{type(model).__name__}")
    read = SlotAttentionAutoEncoder(model.config.with_reading(**reading))
    state = model.state_dict()
    if not hasattr(model, "mask_head") and hasattr(read, "mask_head"):
        raise ValueError("inference fast-head needs the model's trained mask head: "
                         "make one with tools/train_mask_head.py")
    if not hasattr(read, "mask_head"):  # a reading without the head drops its weights
        state = {k: v for k, v in state.items() if not k.startswith("mask_head.")}
    read.load_state_dict(state)
    param = next(model.parameters())
    return read.to(param.device).train(model.training).requires_grad_(param.requires_grad)
