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

A token may carry a glimpse, the frame's patch at its centroid
(``ibc_policy.inputs.with_glimpses``): a slot vector tells the blocks apart less well than
their pixels do, and the goal query is only as good as what tells it which token is which. A
small CNN shared by all tokens embeds the patch beside the token's other values.

Shapes: tokens ``[B, T, S, F]`` (T frames of S tokens of F values, each ending in y, x, area,
valid, the glimpse's 3 x P x P before them, already normalised by
``ibc_policy.inputs.Normalizer`` but the valid flag), target ``[B]``; out
``[B, T * frame_dim]``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

MASKED = -1e4
"""The logit of a padding token: no weight next to any real one, and a finite softmax (a
uniform one over the padding) on a frame with no tokens at all."""


GLIMPSE_FEATURES = 32
"""What the glimpse CNN makes of a token's patch."""


class GlimpseCNN(nn.Module):
    """``[N, 3, P, P] -> [N, GLIMPSE_FEATURES]``: one conv 3x3 of stride 2 (32 channels, no
    padding; none for P < 3) and a linear layer. A stride-1 conv before it took 4.3x as long
    on a CPU (fwd + bwd of 4096 9 x 9 patches, one thread: 236 against 55 ms), and a probe
    with two padded stride-1 convs told a block's largest token apart barely better (88.2%
    against 87.4% on 60 episodes of BlockPush8)."""

    def __init__(self, side: int):
        super().__init__()
        conv = side >= 3
        size, channels = ((side - 3) // 2 + 1, 32) if conv else (side, 3)
        self.net = nn.Sequential(*([nn.Conv2d(3, 32, 3, 2), nn.ReLU()] if conv else []),
                                 nn.Flatten(),
                                 nn.Linear(channels * size * size, GLIMPSE_FEATURES), nn.ReLU())

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.net(patches)


class TokenEncoder(nn.Module):
    """Per-token MLP (with a CNN of each token's glimpse when ``glimpse`` > 0), goal-query
    attention (``heads`` heads; ``free_heads`` more with one query for all targets) and a
    goal-free max-pool."""

    def __init__(self, token_values: int, width: int, heads: int, num_targets: int,
                 key_dim: int = 32, value_dim: int = 32, free_heads: int = 0,
                 glimpse: int = 0):
        super().__init__()
        self.goal_heads, self.key_dim, self.value_dim = heads, key_dim, value_dim
        self.heads = heads + free_heads
        self.glimpse = GlimpseCNN(glimpse) if glimpse else None
        self.side = glimpse
        embedded = token_values - 1 - 3 * glimpse ** 2 + (GLIMPSE_FEATURES if glimpse else 0)
        self.embed = nn.Sequential(nn.Linear(embedded, width), nn.ReLU(),
                                   nn.Linear(width, width), nn.ReLU())
        self.query = nn.Embedding(num_targets, heads * key_dim)
        self.free_query = nn.Parameter(torch.randn(free_heads, key_dim)) if free_heads else None
        self.key = nn.Linear(width, self.heads * key_dim)
        self.value = nn.Linear(width, self.heads * value_dim)
        self.frame_dim = self.heads * (2 + value_dim) + width
        self.goal_weights: torch.Tensor | None = None
        """The goal heads' weights ``[B, heads, S]`` on the last frame of the last forward
        (what TrainConfig.goal_pick_weight supervises; read inside the same step's graph)."""
        self.goal_prior: torch.Tensor | None = None
        """Logits ``[B, heads, S]`` added to the goal heads' on the last frame while set
        (SamplerConfig.goal_track, set by the policy around one forward)."""

    def attention(self, tokens: torch.Tensor, target: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The heads' weights over each frame's tokens ``[B, T, heads, S]``, the token
        embeddings ``[B, T, S, width]`` and the valid mask ``[B, T, S]``."""
        b, t, s, _ = tokens.shape
        valid = tokens[..., -1] > 0.5
        h = self.embed(self._values(tokens))
        q = self.query(target.long()).view(b, self.goal_heads, self.key_dim)
        if self.free_query is not None:
            q = torch.cat([q, self.free_query.expand(b, -1, -1)], dim=1)
        q = q.to(h.dtype)
        k = self.key(h).view(b, t, s, self.heads, self.key_dim)
        logits = torch.einsum("bhd,btshd->bths", q, k).float()
        logits = logits / math.sqrt(self.key_dim)
        if self.goal_prior is not None:
            logits[:, -1, :self.goal_heads] += self.goal_prior.to(logits)
        logits = logits.masked_fill(~valid[:, :, None, :], MASKED)
        return logits.softmax(-1).to(h.dtype), h, valid

    def _values(self, tokens: torch.Tensor) -> torch.Tensor:
        """What the per-token MLP reads: the values but the valid flag, a glimpse's patch
        replaced by its CNN's features."""
        if self.glimpse is None:
            return tokens[..., :-1]
        p = 3 * self.side ** 2
        patch = tokens[..., -4 - p:-4]
        seen = self.glimpse(patch.reshape(-1, 3, self.side, self.side)).view(
            *tokens.shape[:-1], -1)
        return torch.cat([tokens[..., :-4 - p], seen.to(tokens.dtype), tokens[..., -4:-1]], -1)

    def forward(self, tokens: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        b, t, s, _ = tokens.shape
        weights, h, valid = self.attention(tokens, target)
        self.goal_weights = weights[:, -1, :self.goal_heads]
        v = self.value(h).view(b, t, s, self.heads, self.value_dim)
        what = torch.einsum("bths,btshd->bthd", weights, v)
        where = torch.einsum("bths,btsc->bthc", weights, tokens[..., -4:-2].to(h.dtype))
        pooled = h.masked_fill(~valid[..., None], 0).amax(dim=2)  # h >= 0 (ReLU)
        frame = torch.cat([where.flatten(2), what.flatten(2), pooled], dim=-1)
        return frame.reshape(b, t * self.frame_dim)


def token_places(tokens: torch.Tensor, effector: torch.Tensor | None) -> torch.Tensor:
    """The last frame's token positions ``[B, S, 2]`` from unnormalised tokens ``[B, T, S,
    F]``; egocentric ones (``effector``, ``[B, 2]``, given) moved back onto the board, so
    positions of two steps compare though the effector moved between them."""
    places = tokens[:, -1, :, -4:-2].double()
    return places if effector is None else places + effector.double()[:, None, :]


def track_prior(places: torch.Tensor, last: torch.Tensor, sigma: float) -> torch.Tensor:
    """The goal track's logits ``[B, heads, S]``: -|token - where each head attended at the
    step before|^2 / (2 sigma^2), for ``places [B, S, 2]`` and ``last [B, heads, 2]`` (NaN
    where a row has no step before: a zero prior)."""
    gap = ((places[:, None] - last[:, :, None]) ** 2).sum(-1)
    return torch.nan_to_num(-gap / (2 * sigma ** 2), nan=0.0)


def attended_places(weights: torch.Tensor, places: torch.Tensor) -> torch.Tensor:
    """Where each goal head attends, ``[B, heads, 2]``, from its weights ``[B, heads, S]``."""
    return torch.einsum("bhs,bsc->bhc", weights.double(), places)
