"""Augmentation of training batches: images shifted, layouts mirrored.

A policy trained on a few dozen demonstrations memorises where things were in them; shifting
every training image by a few pixels (DrQ's random shift: replicate-pad, then crop at a
random offset) makes the encoder read positions relative to what it sees instead.
"""

from __future__ import annotations

from dataclasses import replace

import torch
import torch.nn.functional as F

from ibc_policy.inputs import Inputs


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """Shift each image of a batch by its own random offset of up to ``pad`` pixels.

    Args:
        images: ``[B, C, H, W]`` float; every channel of an image (a stacked history, its
            features) moves together.
        pad: the largest shift in pixels along each axis (0: the images unchanged).
        generator: a CPU generator that draws the offsets.

    Returns:
        ``[B, C, H, W]``: the images, edge pixels repeated where they moved away.
    """
    if pad < 0:
        raise ValueError(f"pad must be >= 0 pixels, got {pad}")
    if pad == 0:
        return images
    b, _, h, w = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    dy, dx = torch.randint(0, 2 * pad + 1, (2, b), generator=generator).to(images.device)
    rows = dy[:, None] + torch.arange(h, device=images.device)  # [B, H]
    cols = dx[:, None] + torch.arange(w, device=images.device)  # [B, W]
    batch = torch.arange(b, device=images.device)[:, None, None]
    # advanced indices on dims 0, 2, 3 with a slice between: [B, H, W, C]
    return padded[batch, :, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)


def mirror_board(x: Inputs, actions: torch.Tensor, flip: torch.Tensor
                 ) -> tuple[Inputs, torch.Tensor]:
    """The rows ``flip`` ``[B]`` (bool) of a batch mirrored across the board's centre line
    (y to -y): the tokens' board y, the effector's and set-point's y and the action's y.

    The board, the robot's base and the demonstrator's rules are symmetric about y = 0, and
    the demonstrator reads positions and sizes, not a block's yaw, so a mirrored demonstration
    is one it could have given: twice the layouts for the same episodes. The tokens' other
    values (a segment's appearance) stay as read. Needs unnormalised inputs with tokens on the
    board (``TokenInput.board_from_image``) and no images or state vector.
    """
    if x.images is not None or x.state is not None or x.tokens is None:
        raise ValueError("mirror_board mirrors board tokens and the effector; this batch has "
                         "images or a state vector, or no tokens")
    sign = torch.where(flip, -1.0, 1.0).to(actions)
    tokens = x.tokens.clone()
    tokens[..., -3] *= sign[:, None, None]  # (x, y, area, valid) end each token
    effector = None
    if x.effector is not None:
        b = len(x.effector)
        effector = x.effector.reshape(b, -1, 2).clone()
        effector[..., 1] *= sign[:, None]  # each xy pair: effector, set-point, frame by frame
        effector = effector.reshape(b, -1)
    actions = actions.clone()
    actions[..., 1] *= sign.view(-1, *[1] * (actions.dim() - 2))  # [B, A] or a chunk [B, H, A]
    return replace(x, tokens=tokens, effector=effector), actions
