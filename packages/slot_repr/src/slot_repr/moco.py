"""The MoCo v2 baseline: the same CNN, pooled and projected to 128-d, momentum key encoder."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from slot_repr.augment import moco_v2_augment
from slot_repr.modules import CNNEncoder, EncoderSettings, SoftPositionEmbed


@dataclass(frozen=True)
class MoCoConfig(EncoderSettings):
    """MoCo v2 as the paper's baseline: 128-d, queue 16384, T 0.1, momentum 0.999."""

    hidden_dim: int = 256
    embed_dim: int = 128
    queue_size: int = 16384
    momentum: float = 0.999
    temperature: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), got {self.momentum}")
        if self.queue_size < 1 or self.temperature <= 0:
            raise ValueError(f"queue_size must be >= 1 and temperature > 0, got "
                             f"{self.queue_size}, {self.temperature}")


class _QueryEncoder(nn.Module):
    """phi -> position embedding -> global average pool -> MLP head (no BatchNorm)."""

    def __init__(self, c: MoCoConfig):
        super().__init__()
        self.encoder = CNNEncoder.from_settings(c)
        self.encoder_pos = SoftPositionEmbed(c.channels)
        self.head = nn.Sequential(nn.Linear(c.channels, c.hidden_dim), nn.ReLU(inplace=True),
                                  nn.Linear(c.hidden_dim, c.embed_dim))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        pooled = self.encoder_pos(self.encoder(image)).mean(dim=(2, 3))
        return F.normalize(self.head(pooled), dim=1)


class MoCo(nn.Module):
    """Momentum contrast: InfoNCE of a query view against its key view and a key queue."""

    def __init__(self, config: MoCoConfig):
        super().__init__()
        self.config = c = config
        self.query = _QueryEncoder(c)
        self.key = copy.deepcopy(self.query)
        for p in self.key.parameters():
            p.requires_grad_(False)
        self.register_buffer("queue", F.normalize(torch.randn(c.queue_size, c.embed_dim), dim=1))
        self.register_buffer("queue_ptr", torch.zeros((), dtype=torch.long))

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """phi(I) of the query encoder, ``[B, C, H, W]``."""
        return self.query.encoder(image)

    def embedding(self, image: torch.Tensor) -> torch.Tensor:
        """The 128-d L2-normalised embedding ``[B, 128]`` (what the probe reads)."""
        return self.query(image)

    @torch.no_grad()
    def _momentum_update(self) -> None:
        m = self.config.momentum
        for pk, pq in zip(self.key.parameters(), self.query.parameters(), strict=True):
            pk.mul_(m).add_(pq.detach(), alpha=1 - m)

    @torch.no_grad()
    def _enqueue(self, keys: torch.Tensor) -> None:
        if dist.is_available() and dist.is_initialized():
            gathered = [torch.empty_like(keys) for _ in range(dist.get_world_size())]
            dist.all_gather(gathered, keys)
            keys = torch.cat(gathered)
        n = self.queue.shape[0]
        index = (self.queue_ptr + torch.arange(len(keys), device=keys.device)) % n
        self.queue[index] = keys.to(self.queue.dtype)  # bfloat16 keys under autocast
        self.queue_ptr.copy_((self.queue_ptr + len(keys)) % n)

    def probe_inputs(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """``embedding [B, 128]``: the paper's MoCo probe input."""
        return {"embedding": self.embedding(image).float()}

    def loss(self, image: torch.Tensor, generator: torch.Generator | None = None
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """InfoNCE of two augmented views (augmented with ``generator``; None: torch's
        default generator). In training mode the key encoder takes its momentum step and the
        keys join the queue; in eval mode both stay untouched."""
        update = self.training
        q = self.query(moco_v2_augment(image, generator))
        with torch.no_grad():
            if update:
                self._momentum_update()  # before the keys, as in MoCo
            k = self.key(moco_v2_augment(image, generator))
        positive = (q * k).sum(dim=1, keepdim=True)
        negative = q @ self.queue.clone().detach().T
        logits = torch.cat([positive, negative], dim=1) / self.config.temperature
        labels = torch.zeros(len(q), dtype=torch.long, device=q.device)
        loss = F.cross_entropy(logits, labels)
        if update:
            self._enqueue(k)
        accuracy = (logits.argmax(dim=1) == 0).float().mean()
        return loss, {"embedding": q, "accuracy": accuracy}
