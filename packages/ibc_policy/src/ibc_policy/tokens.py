"""A set encoder for object tokens, with the goal as the query.

An object-centric observation is a set: each token one segment of the frame (a Slot Attention
slot vector with its centroid and area), in no meaningful order, some of them padding. The
policy must find the goal block among them. As entity policies do (SMORL, EIT), the target's
embedding is the query of a multi-head cross-attention over the tokens; each head returns the
expected position of what it attended to and the attended value vector (several heads: blocks
of one colour come in pairs). Goal-free heads learn one query for every target, for what every
episode needs whatever the goal (the rod): a per-target query would learn it once per target,
from an eighth of the data each. A goal-free max-pool of all token embeddings says what else
is on the board.

Shapes: tokens ``[B, T, S, F]`` (T frames of S tokens of F values, each ending in y, x, area,
valid, already normalised by ``ibc_policy.inputs.Normalizer`` but the valid flag), target
``[B]``; out ``[B, T * frame_dim]``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

MASKED = -1e4
"""The logit of a padding token: no weight next to any real one, and a finite softmax (a
uniform one over the padding) on a frame with no tokens at all."""


class TokenEncoder(nn.Module):
    """Per-token MLP, goal-query attention (``heads`` heads; ``free_heads`` more with one
    query for all targets) and a goal-free max-pool."""

    def __init__(self, token_values: int, width: int, heads: int, num_targets: int,
                 key_dim: int = 32, value_dim: int = 32, free_heads: int = 0):
        super().__init__()
        self.goal_heads, self.key_dim, self.value_dim = heads, key_dim, value_dim
        self.heads = heads + free_heads
        self.embed = nn.Sequential(nn.Linear(token_values - 1, width), nn.ReLU(),
                                   nn.Linear(width, width), nn.ReLU())
        self.query = nn.Embedding(num_targets, heads * key_dim)
        self.free_query = nn.Parameter(torch.randn(free_heads, key_dim)) if free_heads else None
        self.key = nn.Linear(width, self.heads * key_dim)
        self.value = nn.Linear(width, self.heads * value_dim)
        self.frame_dim = self.heads * (2 + value_dim) + width

    def attention(self, tokens: torch.Tensor, target: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The heads' weights over each frame's tokens ``[B, T, heads, S]``, the token
        embeddings ``[B, T, S, width]`` and the valid mask ``[B, T, S]``."""
        b, t, s, _ = tokens.shape
        valid = tokens[..., -1] > 0.5
        h = self.embed(tokens[..., :-1])
        q = self.query(target.long()).view(b, self.goal_heads, self.key_dim)
        if self.free_query is not None:
            q = torch.cat([q, self.free_query.expand(b, -1, -1)], dim=1)
        q = q.to(h.dtype)
        k = self.key(h).view(b, t, s, self.heads, self.key_dim)
        logits = torch.einsum("bhd,btshd->bths", q, k).float()
        logits = logits / math.sqrt(self.key_dim)
        logits = logits.masked_fill(~valid[:, :, None, :], MASKED)
        return logits.softmax(-1).to(h.dtype), h, valid

    def forward(self, tokens: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        b, t, s, _ = tokens.shape
        weights, h, valid = self.attention(tokens, target)
        v = self.value(h).view(b, t, s, self.heads, self.value_dim)
        what = torch.einsum("bths,btshd->bthd", weights, v)
        where = torch.einsum("bths,btsc->bthc", weights, tokens[..., -4:-2].to(h.dtype))
        pooled = h.masked_fill(~valid[..., None], 0).amax(dim=2)  # h >= 0 (ReLU)
        frame = torch.cat([where.flatten(2), what.flatten(2), pooled], dim=-1)
        return frame.reshape(b, t * self.frame_dim)
