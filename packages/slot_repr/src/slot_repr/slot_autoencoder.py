"""The Slot Attention autoencoder: CNN + position embedding, slots, broadcast decoder."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from slot_repr.device import bf16_kernels
from slot_repr.localization import mask_features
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
from slot_repr.tiling import read_fast, read_tiled

READING_FIELDS = ("inference", "posterior_sigma", "tile_segments", "tile_merge_iou",
                  "tile_stride", "read_bf16")
"""The SlotAttentionConfig fields that decide how whole frames are read, not the weights."""


@dataclass(frozen=True)
class SlotAttentionConfig(EncoderSettings):
    """Slot Attention autoencoder sizes (defaults: the paper's, at 64x128)."""

    num_slots: int = 7
    """K: the number of objects + 1 (7 / 11 / 11 for 1 / 4 / 8 blocks in the paper)."""
    slot_dim: int = 64
    iters: int = 3
    mlp_hidden: int = 128
    decoder_grid: tuple[int, int] = (8, 16)
    """Size the slots are broadcast to; doubled up to the image size."""
    decoder_channels: int = 64
    decoder_stride: int = 1
    """Decode at 1/stride of the image size, then upsample bilinearly (cheaper on CPUs)."""
    decoder_learned_upsample: bool = False
    """With decoder_stride > 1: upsample the decoder's features instead of its output and
    make the output with two 3x3 convs at full resolution, so mask edges are not limited to
    the decoded cells (on 32x32 sprites a stride-2 bilinear output caps FG-ARI near 0.93
    even with perfect slots); 1.25x the cost of a stride-2 step there."""
    implicit: bool = False
    """Implicit differentiation through the last iteration (Chang et al. 2022)."""
    slot_init: Literal["learned", "sampled"] = "learned"
    """learned: K learnable fixed vectors (the paper's change); sampled: K draws from one
    learned Gaussian at every call (the original Slot Attention's)."""
    slot_noise_steps: int = 0
    """BO-QSA's training trick for learned slots: noise z * sigma * |mu| on them, sigma
    annealed from 1 to 0 over this many steps (0: off, the paper's; only with slot_init
    learned). Pair it with implicit (the straight-through last iteration) as BO-QSA does."""
    position_keys: bool = True
    """Keys see the position embedding (the official). False: the slots attend by appearance
    alone and the values still carry position, so each slot learns where its object is; meant
    to keep learned fixed slots from settling on fixed regions of the board (on the CPU runs
    of results/slot-binding-cpu it did not make them bind the blocks)."""
    foreground_weight: float = 0.0
    """Extra reconstruction weight of the pixels that differ from the training frames' median
    (0: plain MSE, the paper's). The blocks are ~1% of a frame, so plain MSE barely counts
    them. The median is fitted when training starts (fit_background)."""
    foreground_scale: float = 0.25
    """Colour distance from the median (max over RGB, in [-1, 1] units) at which a pixel gets
    the full foreground_weight; the weight ramps linearly up to it."""
    train_crop: tuple[int, int] | None = None
    """Train on random crops of this (h, w) of each frame instead of whole frames (None: whole
    frames, the paper's). A crop is centred near a pixel drawn with the foreground weight's
    ramp (pixels unlike the median frame), its positions are those of the frame, and the model
    runs on whole frames at test time with the same slots. Each side must be a multiple of a
    decoder cell (image size / decoder grid). Makes a step cost a crop's pixels and gives
    small objects a larger share of what each step reconstructs."""
    background_layer: bool = False
    """Composite the slots over the median frame: one more component of the mixture with the
    median's colours and a learned constant logit, after the K slots in the masks. The static
    board and floor then need no slot, and slots trained on crops need not learn to span a
    whole frame's background."""
    frame_slots: int | None = None
    """With train_crop and slot_init sampled: the number of slots on whole frames, which hold
    more objects than a crop (None: num_slots). Sampled slots are exchangeable, so the count
    may differ from training's; learned fixed slots cannot."""
    subtract_background: bool = False
    """Background subtraction: the encoder sees the frame minus the training frames' median
    (fitted without labels) and the slots draw that difference, added back to the median for
    the reconstruction. The static board and floor become a plain zero background, as in
    the sprite datasets where Slot Attention binds, and the loss counts only what moves
    (blocks, rod, arm) without hand-set weights."""
    crop_uniform: float = 0.0
    """Share of the crops placed uniformly at random instead of near the foreground, so that
    every part of the frame (e.g. the floor beside the board) is seen in training; parts
    never seen make out-of-distribution slots on whole frames."""
    crop_context: bool = False
    """With train_crop: phi sees each training crop's surroundings, running on the crop
    widened by its receptive radius on every side (kept inside the frame) of which the crop's
    part is kept; a crop's features are then the whole frame's at its pixels, so inference
    fast runs phi once on the whole frame and reads what training saw."""
    inference: Literal["whole", "tiled", "fast"] = "whole"
    """How masks and probe inputs of whole frames are read (training is unaffected). whole:
    one pass over the frame (the paper's). tiled: needs train_crop; the model runs on crops
    of its training size at half-crop strides and the slots of overlapping crops that agree
    are merged into segments (slot_repr.tiling): a crop-trained model binds the blocks
    there and not on a whole frame at once (results/slot-cpu). fast: the tiled reading with
    all tiles' Slot Attention in one batch and each tile's last attention map (sharpened by
    the mixture posterior of the colours, posterior_sigma) as its masks: no decoder; with
    crop_context phi also runs once on the whole frame (slot_repr.tiling.read_fast)."""
    read_bf16: bool = False
    """With inference tiled or fast: the model under bfloat16 autocast where the device has
    bf16 kernels (about twice as fast on CPUs with AVX-512 BF16 or AMX, and on GPUs; on
    BlockPush8 the tiled reading's binding was unchanged, results/slot-cpu); float32 elsewhere
    (slot_repr.device.bf16_kernels: PyTorch's fallback kernels are 45x slower)."""
    posterior_sigma: float = 0.0
    """How masks are read (training is unaffected): 0, the decoder's masks (the paper's);
    > 0, the mixture's posterior, each pixel's responsibility of slot k given the colour
    observed there, proportional to mask_k times a Gaussian likelihood of std posterior_sigma
    (in [-1, 1] units) of the pixel under slot k's drawn colour. The decoder's masks are the
    mixture's prior and blur edges at a stride-2 decoder; the colour each slot draws sharpens
    them. 0.2 (about the likelihood scales of MONet-style models) was the best of 0.1-0.4 on
    training frames of BlockPush4 (results/slot-cpu)."""
    tile_segments: int = 64
    """With inference tiled: segments a frame is padded to (or capped at: the smallest
    beyond it become one), the K of the masks and probe inputs."""
    tile_merge_iou: float = 0.5
    """With inference tiled: two slots of overlapping tiles are one segment when their
    argmax regions on the overlap have an IoU above this."""
    tile_stride: int | None = None
    """With inference tiled or fast: pixels between neighbouring tiles (None: half the crop;
    larger: fewer tiles, narrower overlaps to merge on)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "decoder_grid", tuple(int(v) for v in self.decoder_grid))
        if self.train_crop is not None:
            crop = tuple(int(v) for v in self.train_crop)
            cell = self.image_size[0] // self.decoder_grid[0]
            if len(crop) != 2 or not all(cell <= c <= full and c % cell == 0
                                         for c, full in zip(crop, self.image_size, strict=True)):
                raise ValueError(f"train_crop must be (h, w) within image_size "
                                 f"{self.image_size} and multiples of the decoder cell "
                                 f"({cell} px), got {self.train_crop}")
            object.__setattr__(self, "train_crop", crop)
        if self.frame_slots is not None and (self.frame_slots < 1 or self.train_crop is None
                                             or self.slot_init != "sampled"):
            raise ValueError(f"frame_slots must be >= 1 and needs train_crop and slot_init "
                             f"sampled, got {self.frame_slots} with train_crop "
                             f"{self.train_crop} and {self.slot_init!r}")
        if self.inference not in ("whole", "tiled", "fast") or (
                self.inference != "whole" and self.train_crop is None):
            raise ValueError(f"inference must be whole, tiled or fast (tiled and fast need "
                             f"train_crop), got {self.inference!r} with train_crop "
                             f"{self.train_crop}")
        if self.tile_stride is not None and self.train_crop is not None and not (
                1 <= self.tile_stride < min(self.train_crop)):
            raise ValueError(f"tile_stride must be in 1..{min(self.train_crop) - 1} (tiles "
                             f"must overlap to be merged), got {self.tile_stride}")
        if self.crop_context and self.train_crop is None:
            raise ValueError("crop_context needs train_crop")
        if self.posterior_sigma < 0:
            raise ValueError(f"posterior_sigma must be >= 0, got {self.posterior_sigma}")
        if self.tile_segments < 1 or not 0.0 <= self.tile_merge_iou < 1.0:
            raise ValueError(f"tile_segments must be >= 1 and tile_merge_iou in [0, 1), got "
                             f"{self.tile_segments} and {self.tile_merge_iou}")
        if self.subtract_background and self.background_layer:
            raise ValueError("subtract_background and background_layer are two ways to draw "
                             "the median frame: choose one")
        if not 0.0 <= self.crop_uniform <= 1.0:
            raise ValueError(f"crop_uniform must be in [0, 1], got {self.crop_uniform}")
        if self.slot_init not in ("learned", "sampled"):
            raise ValueError(f"slot_init must be learned or sampled, got {self.slot_init!r}")
        if self.slot_noise_steps < 0 or (self.slot_noise_steps and self.slot_init != "learned"):
            raise ValueError(f"slot_noise_steps must be >= 0 and needs slot_init learned, got "
                             f"{self.slot_noise_steps} with {self.slot_init!r}")
        for name in ("num_slots", "slot_dim", "iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.foreground_weight < 0 or self.foreground_scale <= 0:
            raise ValueError(f"foreground_weight must be >= 0 and foreground_scale > 0, got "
                             f"{self.foreground_weight} and {self.foreground_scale}")


class SlotAttentionAutoEncoder(nn.Module):
    """Decomposes a frame into K slots, each decoded to RGB and a mask logit.

    Input ``[B, 3, H, W]`` in [-1, 1]. The masks are a softmax over slots and the
    reconstruction is the mask-weighted sum of the slots' RGB; the loss is its MSE, with
    foreground pixels weighted up when ``config.foreground_weight`` > 0.
    """

    def __init__(self, config: SlotAttentionConfig):
        super().__init__()
        self.config = c = config
        self.encoder = CNNEncoder.from_settings(c)
        self.encoder_pos = SoftPositionEmbed(c.channels)
        self.encoder_mlp = FeatureMLP(c.channels, c.channels)
        self.slots_init = LearnedSlots(c.num_slots, c.slot_dim, c.slot_noise_steps) \
            if c.slot_init == "learned" else SampledSlots(c.num_slots, c.slot_dim)
        self.slot_attention = SlotAttention(c.channels, c.slot_dim, c.iters, c.mlp_hidden,
                                            implicit=c.implicit)
        self.decoder = BroadcastDecoder(c.slot_dim, c.image_size, c.decoder_grid,
                                        c.decoder_channels, out_channels=4,
                                        output_stride=c.decoder_stride,
                                        learned_upsample=c.decoder_learned_upsample)
        if self.uses_background:  # the median frame, in model input units; saved with it
            self.register_buffer("background", torch.zeros(3, *c.image_size))
        if c.background_layer:
            self.background_logit = nn.Parameter(torch.zeros(()))

    @property
    def uses_background(self) -> bool:
        """Whether the model needs the median frame (foreground weights, crop centres, the
        background layer, background subtraction)."""
        c = self.config
        return (c.foreground_weight > 0 or c.train_crop is not None or c.background_layer
                or c.subtract_background)

    @torch.no_grad()
    def fit_background(self, frames: np.ndarray, max_frames: int = 2000) -> None:
        """Set the median frame from uint8 frames ``[N, H, W, 3]`` (evenly spaced subset)."""
        if not self.uses_background:
            return
        idx = np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).astype(int)
        median = torch.from_numpy(np.median(frames[idx], axis=0).astype(np.uint8))
        self.background.copy_(to_model_input(median[None])[0])

    def features(self, image: torch.Tensor, offset: torch.Tensor | None = None) -> torch.Tensor:
        """phi(I): the CNN map before the position embedding, ``[B, C, H, W]`` (of crops at
        ``offset``, which matters only with ``subtract_background``)."""
        if self.config.subtract_background:
            image = image - self._background_like(image, offset)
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
        crop = torch.tensor(self.config.train_crop, device=offset.device)
        frame = torch.tensor(frames.shape[-2:], device=offset.device)
        size = torch.minimum(crop + 2 * self.receptive_radius, frame)
        corner = torch.minimum((offset - self.receptive_radius).clamp(min=0), frame - size)
        windows = crop_frames(frames, corner, tuple(size.tolist()))
        return crop_frames(self.features(windows, corner), offset - corner,
                           self.config.train_crop)

    def _background_like(self, image: torch.Tensor, offset: torch.Tensor | None) -> torch.Tensor:
        """The median frame for each of ``image``'s frames (or crops at ``offset``)."""
        background = self.background.expand(len(image), -1, -1, -1).to(image.dtype)
        return background if offset is None else crop_frames(background, offset,
                                                             tuple(image.shape[-2:]))

    def forward(self, image: torch.Tensor, offset: torch.Tensor | None = None,
                features: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Returns ``recon [B, 3, H, W]``, ``masks [B, K, H, W]``, ``slot_rgb
        [B, K, 3, H, W]``, ``slots [B, K, D]`` and ``attn [B, K, H*W]``; with
        ``background_layer`` masks and slot_rgb have K + 1 entries, the median frame's last.

        ``image`` is whole frames, or with ``offset`` ``[B, 2]`` (top-left pixel of each
        crop in its frame) crops of ``config.train_crop``; ``features``: their phi map when
        computed already (:meth:`context_features`)."""
        b, _, h, w = image.shape
        c = self.config
        expected = c.image_size if offset is None else c.train_crop
        if (h, w) != expected:
            raise ValueError(f"expected images of {expected}, got {(h, w)}")
        slots, attn = self.bind(image, offset, features)
        return {**self.decode(slots, offset, (h, w)), "slots": slots, "attn": attn}

    def bind(self, image: torch.Tensor, offset: torch.Tensor | None = None,
             features: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Slot Attention on a frame (or crop at ``offset``): ``slots [B, K, D]`` and the
        last iteration's ``attn [B, K, H*W]``."""
        b, _, h, w = image.shape
        c = self.config
        if features is None:
            features = self.features(image, offset)
        window = None if offset is None else crop_window(offset, (h, w), c.image_size)
        x = self.encoder_pos(features, window).flatten(2).transpose(1, 2)  # [B, N, C]
        keys = None if c.position_keys else self.encoder_mlp(features.flatten(2).transpose(1, 2))
        if c.frame_slots is not None and offset is None:  # whole frames: more objects
            init = self.slots_init(b, c.frame_slots)
        else:
            init = self.slots_init(b)
        return self.slot_attention(self.encoder_mlp(x), init, keys)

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
        if self.config.background_layer or self.config.subtract_background:
            background = self._background_like(slot_rgb[:, 0], offset)
        if self.config.background_layer:
            slot_rgb = torch.cat([slot_rgb, background[:, None]], dim=1)
            logits = torch.cat([logits, self.background_logit.to(logits.dtype).expand(
                b, 1, h, w)], dim=1)
        masks = logits.softmax(dim=1)
        recon = (masks.unsqueeze(2) * slot_rgb).sum(dim=1)
        if self.config.subtract_background:  # the slots drew the difference from the median
            recon = recon + background
        return {"recon": recon, "masks": masks, "slot_rgb": slot_rgb}

    def read(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """What a whole frame holds, as ``config.inference`` reads it: ``masks [B, S, H, W]``
        (S = K, K + 1 with the background layer, its mask last; tiled and fast:
        ``tile_segments`` one-hot segments), ``slots [B, S', D]`` (one per object mask) and
        ``recon`` (not fast, which runs no decoder)."""
        c = self.config
        bf16 = c.read_bf16 and bf16_kernels(image.device)
        if c.inference == "tiled":
            return read_tiled(self, image, c.tile_segments, c.tile_merge_iou, bf16)
        if c.inference == "fast":
            return read_fast(self, image, c.tile_segments, c.tile_merge_iou,
                             c.posterior_sigma, bf16)
        out = self(image)
        return {**out, "masks": self.posterior(out, image)}

    def posterior(self, out: dict[str, torch.Tensor], image: torch.Tensor,
                  offset: torch.Tensor | None = None) -> torch.Tensor:
        """The masks of ``out`` (this model's output on ``image``, frames or crops at
        ``offset``) as ``config.posterior_sigma`` reads them: the decoder's, or the
        mixture's responsibilities given the observed colours."""
        sigma = self.config.posterior_sigma
        if sigma <= 0:
            return out["masks"]
        target = image  # what the components draw: with subtraction, the difference
        if self.config.subtract_background:
            target = image - self._background_like(image, offset)
        error = (out["slot_rgb"].float() - target.float().unsqueeze(1)).pow(2).sum(dim=2)
        prior = out["masks"].float().clamp_min(1e-6).log()
        return (prior - error / (2 * sigma ** 2)).softmax(dim=1)

    def masks(self, image: torch.Tensor) -> torch.Tensor:
        """The masks of :meth:`read`, summing to 1 over the first axis."""
        return self.read(image)["masks"]

    def probe_inputs(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """``centres [B, S, 2]`` (mask centres of mass, the paper's probe input) and
        ``slot_set [B, S, 6 + 3 + D]`` (mask moments, mean colour, slot vector) of the
        object masks of :meth:`read`."""
        out = self.read(image)
        masks = out["masks"][:, :out["slots"].shape[1]]  # not the background layer's
        slot_set = torch.cat([mask_features(masks, image), out["slots"].float()], dim=-1)
        return {"centres": slot_set[..., 1:3], "slot_set": slot_set}

    def loss(self, image: torch.Tensor, generator: torch.Generator | None = None
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Reconstruction MSE (foreground-weighted when configured) of whole frames, or in
        training mode with ``train_crop`` of random crops drawn with ``generator``; the
        outputs carry what was reconstructed (``input``, and ``offset`` for crops)."""
        c = self.config
        background = self.background.expand_as(image) if self.uses_background else None
        offset = features = None
        if self.training and c.train_crop is not None:
            offset = self.crop_offsets(image, generator)
            if c.crop_context:
                features = self.context_features(image, offset)
            image, background = (crop_frames(x, offset, c.train_crop) for x in (image, background))
        out = {**self(image, offset, features), "input": image, "offset": offset}
        if c.foreground_weight <= 0:
            return F.mse_loss(out["recon"], image), out
        weight = 1.0 + c.foreground_weight * self._foreground(image, background)
        error = (out["recon"] - image).pow(2) * weight  # normalised: the scale of an MSE
        return error.sum() / (weight.sum() * image.shape[1]), out

    def _foreground(self, image: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
        """``[B, 1, H, W]`` in [0, 1]: how unlike the median frame each pixel is."""
        distance = (image - background).abs().amax(dim=1, keepdim=True)
        return (distance / self.config.foreground_scale).clamp(max=1.0)

    def crop_offsets(self, image: torch.Tensor, generator: torch.Generator | None
                      ) -> torch.Tensor:
        """``[B, 2]`` top-left corners of crops centred near a pixel drawn from each frame's
        foreground (uniformly where a frame has none; a ``crop_uniform`` share of the draws
        uniformly anyway), on the decoder's cell lattice."""
        c = self.config
        b, _, h, w = image.shape
        weight = self._foreground(image, self.background.expand_as(image)).flatten(1)
        weight = weight / weight.sum(dim=1, keepdim=True).clamp(min=1e-12)
        weight = (1 - c.crop_uniform) * weight + c.crop_uniform / weight.shape[1]
        pixel = torch.multinomial(weight + 1e-6, 1, generator=generator)[:, 0]
        centre = torch.stack([pixel // w, pixel % w], dim=1)
        cell = self.decoder.cell
        size = torch.tensor(c.train_crop, device=image.device)
        last = torch.tensor([h, w], device=image.device) - size  # the last top-left that fits
        top_left = (centre - size // 2 + cell // 2) // cell * cell  # the nearest lattice point
        return torch.minimum(top_left.clamp(min=0), last)


def with_reading(model: SlotAttentionAutoEncoder, reading: dict[str, Any]
                 ) -> SlotAttentionAutoEncoder:
    """A copy of ``model`` (same weights, same mode) that reads whole frames with the
    ``reading`` settings (names of :data:`READING_FIELDS`) in place of its own."""
    unknown = sorted(set(reading) - set(READING_FIELDS))
    if unknown:
        raise ValueError(f"reading settings must be among {list(READING_FIELDS)}, got "
                         f"{unknown}")
    if not isinstance(model, SlotAttentionAutoEncoder):
        raise TypeError(f"reading settings apply to a Slot Attention model, got "
                        f"{type(model).__name__}")
    read = SlotAttentionAutoEncoder(dataclasses.replace(model.config, **reading))
    read.load_state_dict(model.state_dict())
    param = next(model.parameters())
    return read.to(param.device).train(model.training).requires_grad_(param.requires_grad)
