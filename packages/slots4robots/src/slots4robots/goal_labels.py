"""Which of each step's tokens are the goal block: the labels of ``TrainConfig.goal_pick_weight``.

``gt`` reads the GT segmentation, so a policy trained with it is a privileged row (its name
must say so): a token is the goal block's when the GT id under its centroid is the goal
block's, or, where the centroid falls on the background (a thin or hollow segment), when
the goal block's id is the most common other id of the 3 x 3 pixels around it.

``hindsight`` reads only what the demonstration shows the policy anyway (its tokens and the
effector's proprioception): the oracle moves the goal block and leaves the others where they
are, so the goal block is the first step's token, away from the effector, whose spot no
token holds at the episode's end and that the effector passes closest; it is then followed
step by step (the token nearest its last place, not on the effector) and every token within
a fragment's reach of it is labelled.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from push_env.data import DemoDataset
from push_env.observations import demo_observations
from push_env.scene import Camera
from push_env.shapes import BLOCK_HEIGHT
from slots4robots.frames import dataset_frames

GoalLabels = Literal["none", "gt", "hindsight"]
BATCH = 4096


@dataclass(frozen=True)
class Hindsight:
    """Distances (m, on the board) of the ``hindsight`` rule."""

    far: float = 0.06
    """A first-step token this close to the effector is the effector or the arm."""
    vacated: float = 0.02
    """A first-step token whose spot no last-step token is this close to has moved."""
    step: float = 0.02
    """How far the goal block's token may move from one step to the next (k times this
    after k - 1 steps without it)."""
    effector: float = 0.025
    """A token this close to the effector is (or has merged with) the effector."""
    fragment: float = 0.015
    """Tokens this close to the followed one are fragments of the same block."""


def token_ids(tokens: np.ndarray, segmentation: np.ndarray) -> np.ndarray:
    """``[N, S]`` the GT id of each token of ``tokens [N, S, F]`` (centroid y, x in [0, 1] at
    ``-4:-2``, valid last) on its step's ``segmentation [N, H, W]``, by the rule above; -1
    for padding."""
    n, s = tokens.shape[:2]
    h, w = segmentation.shape[1:]
    yx = np.rint(tokens[..., -4:-2].astype(np.float32) * [h, w] - 0.5).astype(np.int64)
    y, x = np.clip(yx[..., 0], 0, h - 1), np.clip(yx[..., 1], 0, w - 1)
    frame = np.arange(n)[:, None]
    ids = segmentation[frame, y, x].astype(np.int64)
    counts = np.zeros((n, s, int(segmentation.max()) + 1), np.int16)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            around = segmentation[frame, np.clip(y + dy, 0, h - 1), np.clip(x + dx, 0, w - 1)]
            np.add.at(counts, (frame, np.arange(s)[None], around), 1)
    counts[..., 0] = 0  # the background never wins the vote
    voted = np.where(counts.max(-1) > 0, counts.argmax(-1), 0)
    ids = np.where(ids == 0, voted, ids)
    return np.where(tokens[..., -1] > 0.5, ids, -1)


def gt_goal_tokens(ds: DemoDataset, tokens: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``[N, S]`` bool: which tokens of each step of ``ds`` (``tokens [N, S, F]``, the goal
    block ``target [N]``, an index into ``ds.block_names``) are the goal block's, by its GT
    segmentation (read a batch at a time)."""
    segmentation = dataset_frames(ds, ids=True, steps=True)
    ids = ds.segmentation_ids
    goal_id = np.array([ids[name] for name in ds.block_names])[np.asarray(target)]
    out = np.zeros(tokens.shape[:2], bool)
    for start in range(0, len(tokens), BATCH):
        rows = slice(start, start + BATCH)
        out[rows] = token_ids(np.asarray(tokens[rows]), np.asarray(segmentation[rows])) == \
            goal_id[rows, None]
    return out


def hindsight_goal_tokens(board: np.ndarray, valid: np.ndarray, effector: np.ndarray,
                          episode: np.ndarray, rule: Hindsight = Hindsight()) -> np.ndarray:
    """``[N, S]`` bool: the goal block's tokens by the ``hindsight`` rule, from each step's
    token positions on the board ``board [N, S, 2]`` (m), which are real ``valid [N, S]``, the
    effector's ``[N, 2]`` and each step's ``episode [N]`` (steps in order). An episode where no
    first-step token has moved gets no label; neither does a step where the block is lost."""
    out = np.zeros(valid.shape, bool)
    for e in np.unique(episode):
        rows = np.flatnonzero(episode == e)
        first, last = rows[0], rows[-1]
        spots = np.where(valid[first, :, None], board[first], np.inf)
        ends = board[last][valid[last]]
        gap = np.linalg.norm(spots[:, None] - ends[None], axis=-1).min(1, initial=np.inf)
        away = np.linalg.norm(spots - effector[first], axis=-1) > rule.far
        moved = np.flatnonzero(valid[first] & away & (gap > rule.vacated))
        if not len(moved):
            continue
        passed = np.linalg.norm(effector[rows][:, None] - spots[moved][None], axis=-1).min(0)
        place, lost = spots[moved[np.argmin(passed)]], 0
        for r in rows:
            d = np.linalg.norm(board[r] - place, axis=-1)
            free = valid[r] & (np.linalg.norm(board[r] - effector[r], axis=-1) > rule.effector)
            d = np.where(free, d, np.inf)
            nearest = int(np.argmin(d))
            if d[nearest] > rule.step * (lost + 1):
                lost += 1  # hidden or merged this step: look farther from the last place
                continue
            place, lost = board[r, nearest], 0
            out[r] = free & (np.linalg.norm(board[r] - place, axis=-1) <= rule.fragment)
    return out


def board_positions(tokens: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """``[N, S, 2]`` board (x, y) in metres of each token's centroid (``tokens [N, S, F]``,
    (y, x) in [0, 1] at ``-4:-2``) in the fixed camera's frames of ``image_size``, at the
    blocks' half height (as the policy's ``--token-frame board`` reads them)."""
    h = Camera.for_size(tuple(image_size)).board_from_image(BLOCK_HEIGHT / 2)
    yx = np.asarray(tokens[..., -4:-2], np.float64)
    board = np.concatenate([yx, np.ones_like(yx[..., :1])], -1) @ h.T
    return board[..., :2] / board[..., 2:]


def demo_hindsight_tokens(ds: DemoDataset, tokens: np.ndarray,
                          rule: Hindsight = Hindsight()) -> np.ndarray:
    """``[N, S]`` bool: :func:`hindsight_goal_tokens` of every step of ``ds`` (``tokens
    [N, S, F]``, its steps' tokens), from the effector's proprioception in ``ds``."""
    arrays = demo_observations(ds, ["effector_translation"])
    valid = np.asarray(tokens[..., -1]) > 0.5
    return hindsight_goal_tokens(board_positions(tokens, ds.image_size), valid,
                                 arrays["effector_translation"], arrays["episode"], rule)
