"""The Slot Attention autoencoder: CNN + position embedding, slots, broadcast decoder."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from slot_repr.modules import (
    BroadcastDecoder,
    CNNEncoder,
    EncoderSettings,
    FeatureMLP,
    SoftPositionEmbed,
)
from slot_repr.slot_attention import LearnedSlots, SlotAttention


@dataclass(frozen=True)
class SlotAttentionConfig(EncoderSettings):
    """Sizes of :class:`SlotAttentionAutoEncoder` (defaults: the paper's, at 64x128)."""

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
    implicit: bool = False
    """Implicit differentiation through the last iteration (Chang et al. 2022)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "decoder_grid", tuple(int(v) for v in self.decoder_grid))
        for name in ("num_slots", "slot_dim", "iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


class SlotAttentionAutoEncoder(nn.Module):
    """Decomposes a frame into K slots, each decoded to RGB and a mask logit.

    Input ``[B, 3, H, W]`` in [-1, 1]. The masks are a softmax over slots and the
    reconstruction is the mask-weighted sum of the slots' RGB; the loss is its MSE.
    """

    def __init__(self, config: SlotAttentionConfig):
        super().__init__()
        self.config = c = config
        self.encoder = CNNEncoder(c.channels, c.encoder_layers)
        self.encoder_pos = SoftPositionEmbed(c.channels)
        self.encoder_mlp = FeatureMLP(c.channels, c.channels)
        self.slots_init = LearnedSlots(c.num_slots, c.slot_dim)
        self.slot_attention = SlotAttention(c.channels, c.slot_dim, c.iters, c.mlp_hidden,
                                            implicit=c.implicit)
        self.decoder = BroadcastDecoder(c.slot_dim, c.image_size, c.decoder_grid,
                                        c.decoder_channels, out_channels=4,
                                        output_stride=c.decoder_stride)

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """phi(I): the CNN map before the position embedding, ``[B, C, H, W]``."""
        return self.encoder(image)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """Returns ``recon [B, 3, H, W]``, ``masks [B, K, H, W]``, ``slot_rgb
        [B, K, 3, H, W]``, ``slots [B, K, D]`` and ``attn [B, K, H*W]``."""
        b, _, h, w = image.shape
        if (h, w) != self.config.image_size:
            raise ValueError(f"expected images of {self.config.image_size}, got {(h, w)}")
        x = self.encoder_pos(self.features(image)).flatten(2).transpose(1, 2)  # [B, N, C]
        slots, attn = self.slot_attention(self.encoder_mlp(x), self.slots_init(b))
        k = slots.shape[1]
        decoded = self.decoder(slots.reshape(b * k, -1)).reshape(b, k, 4, h, w)
        slot_rgb, logits = decoded[:, :, :3], decoded[:, :, 3]
        masks = logits.softmax(dim=1)
        recon = (masks.unsqueeze(2) * slot_rgb).sum(dim=1)
        return {"recon": recon, "masks": masks, "slot_rgb": slot_rgb, "slots": slots,
                "attn": attn}

    def loss(self, image: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = self(image)
        return F.mse_loss(out["recon"], image), out
