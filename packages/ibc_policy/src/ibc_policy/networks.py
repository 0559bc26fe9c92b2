"""Networks: the image encoders (IBC's ConvMaxpool here, the position-reading one in
:mod:`ibc_policy.spatial`), the observation embedding and the heads (energy, regression,
mixture).

Shapes: ``B`` observations, ``N`` candidate actions per observation, ``A`` action dims,
``E`` the observation embedding's width.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ibc_policy.config import PolicyConfig
from ibc_policy.film import FiLM
from ibc_policy.spatial import SpatialEncoder
from ibc_policy.tokens import TokenEncoder

MAX_PARAMETERS = 2 ** 30
"""The most parameters a policy's networks may have (4 GiB of float32 weights, far above any
setting of this project): more is a typo or a crafted file, refused before anything is
allocated."""


class ConvMaxpool(nn.Module):
    """[conv 3x3, ReLU, maxpool 2] per entry of ``channels``, then a global average pool.

    ``[B, C, H, W] -> [B, channels[-1]]``. With ``conditions`` > 0 each stage is FiLM-
    conditioned on a condition index ``[B]``: ``conv(x) * (1 + gamma) + beta`` before the
    ReLU, gamma and beta looked up per index and initialised to 0 (the plain encoder).
    With ``keypoints`` each channel also gives the expected (y, x) of a softmax over its last
    map (a spatial softmax, in [-1, 1]): ``[B, 3 * channels[-1]]``, where the pooled mean says
    what a channel saw and not where.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], conditions: int = 0,
                 keypoints: bool = False):
        super().__init__()
        layers: list[nn.Module] = []
        self.films = nn.ModuleList()
        for c in channels:
            layers += [nn.Conv2d(in_channels, c, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            if conditions:
                self.films.append(FiLM(conditions, c))
            in_channels = c
        self.net = nn.Sequential(*layers)  # the parameter names saved policies carry
        self.keypoints = keypoints
        self.out_dim = in_channels * (3 if keypoints else 1)

    def forward(self, x: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        # Channels-last: oneDNN's convolutions and max-pools run 5-6x faster so on this CPU
        # at batch 1 (benchmarks/ibc_throughput.py), and cuDNN's tensor cores want it too.
        x = x.contiguous(memory_format=torch.channels_last)
        for i in range(len(self.net) // 3):
            conv, relu, pool = self.net[3 * i:3 * i + 3]
            x = conv(x)
            if self.films:
                x = self.films[i].modulate(x, condition)
            x = relu(pool(x))  # = pool(relu(x)) (ReLU is monotonic), on a 4x smaller map
        mean = x.mean(dim=(2, 3))
        return torch.cat([mean, spatial_softmax(x)], dim=-1) if self.keypoints else mean


def spatial_softmax(x: torch.Tensor) -> torch.Tensor:
    """``[B, C, H, W] -> [B, 2C]``: each channel's expected (y..., x...) position in [-1, 1]
    under a softmax over its map (rows top to bottom, columns left to right)."""
    b, c, h, w = x.shape
    p = torch.softmax(x.flatten(2).float(), dim=-1).view(b, c, h, w).to(x.dtype)
    ys = torch.linspace(-1, 1, h, device=x.device, dtype=x.dtype)
    xs = torch.linspace(-1, 1, w, device=x.device, dtype=x.dtype)
    return torch.cat([(p.sum(3) * ys).sum(2), (p.sum(2) * xs).sum(2)], dim=-1)


def image_encoder(config: PolicyConfig) -> nn.Module:
    """The policy's image encoder, ``(images [B, T*C, H, W], target [B]) -> [B, out_dim]``."""
    channels = config.history * config.image_channels
    if config.image_encoder == "spatial":
        return SpatialEncoder(channels, config.spatial_channels, config.spatial_strides,
                              config.spatial_keypoints, config.num_targets, config.goal_heads,
                              config.readout_scale, config.readout_norm, config.goal_film)
    return ConvMaxpool(channels, config.encoder_channels,
                       config.num_targets if config.goal_film else 0, config.keypoints)


class ObservationEncoder(nn.Module):
    """Normalised inputs to one embedding ``[B, E]``: image features, token features, state,
    target, effector.

    Inputs (already normalised): ``images [B, T*C, H, W]``, ``state [B, T*D]``,
    ``effector [B, T*2]``, ``target [B]`` (int), ``tokens [B, T, S, F]``.
    """

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        t = config.history
        self.image = image_encoder(config) if config.images else None
        self.tokens = None if config.tokens is None else TokenEncoder(
            config.token_values, config.token_width, config.goal_heads, config.num_targets,
            free_heads=config.free_heads, glimpse=config.glimpse)
        self.state = None
        if config.state_key is not None:
            layers: list[nn.Module] = []
            goal = config.goal_slice[1] if config.goal_slice else 0
            width = t * (config.state_dim + goal)
            for _ in range(config.state_layers):
                layers += [nn.Linear(width, config.state_width), nn.ReLU()]
                width = config.state_width
            self.state = nn.Sequential(*layers)
        width = ((self.image.out_dim if self.image is not None else 0)
                 + (t * self.tokens.frame_dim if self.tokens is not None else 0)
                 + (config.state_width if self.state is not None else 0)
                 + config.num_targets + config.effector_width * t)
        trunk: list[nn.Module] = []
        for _ in range(config.trunk_layers):
            trunk += [nn.Linear(width, config.trunk_width), nn.ReLU()]
            width = config.trunk_width
        self.trunk = nn.Sequential(*trunk)  # empty: the identity
        self.out_dim = width

    def forward(self, images: torch.Tensor | None, state: torch.Tensor | None,
                effector: torch.Tensor | None, target: torch.Tensor,
                tokens: torch.Tensor | None = None) -> torch.Tensor:
        parts = []
        if self.image is not None:
            parts.append(self.image(images, target))
        if self.tokens is not None:
            parts.append(self.tokens(tokens, target))
        if self.state is not None:
            if self.config.goal_slice is not None:
                state = torch.cat([state, self._goal_object(state, target)], dim=-1)
            parts.append(self.state(state))
        parts.append(nn.functional.one_hot(target.long(), self.config.num_targets).to(
            parts[0].dtype if parts else torch.float32))
        if self.config.use_effector:
            parts.append(effector)
        return self.trunk(torch.cat(parts, dim=-1))

    def _goal_object(self, state: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """The goal object's entries of each frame's state, ``[B, T * width]``."""
        cfg = self.config
        offset, width = cfg.goal_slice
        frames = state.reshape(len(state), cfg.history, cfg.state_dim)
        objects = frames[..., offset:offset + width * cfg.num_targets].reshape(
            len(state), cfg.history, cfg.num_targets, width)
        index = target.long().view(-1, 1, 1, 1).expand(-1, cfg.history, 1, width)
        return objects.gather(2, index).reshape(len(state), -1)


class ResidualBlock(nn.Module):
    """x + W2 relu(W1 relu(x)) (IBC's dense ResNet block, no normalisation)."""

    def __init__(self, width: int):
        super().__init__()
        self.fc1 = nn.Linear(width, width)
        self.fc2 = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # In-place ReLU on fresh tensors: the head runs on thousands of candidates, where each
        # extra [N, width] buffer is a pass over memory (and, on CPUs, page faults).
        return x + self.fc2(torch.relu_(self.fc1(torch.relu(x))))


class EnergyHead(nn.Module):
    """Scores candidate actions: ``(embedding [B, E], actions [B, N, A]) -> logits [B, N]``.

    Higher is better (a logit; the energy is its negative). The first layer acts on the
    concatenation (embedding, action); it is split so the embedding's part is computed once
    per observation, not once per candidate, and added inside the action part's GEMM.
    """

    def __init__(self, embed_dim: int, action_dim: int, width: int, blocks: int):
        super().__init__()
        self.embed_in = nn.Linear(embed_dim, width)
        self.action_in = nn.Linear(action_dim, width, bias=False)
        self.blocks = nn.Sequential(*[ResidualBlock(width) for _ in range(blocks)])
        self.out = nn.Linear(width, 1)

    chunk_elements = 2 ** 19
    """Without gradients, candidates are scored in chunks of ``chunk_elements // width``
    (observation, action) pairs: [rows, width] buffers of 2 MB stay in cache (at width 1024,
    512 rows at a time were 1.3x faster than 2048 on this 2-core CPU; at width 256 the 2048
    candidates of one observation fit in one chunk)."""

    @classmethod
    def rows_per_chunk(cls, width: int) -> int:
        """(observation, action) pairs scored at once by a head of ``width``."""
        return max(1, cls.chunk_elements // width)

    @property
    def chunk_rows(self) -> int:
        return self.rows_per_chunk(self.out.in_features)

    def forward(self, embedding: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        e = self.embed_in(embedding)[:, None, :]  # [B, 1, W]
        b, n = actions.shape[:2]
        if torch.is_grad_enabled() or b * n <= self.chunk_rows:
            return self._score(e, actions)
        step = max(1, self.chunk_rows // b)
        return torch.cat([self._score(e, actions[:, i:i + step]) for i in range(0, n, step)],
                         dim=1)

    def _score(self, e: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        # One pass, e + actions @ W^T, in the dtype the embedding came out in (bfloat16 under
        # autocast, which has no rule for baddbmm).
        w = self.action_in.weight.t().to(e.dtype).expand(len(actions), -1, -1)
        h = torch.baddbmm(e, actions.to(e.dtype), w)
        return self.out(torch.relu_(self.blocks(h))).squeeze(-1)


class RegressionHead(nn.Module):
    """The explicit baseline's head: ``embedding [B, E] -> action [B, A]`` (normalised)."""

    def __init__(self, embed_dim: int, action_dim: int, width: int, blocks: int):
        super().__init__()
        self.inp = nn.Linear(embed_dim, width)
        self.blocks = nn.Sequential(*[ResidualBlock(width) for _ in range(blocks)])
        self.out = nn.Linear(width, action_dim)

    def forward(self, embedding: torch.Tensor) -> torch.Tensor:
        return self.out(torch.relu(self.blocks(self.inp(embedding))))


class MixtureHead(nn.Module):
    """The mdn kind's head: ``embedding [B, E] ->`` a mixture of ``components`` Gaussians
    over the (normalised) action with diagonal covariances: ``logits [B, M]``, ``means
    [B, M, A]``, ``log_stds [B, M, A]``."""

    LOG_STD_RANGE = (-7.0, 2.0)  # keeps the likelihood finite on repeated actions

    def __init__(self, embed_dim: int, action_dim: int, width: int, blocks: int,
                 components: int):
        super().__init__()
        self.components, self.action_dim = components, action_dim
        self.body = RegressionHead(embed_dim, components * (1 + 2 * action_dim), width, blocks)

    def forward(self, embedding: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        m, a = self.components, self.action_dim
        out = self.body(embedding)
        logits, rest = out[:, :m], out[:, m:].view(-1, m, 2, a)
        return logits, rest[:, :, 0], rest[:, :, 1].clamp(*self.LOG_STD_RANGE)

    def nll(self, embedding: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Mean negative log-likelihood of ``action [B, A]`` (normalised)."""
        logits, means, log_stds = (t.float() for t in self(embedding))
        z = (action[:, None] - means) / log_stds.exp()
        component = -0.5 * z.pow(2).sum(-1) - log_stds.sum(-1) \
            - 0.5 * self.action_dim * math.log(2 * math.pi)
        return -(torch.logsumexp(logits.log_softmax(-1) + component, dim=-1)).mean()

    def mode(self, embedding: torch.Tensor) -> torch.Tensor:
        """``[B, A]``: the mean of each row's most probable component."""
        logits, means, _ = self(embedding)
        return means[torch.arange(len(means)), logits.argmax(-1)]


class PolicyNetwork(nn.Module):
    """The observation encoder and the head of a policy kind (``ibc``, ``mse`` or
    ``mdn``)."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        self.config = config
        self.encoder = ObservationEncoder(config)
        args = (self.encoder.out_dim, config.action_dim, config.head_width, config.head_blocks)
        if config.kind == "mse":  # a chunk of action_horizon actions, flattened
            args = (self.encoder.out_dim, config.action_dim * config.action_horizon,
                    *args[2:])
        if config.kind == "mdn":
            self.head = MixtureHead(*args, config.mixture_components)
        else:
            self.head = (EnergyHead if config.kind == "ibc" else RegressionHead)(*args)
        self.aux_head = None  # trained beside the energy head, never read when acting
        if config.aux_mse_weight:
            self.aux_head = RegressionHead(self.encoder.out_dim, config.action_dim,
                                           config.head_width, config.head_blocks)


def check_network_size(config: PolicyConfig) -> None:
    """Refuse a config whose networks would exceed :data:`MAX_PARAMETERS` (counted on the
    meta device: nothing is allocated)."""
    with torch.device("meta"):
        count = sum(p.numel() for p in PolicyNetwork(config).parameters())
    if count > MAX_PARAMETERS:
        raise ValueError(
            f"the policy's networks would have {count:.3g} parameters, more than the limit of "
            f"{MAX_PARAMETERS:.3g}: head_width={config.head_width}, "
            f"head_blocks={config.head_blocks}, state_width={config.state_width}, "
            f"state_dim={config.state_dim}, encoder_channels={list(config.encoder_channels)}, "
            f"image channels={config.input_channels}, num_targets={config.num_targets}")
