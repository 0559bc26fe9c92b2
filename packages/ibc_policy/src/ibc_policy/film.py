"""FiLM: a per-condition scale and shift of a feature map's channels."""

from __future__ import annotations

import torch
from torch import nn


class FiLM(nn.Embedding):
    """``conditions`` rows of (gamma, beta) for ``channels`` channels, starting at 0 (the
    identity). An embedding table, so its one parameter is ``weight`` (the name saved
    policies carry)."""

    def __init__(self, conditions: int, channels: int):
        super().__init__(conditions, 2 * channels)
        nn.init.zeros_(self.weight)

    def modulate(self, x: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """``x [B, C, H, W] * (1 + gamma) + beta``, looked up by ``condition [B]``."""
        gamma, beta = self(condition.long()).to(x.dtype)[..., None, None].chunk(2, dim=1)
        return x * (1 + gamma) + beta
