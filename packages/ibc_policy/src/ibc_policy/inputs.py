"""Observation histories to network inputs, and the dataset statistics that normalise them.

One path for training and acting: a batch of histories, ``{key: [B, T, ...]}`` as the env
(or a dataset in the env's layout) gives them, goes through :func:`stack_inputs` and then
:meth:`Normalizer.inputs`, whether it came from :class:`~ibc_policy.data.PolicyData` or from
``predict``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ibc_policy.config import GLIMPSE_KEY, PolicyConfig, TokenInput

STD_FLOOR = 1e-2
"""Smallest std a channel is divided by (a constant channel is centred, not blown up)."""


@dataclass
class Inputs:
    """Unnormalised network inputs of ``B`` observation histories."""

    images: torch.Tensor | None
    """``[B, T * C, H, W]`` float32, frames oldest first, each frame's keys in config order."""
    state: torch.Tensor | None
    """``[B, T * D]`` float32."""
    effector: torch.Tensor | None
    """``[B, T * 2]`` float32."""
    target: torch.Tensor
    """``[B]`` int64."""
    tokens: torch.Tensor | None = None
    """``[B, T, S, F]`` float32, frames oldest first."""

    def to(self, device: torch.device) -> Inputs:
        move = lambda x: None if x is None else x.to(device, non_blocking=True)  # noqa: E731
        return Inputs(move(self.images), move(self.state), move(self.effector), move(self.target),
                      move(self.tokens))


def _check(key: str, value: torch.Tensor, shape: tuple[int, ...]) -> None:
    if tuple(value.shape[2:]) != shape:
        raise ValueError(f"observation {key!r} must be [B, T, {', '.join(map(str, shape))}] "
                         f"per history, got {list(value.shape)}")


def _write_image(out: torch.Tensor, value: torch.Tensor, layout: str, key: str) -> None:
    """One key's ``[B, T, ...]`` into its channels ``out [B, T, C, H, W]`` (float32)."""
    channels, h, w = out.shape[2:]
    if layout == "hwc":
        _check(key, value, (h, w, channels))
        out.copy_(value.permute(0, 1, 4, 2, 3))
        return
    if layout == "chw":
        _check(key, value, (channels, h, w))
        out.copy_(value)
        return
    _check(key, value, (h, w))
    ids = value.long()
    if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= channels):
        raise ValueError(f"observation {key!r} holds ids outside [0, {channels}): "
                         f"{int(ids.min())}..{int(ids.max())}")
    out.zero_().scatter_(2, ids[:, :, None], 1.0)  # one-hot without an int64 [.., C] map


def _on_board(tokens: torch.Tensor, spec: TokenInput, effector: torch.Tensor | None
              ) -> torch.Tensor:
    """Tokens ``[B, T, S, F]`` with each real token's (y, x) in the frame replaced by its
    board (x, y), less the effector's ``[B, T, 2]`` if egocentric; padding stays at 0."""
    h = torch.tensor(spec.board_from_image, dtype=torch.float64).view(3, 3)
    yx = tokens[..., -4:-2].double()
    board = torch.cat([yx, torch.ones_like(yx[..., :1])], dim=-1) @ h.T
    xy = board[..., :2] / board[..., 2:]
    if spec.egocentric:
        xy = xy - effector.double()[:, :, None, :]
    valid = tokens[..., -1:] > 0.5
    out = tokens.clone()
    out[..., -4:-2] = torch.where(valid, xy, 0.0).float()
    return out


def with_glimpses(tokens: torch.Tensor, frames: torch.Tensor, side: int) -> torch.Tensor:
    """Tokens ``[B, T, S, F]`` with the ``side x side`` patch of ``frames [B, T, H, W, 3]``
    (uint8) centred on each token's centroid inserted before its position, in [0, 1] channel
    by channel: ``[B, T, S, F + 3 * side ** 2]``. The frame's edge pixels extend past it;
    padding tokens get zeros."""
    b, t, s, _ = tokens.shape
    h, w = frames.shape[2:4]
    if tuple(frames.shape[:2]) != (b, t) or frames.shape[-1] != 3:
        raise ValueError(f"glimpse frames must be [B, T, H, W, 3] of the tokens' [B, T] = "
                         f"{[b, t]}, got {list(frames.shape)}")
    half = side // 2
    # a centroid in [0, 1] of the frame to the index of the pixel it falls in
    cy = (tokens[..., -4] * h).floor().long().clamp(0, h - 1)
    cx = (tokens[..., -3] * w).floor().long().clamp(0, w - 1)
    offsets = torch.arange(-half, half + 1)
    rows = (cy[..., None, None] + offsets[:, None]).clamp(0, h - 1)  # [B, T, S, P, 1]
    cols = (cx[..., None, None] + offsets[None, :]).clamp(0, w - 1)  # [B, T, S, 1, P]
    index = (rows * w + cols).reshape(b * t, s * side * side, 1).expand(-1, -1, 3)
    flat = frames.reshape(b * t, h * w, 3)
    patch = flat.gather(1, index).view(b, t, s, side, side, 3).float() / 255.0
    patch = patch.permute(0, 1, 2, 5, 3, 4).reshape(b, t, s, 3 * side * side)
    patch = patch * (tokens[..., -1:] > 0.5)
    return torch.cat([tokens[..., :-4], patch, tokens[..., -4:]], dim=-1)


def action_offset(x: Inputs, config: PolicyConfig) -> torch.Tensor | None:
    """What an env action adds to the head's (``config.action_frame``): the last frame's
    effector less its set-point ``[B, 2]`` for the effector frame, None for the set-point's."""
    if config.action_frame == "setpoint":
        return None
    last = x.effector[:, -4:]  # frame by frame: effector xy, set-point xy
    return last[:, :2] - last[:, 2:]


def stack_inputs(history: dict[str, torch.Tensor], config: PolicyConfig) -> Inputs:
    """``{key: [B, T, ...]}`` (the keys of ``config.keys``) to :class:`Inputs`.

    Frames are stacked along channels in NCHW order, ``[B, T, C, H, W] -> [B, T * C, H, W]``
    (a reshape of contiguous NCHW frames, never of channels-last ones).
    """
    missing = [k for k in config.keys if k not in history]
    if missing:
        raise KeyError(f"observation lacks keys {missing}; the policy reads {list(config.keys)}")
    target = history["target"]
    b, t = target.shape[:2]
    if t != config.history:
        raise ValueError(f"history must hold {config.history} observations, got {t}")
    goal = target[:, -1].long()
    if goal.numel() and (int(goal.min()) < 0 or int(goal.max()) >= config.num_targets):
        raise ValueError(f"target must be in [0, {config.num_targets}), got "
                         f"{goal.unique().tolist()}")
    images = None
    if config.images:
        # Each key written into its channels of one buffer: a cat of per-key tensors held
        # the frames three times over (12 GB for 4096 histories of rgb + 12 GT masks).
        frames = torch.empty(b, t, config.image_channels, *config.image_size)
        c = 0
        for i in config.images:
            _write_image(frames[:, :, c:c + i.channels], history[i.key], i.layout, i.key)
            c += i.channels
        if config.goal_channel is not None:
            frames[:, :, c] = frames[torch.arange(b), :, config.goal_channel + goal]
        images = frames.reshape(b, t * config.image_channels, *config.image_size)
    state = effector = tokens = None
    if config.tokens is not None:
        value = history[config.tokens.key]
        _check(config.tokens.key, value, (config.tokens.count, config.tokens.width))
        tokens = value.float()
        if config.glimpse:
            tokens = with_glimpses(tokens, history[GLIMPSE_KEY], config.glimpse)
        if config.tokens.board_from_image is not None:
            tokens = _on_board(tokens, config.tokens, history.get("effector_translation"))
    if config.state_key is not None:
        value = history[config.state_key]
        _check(config.state_key, value, (config.state_dim,))
        state = value.float().reshape(b, -1)
    if config.use_effector:
        parts = []
        for key in ("effector_translation", "effector_target_translation")[
                :config.effector_width // 2]:
            _check(key, history[key], (2,))
            parts.append(history[key].float())
        effector = torch.cat(parts, dim=-1).reshape(b, -1)  # frame by frame
    for name, x in (("images", images), ("state", state), ("effector", effector),
                    ("tokens", tokens)):
        # min and max propagate NaN and show +-inf, in one pass without isfinite's bool
        # temporaries (38 s and 7 GB on the 4096 histories of rgb + 12 GT masks).
        if x is not None and x.numel() and not torch.isfinite(
                torch.stack(torch.aminmax(x))).all():
            raise ValueError(f"observation {name} holds NaN or inf")
    return Inputs(images, state, effector, goal, tokens)


def _mean_std(x: torch.Tensor, dims: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    x = x.double()
    return x.mean(dims).float(), x.std(dims).clamp_min(STD_FLOOR).float()


class Normalizer(nn.Module):
    """Dataset statistics, saved with the policy: per-channel image and per-dim vector
    z-scoring, the action normalisation and the counter-example bounds (normalised units)."""

    def __init__(self, config: PolicyConfig):
        super().__init__()
        c, d, a = config.image_channels, config.state_dim, config.action_dim
        self.config = config
        e = config.effector_width or 2
        for name, size in (("image", c), ("state", d), ("effector", e), ("action", a)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))
        if config.tokens is not None:  # every token value but the valid flag
            self.register_buffer("token_mean", torch.zeros(config.token_values - 1))
            self.register_buffer("token_std", torch.ones(config.token_values - 1))
        self.register_buffer("sample_low", -torch.ones(a))
        self.register_buffer("sample_high", torch.ones(a))

    @torch.no_grad()
    def fit(self, inputs: Inputs, actions: torch.Tensor, margin: float) -> Normalizer:
        """Statistics from a sample of stacked inputs and the dataset's actions ``[N, A]``."""
        cfg = self.config
        t = cfg.history
        if inputs.images is not None:
            x = inputs.images.reshape(len(inputs.images), t, cfg.image_channels,
                                      *cfg.image_size)
            for c in range(cfg.image_channels):  # in float64 one channel at a time
                self.image_mean[c], self.image_std[c] = _mean_std(x[:, :, c], (0, 1, 2, 3))
        if inputs.state is not None:
            self.state_mean[:], self.state_std[:] = _mean_std(
                inputs.state.reshape(-1, cfg.state_dim), (0,))
        if inputs.effector is not None:
            self.effector_mean[:], self.effector_std[:] = _mean_std(
                inputs.effector.reshape(-1, cfg.effector_width), (0,))
        if inputs.tokens is not None:  # over the real tokens, not the padding
            rows = inputs.tokens.reshape(-1, inputs.tokens.shape[-1])
            rows = rows[rows[:, -1] > 0.5, :-1]
            if len(rows) > 1:
                self.token_mean[:], self.token_std[:] = _mean_std(rows, (0,))
        actions = actions.double()
        lo, hi = actions.min(0).values, actions.max(0).values
        if cfg.action_norm == "zscore":
            loc, scale = actions.mean(0), actions.std(0)
        else:
            loc, scale = (lo + hi) / 2, (hi - lo) / 2
        scale = scale.clamp_min(1e-6)
        self.action_mean[:], self.action_std[:] = loc.float(), scale.float()
        widen = margin * (hi - lo)
        box_lo = torch.tensor(cfg.action_low, dtype=torch.float64)
        box_hi = torch.tensor(cfg.action_high, dtype=torch.float64)
        low = torch.maximum(lo - widen, box_lo)
        high = torch.minimum(hi + widen, box_hi)
        self.sample_low[:] = ((low - loc) / scale).float()
        self.sample_high[:] = ((high - loc) / scale).float()
        return self

    def inputs(self, x: Inputs) -> Inputs:
        """Normalised copy of ``x`` (on the buffers' device)."""
        cfg = self.config
        images = state = effector = None
        if x.images is not None:
            mean = self.image_mean.repeat(cfg.history)[None, :, None, None]
            std = self.image_std.repeat(cfg.history)[None, :, None, None]
            images = (x.images - mean) / std
        if x.state is not None:
            state = (x.state - self.state_mean.repeat(cfg.history)) / self.state_std.repeat(
                cfg.history)
        if x.effector is not None:
            effector = (x.effector - self.effector_mean.repeat(cfg.history)) / \
                self.effector_std.repeat(cfg.history)
        tokens = None
        if x.tokens is not None:
            valid = x.tokens[..., -1:]
            features = (x.tokens[..., :-1] - self.token_mean) / self.token_std
            tokens = torch.cat([features * (valid > 0.5), valid], dim=-1)  # padding stays 0
        return Inputs(images, state, effector, x.target, tokens)

    def normalise_action(self, action: torch.Tensor) -> torch.Tensor:
        return (action - self.action_mean) / self.action_std

    def action(self, normalised: torch.Tensor, gain: float = 1.0,
               offset: torch.Tensor | None = None) -> torch.Tensor:
        """Back to env units, times ``gain``, plus ``offset`` (:func:`action_offset`, which
        broadcasts over the leading dimensions), clipped to the env's action box."""
        low = torch.tensor(self.config.action_low, device=normalised.device)
        high = torch.tensor(self.config.action_high, device=normalised.device)
        action = gain * (normalised * self.action_std + self.action_mean)
        if offset is not None:
            action = action + offset.to(action)
        return torch.clamp(action, low, high)

    def bounds(self) -> dict[str, list[float]]:
        """The counter-example box in env units (logged and saved with the policy)."""
        low = self.sample_low * self.action_std + self.action_mean
        high = self.sample_high * self.action_std + self.action_mean
        return {"low": low.tolist(), "high": high.tolist()}


def as_tensors(history: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """numpy histories to tensors without copying where possible."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in history.items()}
