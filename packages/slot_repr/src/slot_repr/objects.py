"""The object reading of a Slot Attention model: a fixed-size set of segments, each with its
slot vector, centroid and area, and which entries are real.

``FrozenObjects(encoder, frame_size)(frames)`` gives, for uint8 frames ``[N, H, W, 3]``:

| key | shape | |
|---|---|---|
| ``slots`` | ``[N, S, D]`` float32 | each segment's slot vector (zeros for padding) |
| ``slot_centroids`` | ``[N, S, 2]`` float32 | its centre of mass (y, x) in [0, 1] of the frame |
| ``slot_areas`` | ``[N, S]`` float32 | its share of the frame's pixels |
| ``slot_valid`` | ``[N, S]`` uint8 | 1 for a segment, 0 for padding |

S is the model's ``tile_segments`` when it reads in tiles (inference tiled or fast: segments
ordered by area, padded) and K otherwise (one entry per slot, soft masks). The wrappers add
these keys next to phi(I) (``SlotFeatureWrapper(env, encoder, objects=True)``).

:func:`token_reading` packs the four into one array of tokens, ``[N, S, D + 4]``: each row
the slot vector, then the centroid (y, x), the area and the valid flag (what a policy's
token input and a feature cache entry hold: ``FrozenFeatures("slot_tokens", ...)``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from slot_repr.encoding import FrozenEncoding, frames_of
from slot_repr.localization import mask_moments
from slot_repr.slot_autoencoder import FAST_READINGS, TILE_READINGS, SlotAttentionAutoEncoder
from slot_repr.tiling import TileMemo

OBJECT_KEYS = ("slots", "slot_centroids", "slot_areas", "slot_valid")
TILE_MEMO = 4096
"""Tiles a reader remembers by default: 74 frames of 55 tiles (12 MB)."""


def num_objects(model: SlotAttentionAutoEncoder) -> int:
    """S: the entries of a frame's object reading."""
    r = model.config.reading
    return r.tile_segments if r.inference in TILE_READINGS else model.config.num_slots


def memo_for(model: SlotAttentionAutoEncoder, capacity: int) -> TileMemo | None:
    """A memo of ``capacity`` tiles for the model's reading where one applies (inference
    fast or fast-head, tiles read from their own crops), else None (and None for ``capacity`` 0)."""
    if capacity < 0:
        raise ValueError(f"tile_memo must be >= 0 tiles, got {capacity}")
    c = model.config
    applies = c.reading.inference in FAST_READINGS and not c.training.crop_context
    return TileMemo(capacity) if applies and capacity > 0 else None


def object_reading(model: SlotAttentionAutoEncoder, x: torch.Tensor,
                   memo: TileMemo | None = None) -> dict[str, torch.Tensor]:
    """The object reading of frames ``x [B, 3, H, W]`` in [-1, 1] (at the model's size);
    ``memo``: tiles seen before are not read again (:func:`memo_for`)."""
    out = model.read(x, memo)
    slots = out["slots"].float()
    moments = mask_moments(out["masks"][:, :slots.shape[1]])  # not the background layer's
    areas = moments[..., 0]
    return {"slots": slots, "slot_centroids": moments[..., 1:3], "slot_areas": areas,
            "slot_valid": (areas > 0).to(torch.uint8)}


def token_reading(model: SlotAttentionAutoEncoder, x: torch.Tensor,
                  memo: TileMemo | None = None) -> torch.Tensor:
    """The object reading of frames ``x [B, 3, H, W]`` as tokens ``[B, S, D + 4]``: slot
    vector, centroid (y, x), area, valid (1 or 0), zeros for padding."""
    out = object_reading(model, x, memo)
    return torch.cat([out["slots"], out["slot_centroids"], out["slot_areas"][..., None],
                      out["slot_valid"][..., None].float()], dim=-1)


class FrozenObjects:
    """The object reading as a function of uint8 frames, usable without an env.

    Args:
        encoder: a frozen Slot Attention model (:func:`slot_repr.load_encoder`).
        frame_size: ``(H, W)`` of the frames it is given (area-resized to the model's).
        device: where the encoder runs ("auto": CUDA when present).
        batch_size: frames per encoder call.
        tile_memo: tiles of a fast reading remembered, so that those an earlier frame
            showed are not read again (:func:`memo_for`; the values do not change); 0: none.
    """

    def __init__(self, encoder: SlotAttentionAutoEncoder, frame_size: tuple[int, int],
                 device: str = "auto", batch_size: int = 16, tile_memo: int = TILE_MEMO):
        self._encoding = FrozenEncoding(encoder, SlotAttentionAutoEncoder, device, batch_size)
        self._memo = memo_for(self._encoding.encoder, tile_memo)
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        s, d = num_objects(encoder), encoder.config.slot_dim
        self.spaces = {
            "slots": spaces.Box(-np.inf, np.inf, (s, d), np.float32),
            "slot_centroids": spaces.Box(0.0, 1.0, (s, 2), np.float32),
            "slot_areas": spaces.Box(0.0, 1.0, (s,), np.float32),
            "slot_valid": spaces.Box(0, 1, (s,), np.uint8)}

    def settings(self) -> dict[str, Any]:
        """What decides the values besides the encoder's weights (JSON-able)."""
        return {"output": "objects", "frame_size": list(self.frame_size)}

    def __call__(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """uint8 frames ``[N, H, W, 3]`` to the four arrays of the module's table."""
        rgb = frames_of(rgb, self.frame_size)
        out = self._encoding(rgb, lambda model, x, _: object_reading(model, x, self._memo))
        return {key: out[key].astype(self.spaces[key].dtype, copy=False) for key in OBJECT_KEYS}
